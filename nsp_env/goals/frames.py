"""A pedestrian's own frame for the goal samplers: origin at its last observed position, +x
along its last heading."""

from __future__ import annotations

import torch
from torch import Tensor


def heading_frames(history_px: Tensor, mirror: Tensor | None = None) -> Tensor:
    """``[A, 2, 2]`` own -> map rotations whose +x axis is the last observed heading (from
    p_last - p_last-2; the identity for a pedestrian standing still), optionally preceded by the
    mirror y -> -y where ``mirror`` ``[A]`` is True (training augmentation)."""
    step = history_px[:, -1] - history_px[:, -3]
    norm = torch.linalg.vector_norm(step, dim=-1, keepdim=True)
    moving = norm > 1e-3
    unit = torch.where(moving, step / norm.clamp_min(1e-3), torch.tensor([1.0, 0.0]))
    c, s = unit.unbind(-1)
    frames = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)
    if mirror is not None:
        flip = torch.where(mirror, -1.0, 1.0)
        frames = frames * torch.stack([torch.ones_like(flip), flip], -1)[:, None, :]
    return frames


def own_frame(history_px: Tensor, frames: Tensor | None, scale: float | Tensor) -> Tensor:
    """History offsets p_t - p_last in each pedestrian's frame (``frames`` ``[A, 2, 2]`` maps
    own -> map; identity when None), divided by ``scale`` (a float, or per pedestrian
    ``[A, 1, 1]``): ``[A, obs - 1, 2]``."""
    offsets = history_px[:, :-1] - history_px[:, -1:]
    if frames is not None:
        offsets = torch.einsum("aji,atj->ati", frames, offsets)  # R^T (p - p_last)
    return offsets / scale
