"""Solid obstacles: keep agents' discs out of obstacle pixels (a non-penetration constraint).

NSP's F_env is a soft, weak repulsion (k_env / d with k_env ~ 65 px^2/s^2): by design it barely
changes 4.8 s predictions, and it cannot stop a pedestrian who walks straight at a building for a
minute. An environment whose agents pass through walls is useless for RL or for density
experiments, so after each step the env projects every disc that penetrates an obstacle back
onto the free side and removes the velocity component pointing into it (the agent slides along
the wall). The forces themselves are unchanged; only the impossible part of the motion is
removed, like a contact constraint. ``CrowdConfig.walls = "none"`` turns this off (pure NSP).

The map's border is solid too: the distance field treats the map's edge as a wall, and
`keep_on_map` first brings back any disc that left the map (the map is the world: off the map a
disc would walk where the map knows nothing). Agents still reach goals next to the border: a
goal is reached within its radius.

The constraint uses a signed distance field of the map (px, positive in free space, negative
inside obstacles, zero on the pixel edges between them) and its outward normal, precomputed
once per scene at pixel centres and interpolated bilinearly at each agent's position.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from nsp_env.physics.backends import BACKENDS, compiled_kernel, takes_compiled_pass


class WallConstraint:
    """Signed distance field of a scene's obstacles, and the projection that uses it.

    ``backend`` picks how `project` runs (`BACKENDS`); both give the same result to float32
    rounding. Set the attribute to switch later (e.g. ``sim.walls.backend = "torch"``).
    """

    def __init__(
        self, obstacle: np.ndarray, device: str | torch.device = "cpu", backend: str = "auto"
    ):
        if backend not in BACKENDS:
            raise ValueError(
                f"unknown wall projection backend {backend!r}; choose one of {', '.join(BACKENDS)}"
            )
        if backend == "numba" and compiled_kernel("project_kernel") is None:
            raise ImportError("backend='numba' needs numba: pip install numba (or use 'torch')")
        self.backend = backend
        obstacle = np.asarray(obstacle, dtype=bool)
        # The map's edge is a wall too: distances are taken on the map padded with one pixel of
        # obstacle (then cropped), so a disc in the corner between a building and the edge is
        # pushed out of both.
        free = np.pad(~obstacle, 1, constant_values=False).astype(np.uint8)
        # Distance of each free pixel centre to the nearest obstacle pixel, and vice versa.
        # (Full-map float32 arrays are built in place and freed early: a 25 Mpx map is 100 MB
        # per array.)
        outside = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        inside = cv2.distanceTransform(1 - free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        del free
        # The transforms measure centre to centre; the boundary lies half a pixel before the
        # nearest pixel of the other kind, so shift both sides by 0.5 to make it the zero level.
        np.subtract(outside, 0.5, out=outside)
        np.subtract(0.5, inside, out=inside)
        padded = np.where(np.pad(obstacle, 1, constant_values=True), inside, outside)
        del inside, outside
        # Outward normal from a lightly smoothed field (pixel steps make raw gradients jagged),
        # taken on the padded field so that it points away from the map's edge as well.
        grad_y, grad_x = np.gradient(cv2.GaussianBlur(padded, (0, 0), sigmaX=1.5))
        # One [H, W, 3] table (signed distance, normal x, normal y): a lookup gathers all
        # three at the four bilinear corners in one index op.
        table = np.empty((*obstacle.shape, 3), dtype=np.float32)
        table[..., 0] = padded[1:-1, 1:-1]
        table[..., 1] = grad_x[1:-1, 1:-1]
        table[..., 2] = grad_y[1:-1, 1:-1]
        del grad_x, grad_y, padded
        normal = table[..., 1:]
        norm = np.linalg.norm(normal, axis=-1, keepdims=True)
        np.divide(normal, np.maximum(norm, 1e-6), out=normal)
        normal[~(norm[..., 0] > 1e-6)] = 0.0
        del norm, normal
        self.height, self.width = obstacle.shape
        self._size = torch.tensor([float(self.width), float(self.height)])  # (x, y) extent, px
        self.table = torch.from_numpy(table.reshape(-1, 3)).to(device)

    @property
    def sdf(self) -> Tensor:
        """``[H W]`` signed distance at pixel centres, px (a view of the table)."""
        return self.table[:, 0]

    def lookup(self, position: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(signed distance px ``[...]``, outward normal ``[..., 2]``, inside-map ``[...]``).

        Both fields are stored at pixel centres and interpolated bilinearly at ``position``.
        """
        col = torch.floor(position[..., 0]).to(torch.int64)
        row = torch.floor(position[..., 1]).to(torch.int64)
        inside = (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        # Pixel centre (c, r) sits at (c + 0.5, r + 0.5).
        x = position[..., 0].clamp(0.0, float(self.width)) - 0.5
        y = position[..., 1].clamp(0.0, float(self.height)) - 0.5
        c0, r0 = torch.floor(x), torch.floor(y)
        fx, fy = x - c0, y - r0
        if fx.dtype != self.table.dtype:  # (a no-op .to is still an ATen call on the hot path)
            fx, fy = fx.to(self.table.dtype), fy.to(self.table.dtype)
        # The four corners (r0 + dr, c0 + dc), dr, dc in {0, 1}, as [..., 2, 2] flat indices.
        rows = torch.stack([r0, r0 + 1], -1).clamp_(0, self.height - 1).to(torch.int64)
        cols = torch.stack([c0, c0 + 1], -1).clamp_(0, self.width - 1).to(torch.int64)
        index = rows.unsqueeze(-1) * self.width + cols.unsqueeze(-2)
        weight_y = torch.stack([1 - fy, fy], -1)
        weight_x = torch.stack([1 - fx, fx], -1)
        weight = weight_y.unsqueeze(-1) * weight_x.unsqueeze(-2)  # [..., 2, 2]
        corners = self.table[index.view(-1)].view(*index.shape, 3)  # [..., 2, 2, 3]
        values = (weight.unsqueeze(-1) * corners).sum((-3, -2))  # [..., 3]
        sdf, normal = values[..., 0], values[..., 1:]
        norm = torch.linalg.vector_norm(normal, dim=-1, keepdim=True)
        normal = torch.where(norm > 1e-6, normal / norm.clamp_min(1e-6), 0.0)
        return sdf, normal, inside

    def _nearest_sdf(self, position: Tensor) -> Tensor:
        """Signed distance at the pixel under each position (one gather; within 1 px of exact)."""
        col = torch.floor(position[..., 0]).to(torch.int64).clamp(0, self.width - 1)
        row = torch.floor(position[..., 1]).to(torch.int64).clamp(0, self.height - 1)
        return self.sdf[row * self.width + col]

    def project(
        self,
        position: Tensor,
        velocity: Tensor,
        radius_px: float | Tensor,
        alive: Tensor,
        passes: int = 1,
    ) -> tuple[Tensor, Tensor]:
        """Push discs that overlap obstacles out along the normal; drop inward velocity.

        Args:
            position: ``[B, N, 2]`` disc centres, px.
            velocity: ``[B, N, 2]`` velocities, px/s.
            radius_px: disc radius, px: a scalar, or a per-agent tensor broadcastable to
                ``[B, N]`` (``[N]`` or ``[B, N]``); each disc is kept its own radius away.
            alive: ``[B, N]`` bool; dead agents are not moved.
            passes: projections in a row; a second one settles discs that the first pushed
                into another wall (concave corners). Only discs that start within reach of an
                obstacle are looked at, in every pass.
        """
        if self._use_numba(position, velocity):
            return self._project_numba(position, velocity, radius_px, alive, passes)
        shape = position.shape
        flat_p, flat_v = position.reshape(-1, 2), velocity.reshape(-1, 2)
        per_agent = isinstance(radius_px, Tensor) and radius_px.dim() > 0
        if per_agent:
            radius = radius_px.to(flat_p.device, flat_p.dtype).broadcast_to(shape[:-1])
            radius = radius.reshape(-1)
        else:
            radius = float(radius_px)
        # Cheap pre-filter: only discs within reach of an obstacle need the bilinear lookup. A
        # pass moves a disc by its penetration depth (< radius), so later passes stay within
        # reach of the same discs.
        near = (self._nearest_sdf(flat_p.detach()) < radius + 1.5) & alive.reshape(-1)
        rows = near.nonzero(as_tuple=True)[0]
        if rows.numel() == 0:
            return position, velocity
        if per_agent:
            radius = radius[rows]
        p, v = flat_p[rows], flat_v[rows]
        moved = False
        for _ in range(passes):
            sdf, normal, inside = self.lookup(p.detach())
            depth = (radius - sdf).clamp_min(0.0)
            active = (depth > 0) & inside
            if not bool(active.any()):
                break
            moved = True
            p = p + torch.where(active.unsqueeze(-1), normal * depth.unsqueeze(-1), 0.0)
            inward = (v * normal).sum(-1).clamp_max(0.0)
            v = v - torch.where(active, inward, 0.0).unsqueeze(-1) * normal
        if not moved:
            return position, velocity
        position = flat_p.index_put((rows,), p).view(shape)
        velocity = flat_v.index_put((rows,), v).view(shape)
        return position, velocity

    def _use_numba(self, position: Tensor, velocity: Tensor) -> bool:
        backend = getattr(self, "backend", "auto")  # (objects pickled before it existed)
        tensors = (position, velocity, self.table)
        return takes_compiled_pass(
            backend, "project_kernel", tensors, "wall projection", "WallConstraint"
        )

    def _project_numba(
        self,
        position: Tensor,
        velocity: Tensor,
        radius_px: float | Tensor,
        alive: Tensor,
        passes: int,
    ) -> tuple[Tensor, Tensor]:
        """`project` as one compiled pass over the agents (same arithmetic as the torch path)."""
        shape = position.shape
        flat_p = position.detach().reshape(-1, 2).contiguous().clone()
        flat_v = velocity.detach().reshape(-1, 2).contiguous().clone()
        n = flat_p.shape[0]
        if isinstance(radius_px, Tensor) and radius_px.dim() > 0:
            radius = radius_px.to("cpu", torch.float32).broadcast_to(shape[:-1]).reshape(-1)
            reach = radius + 1.5  # float32, as the torch path's pre-filter
        else:
            # A Python radius meets float32 tensors as float32 (radius + 1.5 rounded once).
            radius = torch.full((n,), float(radius_px), dtype=torch.float32)
            reach = torch.full((n,), float(radius_px) + 1.5, dtype=torch.float32)
        moved = compiled_kernel("project_kernel")(
            self.table.numpy(),
            self.width,
            self.height,
            flat_p.numpy(),
            flat_v.numpy(),
            radius.contiguous().numpy(),
            reach.contiguous().numpy(),
            alive.reshape(-1).contiguous().numpy(),
            int(passes),
        )
        if not moved:
            return position, velocity
        return flat_p.view(shape), flat_v.view(shape)

    def keep_on_map(
        self, position: Tensor, velocity: Tensor, alive: Tensor, margin_px: float = 0.5
    ) -> tuple[Tensor, Tensor]:
        """Bring centres that left the map back onto it (``margin_px`` inside the edge) and drop
        their outward velocity; dead slots (which may be parked anywhere) are left alone.

        Only the centre is kept on the map: the distance field, which treats the edge as a
        wall, keeps the disc itself off the edge wherever the free space leaves it room.
        """
        size = self._size
        if size.dtype != position.dtype or size.device != position.device:
            size = self._size = size.to(position.device, position.dtype)
        high = size - margin_px
        clamped = torch.minimum(position.clamp_min(margin_px), high)
        moved = (clamped != position) & alive.unsqueeze(-1)
        if not bool(moved.any()):
            return position, velocity
        # Zero the velocity along the clamped axis (it pointed off the map).
        return torch.where(moved, clamped, position), torch.where(moved, 0.0, velocity)
