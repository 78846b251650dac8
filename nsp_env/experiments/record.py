"""Record a simulator rollout to a video file (the map, discs, goals, velocity and force arrows)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nsp_env.env.simulator import CrowdSimulator
from nsp_env.experiments.rollout import Rollout, run_rollout
from nsp_env.render.draw import render_frame
from nsp_env.render.video import write_video


def record_rollout(
    sim: CrowdSimulator,
    path: str | Path,
    steps: int,
    seed: int | None = None,
    fps: float = 10.0,
    progress: bool = False,
    reset_options: Mapping[str, Any] | None = None,
) -> tuple[Path, Rollout]:
    """Reset ``sim`` with ``seed`` (and ``reset_options``, see `run_rollout`), run ``steps``
    steps of its crowd model and write a video of environment 0 to ``path`` (.mp4, .avi or
    .gif). Returns (video path, rollout)."""

    def draw(s: CrowdSimulator):
        t = s.step_count * s.config.dt
        walking = int(s.state.alive[0].sum())
        text = f"{s.scene.name}  t = {t:5.1f} s  walking: {walking}"
        return render_frame(s.scene, **s.render_arrays(), text=text)

    rollout = run_rollout(
        sim, steps, seed=seed, render=draw, progress=progress, reset_options=reset_options
    )
    return write_video(rollout.frames, path, fps=fps), rollout
