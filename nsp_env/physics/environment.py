"""Environment repulsion F_env (paper eq. 6, Fig. 4b-c; spec 2.3), for all agents at once.

Paper form, as this project implements it:

    F_env = k_env (p - p_obs) / ||p - p_obs||^2 + lambda_weak k_env (p - p_weak) / ||p - p_weak||^2

where p_obs (p_weak) is the centroid of the obstacle (weakly repulsive) pixel centres inside the
agent's view box, a square of side r_env. Geometry (documented choices):

* The box is axis-aligned and lies in the quadrant of the velocity, anchored at the agent's pixel:
  columns [X, X + R) when v_x > 0, [X - R, X) when v_x < 0 (same for rows); on an axis where the
  velocity is exactly zero the box is centred on the agent, [X - R/2, X + R/2). A stationary agent
  therefore looks all around it, mirroring the full-circle neighbourhood of F_col.
* The box is clipped to the map; pixels outside the map do not repel.
* A term with no matching pixels in the box is zero. Distances below ``min_env_distance`` are
  raised to it, so an agent standing on a centroid feels a bounded push, never inf or NaN.

Box sums come from summed-area tables of (count, sum of columns, sum of rows) per class, so each
agent costs 4 gathers regardless of r_env (the NSP code slices the map per agent in Python).
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import Tensor

from nsp_env.scenes.scene import Scene


class ObstacleField:
    """Summed-area tables of one scene's obstacle and weakly repulsive pixels.

    ``tables`` is ``[6, (H + 1) * (W + 1)]`` int64: for class c in (obstacle, weak), rows
    3c + (0, 1, 2) hold the cumulative count, sum of column indices and sum of row indices, so
    integer box sums are exact.
    """

    def __init__(self, obstacle: np.ndarray, weak: np.ndarray, device: str | torch.device = "cpu"):
        obstacle = np.asarray(obstacle, dtype=bool)
        weak = np.asarray(weak, dtype=bool)
        if obstacle.ndim != 2 or obstacle.shape != weak.shape:
            raise ValueError(
                f"obstacle and weak masks must be [H, W] of equal shape, got "
                f"{obstacle.shape} and {weak.shape}"
            )
        h, w = obstacle.shape
        cols = np.arange(w, dtype=np.int64)[None, :]
        rows = np.arange(h, dtype=np.int64)[:, None]
        planes = []
        for mask in (obstacle, weak):
            m = mask.astype(np.int64)
            planes += [m, m * cols, m * rows]
        sat = np.zeros((6, h + 1, w + 1), dtype=np.int64)
        sat[:, 1:, 1:] = np.stack(planes).cumsum(1).cumsum(2)
        self.height, self.width = h, w
        self.tables = torch.from_numpy(sat.reshape(6, -1)).to(device)

    @classmethod
    def from_scene(cls, scene: Scene, device: str | torch.device = "cpu") -> ObstacleField:
        """Tables for a `Scene`'s obstacle and weak masks (cached: scenes are immutable)."""
        return _field_of(scene, str(device))

    def box_sums(self, col0: Tensor, col1: Tensor, row0: Tensor, row1: Tensor) -> Tensor:
        """``[..., 6]`` int64 sums over boxes [col0, col1) x [row0, row1) (already clipped)."""
        stride = self.width + 1

        def corner(r: Tensor, c: Tensor) -> Tensor:
            return self.tables[:, (r * stride + c).reshape(-1)]

        total = corner(row1, col1) - corner(row0, col1) - corner(row1, col0) + corner(row0, col0)
        return total.T.reshape(*col0.shape, 6)

    def view_box(self, position: Tensor, velocity: Tensor, r_env: float) -> tuple[Tensor, ...]:
        """Clipped integer view box (col0, col1, row0, row1), each ``[B, N]`` int64."""
        side = int(round(r_env))
        pixel = torch.floor(position).to(torch.int64)
        sign = torch.sign(velocity).to(torch.int64)
        # +1: [X, X + R); -1: [X - R, X); 0: [X - R/2, X + R/2)
        start = pixel - side * (sign < 0) - (side // 2) * (sign == 0)
        lo = torch.stack(
            [start[..., 0].clamp(0, self.width), start[..., 1].clamp(0, self.height)], -1
        )
        end = start + side
        hi = torch.stack([end[..., 0].clamp(0, self.width), end[..., 1].clamp(0, self.height)], -1)
        return lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]

    def repulsion(
        self,
        position: Tensor,
        velocity: Tensor,
        k_env: Tensor | float,
        r_env: float,
        lambda_weak: float,
        min_distance: float = 1.0,
    ) -> Tensor:
        """F_env for every agent, ``[B, N, 2]`` px/s^2 (k_env in px^2/s^2)."""
        col0, col1, row0, row1 = self.view_box(position.detach(), velocity.detach(), r_env)
        sums = self.box_sums(col0, col1, row0, row1).to(position.dtype)  # [B, N, 6]
        force = torch.zeros_like(position)
        for cls, weight in ((0, 1.0), (1, lambda_weak)):
            if weight == 0.0:
                continue
            count = sums[..., 3 * cls]
            present = count > 0
            # Centroid of pixel centres: mean index + 0.5.
            centroid = sums[..., 3 * cls + 1 : 3 * cls + 3] / count.clamp_min(1).unsqueeze(-1)
            delta = position - (centroid + 0.5)
            dist_sq = (delta * delta).sum(-1).clamp_min(min_distance**2)
            term = delta / dist_sq.unsqueeze(-1)
            force = force + weight * torch.where(present.unsqueeze(-1), term, 0.0)
        k = torch.as_tensor(k_env, dtype=position.dtype, device=position.device)
        return (k.unsqueeze(-1) if k.ndim > 0 else k) * force


@functools.lru_cache(maxsize=16)
def _field_of(scene: Scene, device: str) -> ObstacleField:
    return ObstacleField(scene.obstacle_mask, scene.weak_mask, device)
