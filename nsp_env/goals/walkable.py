"""Walkable-cell lookups for sampled goals: one gather over the full-resolution maps of all
scenes of a batch."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from nsp_env.scenes.scene import Scene


class WalkableLookup:
    """Is a point on a walkable pixel of its scene? Off the map counts as not walkable."""

    def __init__(self, scenes: Sequence[Scene] | Mapping[int, Scene]) -> None:
        items = scenes.items() if isinstance(scenes, Mapping) else enumerate(scenes)
        ordered = [s for _, s in sorted(items)]
        masks = [torch.from_numpy(~s.obstacle_mask).reshape(-1) for s in ordered]
        self._walkable = torch.cat([*masks, torch.zeros(1, dtype=torch.bool)])
        shapes = [s.labels.shape for s in ordered]
        self._shape = torch.tensor(shapes, dtype=torch.int64)  # [S, 2] (rows, cols)
        self._start = torch.tensor([0] + [h * w for h, w in shapes], dtype=torch.int64).cumsum(0)

    def __call__(self, scene_index: Tensor, xy_px: Tensor) -> Tensor:
        """``[..., A]`` bool for points ``[..., A, 2]`` of the agents' scenes ``[A]``."""
        x = torch.floor(xy_px[..., 0]).to(torch.int64)
        y = torch.floor(xy_px[..., 1]).to(torch.int64)
        rows, cols = self._shape[scene_index].unbind(-1)
        inside = (x >= 0) & (y >= 0) & (x < cols) & (y < rows)
        flat = self._start[scene_index] + y * cols + x
        flat = torch.where(inside, flat, len(self._walkable) - 1)
        return self._walkable[flat]


def prefer_walkable(candidates: Tensor, walkable: Tensor, k: int) -> Tensor:
    """The first ``k`` of ``candidates`` ``[C, A, 2]`` per agent, walkable ones first (in their
    drawn order); an agent with fewer than ``k`` walkable candidates keeps the best of the
    rest. ``walkable`` is ``[C, A]`` bool."""
    if k > candidates.shape[0]:
        raise ValueError(f"asked for {k} goals from {candidates.shape[0]} candidates")
    c = candidates.shape[0]
    rank = (~walkable).to(torch.int64) * c + torch.arange(c)[:, None]  # walkable, then order
    order = rank.argsort(0)[:k]  # [k, A]
    return candidates.gather(0, order[..., None].expand(-1, -1, 2))
