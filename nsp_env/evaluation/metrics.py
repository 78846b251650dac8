"""Trajectory metrics with best-of-K selection (paper section 4.2, spec 6)."""

from __future__ import annotations

import torch
from torch import Tensor


def best_of_k(samples: Tensor, truth: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """min-over-K ADE and FDE per agent, chosen separately as in the NSP code.

    Args:
        samples: ``[K, A, T, 2]`` predicted futures.
        truth: ``[A, T, 2]`` ground truth.

    Returns:
        (ADE ``[A]``, FDE ``[A]``, index ``[A]`` of the min-ADE sample).
    """
    err = torch.linalg.vector_norm(samples - truth[None], dim=-1)  # [K, A, T]
    ade = err.mean(-1)
    fde = err[..., -1]
    return ade.min(0).values, fde.min(0).values, ade.argmin(0)


def window_collision_rate(
    trajectories: Tensor, window_id: Tensor, threshold: float
) -> tuple[int, int]:
    """(colliding pairs M, pairs considered) over windows: a pair of agents of the same window
    collides if their distance drops below ``threshold`` at any frame (spec 8).

    ``trajectories`` is ``[A, T, 2]``; pairs are only formed within a window (agents of different
    windows were never co-present). Pool rates over windows as sum(M) / sum(pairs).
    """
    same = window_id[:, None] == window_id[None, :]
    upper = torch.triu(torch.ones_like(same), diagonal=1)
    candidates = (same & upper).nonzero(as_tuple=True)
    if candidates[0].numel() == 0:
        return 0, 0
    i, j = candidates
    d = torch.linalg.vector_norm(trajectories[i] - trajectories[j], dim=-1)  # [P, T]
    return int((d.amin(-1) < threshold).sum()), int(i.numel())
