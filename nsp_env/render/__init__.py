"""Rendering: crowd frames on their scene, videos, and a live viewer for render_mode="human".

Recording a simulator run to a video is `nsp_env.experiments.record`: it drives the simulator,
a layer above this one.
"""

from nsp_env.render.draw import FORCE_COLOURS, LEARNED_COLOUR, agent_colours, render_frame
from nsp_env.render.video import DEFAULT_FPS, VideoWriterError, save_image, write_video
from nsp_env.render.viewer import FrameOutput, HumanViewer

__all__ = [
    "DEFAULT_FPS",
    "FORCE_COLOURS",
    "LEARNED_COLOUR",
    "FrameOutput",
    "HumanViewer",
    "VideoWriterError",
    "agent_colours",
    "render_frame",
    "save_image",
    "write_video",
]
