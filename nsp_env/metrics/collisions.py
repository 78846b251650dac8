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


def window_collision_pairs(positions: Tensor, alive: Tensor, threshold_px: float) -> Tensor:
    """M over one window: pairs with min_t ||p_a(t) - p_b(t)|| < threshold (paper: 2r).

    Args:
        positions: ``[T, N, 2]`` trajectories over the window, px.
        alive: ``[T, N]`` bool, which agents exist at each frame.
        threshold_px: collision distance 2r, px.

    Returns:
        ``[N, N]`` bool, upper triangle: the pairs that collided at any frame.
    """
    n = positions.shape[1]
    d = torch.cdist(positions, positions)  # [T, N, N]
    both = alive[:, :, None] & alive[:, None, :]
    hit = ((d < threshold_px) & both).any(0)
    return torch.triu(hit, diagonal=1) & ~torch.eye(n, dtype=torch.bool, device=hit.device)


def minimum_distance(positions: Tensor, alive: Tensor) -> Tensor:
    """Smallest distance between any two alive agents over the frames, px (inf if none)."""
    d = torch.cdist(positions, positions)
    n = positions.shape[1]
    valid = alive[:, :, None] & alive[:, None, :] & ~torch.eye(n, dtype=torch.bool)
    return torch.where(valid, d, torch.full_like(d, float("inf"))).amin()
