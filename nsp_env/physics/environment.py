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

from nsp_env.physics.backends import compiled_kernel, takes_compiled_pass
from nsp_env.scenes.scene import Scene


class ObstacleField:
    """Summed-area tables of one scene's obstacle and weakly repulsive pixels.

    ``tables`` is ``[(H + 1) * (W + 1), 3 C]`` int64 for the C classes of (obstacle, weak) that
    have pixels (``classes``): columns 3i + (0, 1, 2) hold the cumulative count, sum of column
    indices and sum of row indices of class ``classes[i]``, so integer box sums are exact. A
    table corner's 3 C values are adjacent in memory: one cache line per gathered corner (the
    tables of a large map are far bigger than the CPU caches).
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
        # A class without pixels gets no tables (its sums are zero): 24 bytes per pixel saved.
        # Tables are accumulated in place (no full-map temporaries beyond one plane).
        self.classes = tuple(c for c, mask in enumerate((obstacle, weak)) if mask.any())
        sat = np.zeros((h + 1, w + 1, 3 * len(self.classes)), dtype=np.int64)
        for i, c in enumerate(self.classes):
            mask = (obstacle, weak)[c]
            count, col_sum, row_sum = (
                sat[1:, 1:, 3 * i + 0],
                sat[1:, 1:, 3 * i + 1],
                sat[1:, 1:, 3 * i + 2],
            )
            count[...] = mask
            np.multiply(count, cols, out=col_sum)
            np.multiply(count, rows, out=row_sum)
            for table in (count, col_sum, row_sum):
                np.cumsum(table, axis=0, out=table)
                np.cumsum(table, axis=1, out=table)
        self.height, self.width = h, w
        self._limit = torch.tensor([float(w), float(h)])  # (col, row) bounds of view boxes
        self.tables = torch.from_numpy(sat.reshape((h + 1) * (w + 1), -1)).to(device)
        self._weights: dict[tuple, Tensor | None] = {}
        #: how `repulsion` runs: "auto" (numba where installed and applicable), "numba", "torch"
        #: (the reference; tests compare).
        self.backend = "auto"

    @classmethod
    def from_scene(cls, scene: Scene, device: str | torch.device = "cpu") -> ObstacleField:
        """Tables for a `Scene`'s obstacle and weak masks (cached: scenes are immutable)."""
        return _field_of(scene, str(device))

    def box_sums(self, lo: Tensor, hi: Tensor) -> Tensor:
        """``[K, 3 C]`` int64 sums over the boxes [lo, hi) (``[K, 2]`` clipped (col, row)
        corners): (count, sum of columns, sum of rows) of each class in ``classes``.

        One gather for all four corners of all boxes: S(hi) - S(col0, row1) - S(col1, row0) + S(lo).
        """
        stride = self.width + 1
        # Flat corner indices [K, 2, 2]: (hi, lo) row x (hi, lo) column.
        rows = torch.stack([hi[:, 1], lo[:, 1]], -1) * stride
        cols = torch.stack([hi[:, 0], lo[:, 0]], -1)
        corners = rows[:, :, None] + cols[:, None, :]
        s = self.tables.index_select(0, corners.view(-1)).view(len(lo), 4, self.tables.shape[1])
        return s[:, 0] - s[:, 1] - s[:, 2] + s[:, 3]

    def view_box(self, position: Tensor, velocity: Tensor, r_env: float) -> tuple[Tensor, Tensor]:
        """Clipped integer view boxes as (lo, hi) ``[K, 2]`` (col, row) int64 corners, [lo, hi).

        +v: [X, X + R); -v: [X - R, X); zero velocity on an axis: [X - R/2, X + R/2).
        """
        side = float(round(r_env))
        shift = torch.where(velocity < 0, side, torch.where(velocity == 0, float(side // 2), 0.0))
        start = torch.floor(position) - shift
        # Clip in floating point before the integer cast (far-off agents must not overflow it).
        limit = self._limit
        if limit.dtype != start.dtype or limit.device != start.device:
            limit = self._limit = limit.to(start.device, start.dtype)
        lo = torch.minimum(start.clamp_min(0.0), limit).to(torch.int64)
        hi = torch.minimum((start + side).clamp_min(0.0), limit).to(torch.int64)
        return lo, hi

    def repulsion(
        self,
        position: Tensor,
        velocity: Tensor,
        k_env: Tensor | float,
        r_env: float,
        lambda_weak: float,
        min_distance: float = 1.0,
    ) -> Tensor:
        """F_env for every agent, ``[..., 2]`` px/s^2 (k_env in px^2/s^2, scalar or ``[...]``)."""
        shape = position.shape
        weights = self._class_weights(lambda_weak, position.dtype, position.device)
        if weights is None:  # no repelling pixels on this map (or only weak ones, weighted 0)
            return torch.zeros_like(position)
        flat = position.reshape(-1, 2)
        k = torch.as_tensor(k_env, dtype=position.dtype, device=position.device)
        if self._use_numba(position, velocity):
            force = self._repulsion_numba(flat, velocity, weights, r_env, min_distance)
            return (k.unsqueeze(-1) if k.ndim > 0 else k) * force.view(shape)
        lo, hi = self.view_box(flat.detach(), velocity.reshape(-1, 2).detach(), r_env)
        # [K, class, (n, sum x, sum y)] for the classes that have pixels.
        sums = self.box_sums(lo, hi).to(position.dtype).view(len(flat), -1, 3)
        count = sums[..., :1]
        # Centroids of pixel centres (mean index + 0.5) of every class at once: [K, C, 2].
        centroid = sums[..., 1:] / count.clamp_min(1.0) + 0.5
        delta = flat[:, None, :] - centroid
        dist_sq = (delta * delta).sum(-1, keepdim=True).clamp_min(min_distance**2)
        # A class with no pixels in the box contributes nothing (weight times count > 0).
        scale = torch.where(count > 0, weights / dist_sq, 0.0)
        force = (delta * scale).sum(1).view(shape)
        return (k.unsqueeze(-1) if k.ndim > 0 else k) * force

    def _use_numba(self, position: Tensor, velocity: Tensor) -> bool:
        """Whether `repulsion` takes the compiled pass (`backend`, as `WallConstraint`'s)."""
        backend = getattr(self, "backend", "auto")  # (objects pickled before it existed)
        return takes_compiled_pass(
            backend, "environment_kernel", (position, velocity), "F_env", "ObstacleField"
        )

    def _repulsion_numba(
        self, flat: Tensor, velocity: Tensor, weights: Tensor, r_env: float, min_distance: float
    ) -> Tensor:
        """F_env / k_env ``[K, 2]`` in one compiled pass (the torch path's arithmetic)."""
        side = float(round(r_env))
        force = torch.empty_like(flat)
        compiled_kernel("environment_kernel")(
            self.tables.numpy(),
            self.width + 1,
            np.float32(self.width),
            np.float32(self.height),
            flat.contiguous().numpy(),
            velocity.reshape(-1, 2).contiguous().numpy(),
            np.float32(side),
            np.float32(side // 2),
            weights.reshape(-1).contiguous().numpy(),
            np.float32(min_distance**2),
            force.numpy(),
        )
        return force

    def _class_weights(
        self, lambda_weak: float, dtype: torch.dtype, device: torch.device
    ) -> Tensor | None:
        """``[1, C, 1]`` weights (1 for obstacles, lambda_weak for weak pixels) of ``classes``;
        None when no class with pixels has a nonzero weight. Cached per (lambda, dtype, device).
        """
        key = (float(lambda_weak), dtype, device)
        if key not in self._weights:
            values = [(1.0, float(lambda_weak))[c] for c in self.classes]
            self._weights[key] = (
                torch.tensor(values, dtype=dtype, device=device).view(1, -1, 1)
                if any(values)
                else None
            )
        return self._weights[key]


@functools.lru_cache(maxsize=16)
def _field_of(scene: Scene, device: str) -> ObstacleField:
    return ObstacleField(scene.obstacle_mask, scene.weak_mask, device)
