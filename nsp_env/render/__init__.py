"""Rendering: crowd frames on their scene, videos, and a live viewer for render_mode="human"."""

from nsp_env.render.draw import FORCE_COLOURS, LEARNED_COLOUR, agent_colours, render_frame
from nsp_env.render.video import DEFAULT_FPS, VideoWriterError, save_image, write_video
from nsp_env.render.viewer import FrameOutput, HumanViewer


def __getattr__(name: str):
    # record_rollout needs the simulator, which imports the renderer lazily: import on demand.
    if name == "record_rollout":
        from nsp_env.render.record import record_rollout

        return record_rollout
    raise AttributeError(name)


__all__ = [
    "DEFAULT_FPS",
    "FORCE_COLOURS",
    "LEARNED_COLOUR",
    "FrameOutput",
    "HumanViewer",
    "VideoWriterError",
    "agent_colours",
    "record_rollout",
    "render_frame",
    "save_image",
    "write_video",
]
