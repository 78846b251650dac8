"""Training data of one dataset: splits and the obstacle fields of their scenes."""

from __future__ import annotations

import functools
import os

import torch

from nsp_env.datasets import sdd_nsp_splits
from nsp_env.datasets.windows import WindowBatch
from nsp_env.physics.environment import ObstacleField
from nsp_env.scenes import load_scene


@functools.cache
def _sdd_field(video: str, root: str | None) -> ObstacleField:
    return ObstacleField.from_scene(load_scene(f"sdd/{video}", root=root))


def sdd_fields(
    batch: WindowBatch, root: str | os.PathLike | None = None
) -> dict[int, ObstacleField]:
    """Obstacle tables keyed by ``batch.scene_index`` (cached per video)."""
    key = None if root is None else str(root)
    return {i: _sdd_field(name, key) for i, name in enumerate(batch.scene_names)}


def first_windows(batch: WindowBatch, n_agents: int) -> WindowBatch:
    """The whole windows of the first ``n_agents`` agents (neighbours stay consistent)."""
    wanted = torch.unique(batch.window_id[:n_agents])
    return batch.select(torch.isin(batch.window_id, wanted))


def load_sdd(root: str | os.PathLike | None = None) -> dict[str, tuple[WindowBatch, dict]]:
    """``{"train" | "val" | "test": (windows, fields)}`` of the NSP SDD windows."""
    splits = sdd_nsp_splits(root)
    return {name: (batch, sdd_fields(batch, root)) for name, batch in splits.items()}
