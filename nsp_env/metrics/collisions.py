"""Collision metrics (paper section 4.3, spec 8), small enough to check by hand."""

from __future__ import annotations

import torch
from torch import Tensor


def collision_rate(colliding_pairs: Tensor | int, n_agents: Tensor | int) -> Tensor:
    """R_col = M / (N (N - 1) / 2): distinct colliding pairs over all pairs; 0 when N < 2."""
    m = torch.as_tensor(colliding_pairs, dtype=torch.float64)
    n = torch.as_tensor(n_agents, dtype=torch.float64)
    pairs = n * (n - 1) / 2
    return torch.where(pairs > 0, m / pairs.clamp_min(1), torch.zeros_like(m))


def window_collision_pairs(positions: Tensor, alive: Tensor | None, threshold_px: float) -> Tensor:
    """M over one window: pairs with min_t ||p_a(t) - p_b(t)|| < threshold (paper: 2r).

    The contact ledger's predicate exactly: d^2 < threshold^2 in float64, so touching discs
    (d = 2r) do not collide and float32 rounding cannot move a pair across the threshold.

    Args:
        positions: ``[T, N, 2]`` trajectories over the window, px.
        alive: ``[T, N]`` bool, which agents exist at each frame (None: all of them).
        threshold_px: collision distance 2r, px.

    Returns:
        ``[N, N]`` bool, upper triangle: the pairs that collided at any frame.
    """
    p = positions.to(torch.float64)
    d2 = ((p[:, :, None, :] - p[:, None, :, :]) ** 2).sum(-1)  # [T, N, N]
    close = d2 < float(threshold_px) ** 2
    if alive is not None:
        close &= alive[:, :, None] & alive[:, None, :]
    return torch.triu(close.any(0), diagonal=1)


def minimum_distance(positions: Tensor, alive: Tensor) -> Tensor:
    """Smallest distance between any two alive agents over the frames, px (inf if none)."""
    d = torch.cdist(positions, positions)
    n = positions.shape[1]
    valid = alive[:, :, None] & alive[:, None, :] & ~torch.eye(n, dtype=torch.bool)
    return torch.where(valid, d, torch.full_like(d, float("inf"))).amin()
