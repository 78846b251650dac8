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


def window_pairs(window_id: Tensor) -> tuple[Tensor, Tensor]:
    """``(i, j)`` agent rows of every unordered pair that shares a window, ``i != j`` (sparse).

    Agents are sorted by window (stable), and each agent at rank ``r`` of a window of ``n`` is
    paired with the ``n - 1 - r`` agents after it: ``sum_w n_w (n_w - 1) / 2`` pairs in all,
    enumerated with tensor ops (no loop over windows), so memory grows with the pairs that exist
    instead of ``A x A``.
    """
    device = window_id.device
    if window_id.numel() < 2:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return empty, empty
    order = torch.sort(window_id, stable=True).indices
    _, counts = torch.unique_consecutive(window_id[order], return_counts=True)
    starts = counts.cumsum(0) - counts
    rank = torch.arange(order.numel(), device=device) - torch.repeat_interleave(starts, counts)
    after = torch.repeat_interleave(counts, counts) - 1 - rank  # partners after each agent
    first = torch.repeat_interleave(torch.arange(order.numel(), device=device), after)
    offsets = after.cumsum(0) - after
    step = torch.arange(first.numel(), device=device) - offsets[first] + 1
    return order[first], order[first + step]


def pair_min_distance(trajectories: Tensor, i: Tensor, j: Tensor, chunk: int = 1 << 20) -> Tensor:
    """``[P]`` min over frames of the distance between agents ``i`` and ``j`` (chunked)."""
    out = trajectories.new_empty(i.shape)
    for s in range(0, i.numel(), chunk):
        a, b = i[s : s + chunk], j[s : s + chunk]
        out[s : s + chunk] = torch.linalg.vector_norm(
            trajectories[a] - trajectories[b], dim=-1
        ).amin(-1)
    return out


def window_collision_rate(
    trajectories: Tensor, window_id: Tensor, threshold: float
) -> tuple[int, int]:
    """(colliding pairs M, pairs considered) over windows: a pair of agents of the same window
    collides if their distance drops below ``threshold`` at any frame (spec 8).

    ``trajectories`` is ``[A, T, 2]``; pairs are only formed within a window (agents of different
    windows were never co-present), sparsely (`window_pairs`). Pool rates over windows as
    sum(M) / sum(pairs): the "per window" grouping.
    """
    i, j = window_pairs(window_id)
    if i.numel() == 0:
        return 0, 0
    d = pair_min_distance(trajectories, i, j)
    return int((d < threshold).sum()), int(i.numel())


def video_collision_rate(
    trajectories: Tensor,
    window_id: Tensor,
    video_id: Tensor,
    threshold: float,
    pedestrian_id: Tensor | None = None,
) -> tuple[int, int]:
    """(colliding pedestrian pairs M, sum over videos of N (N - 1) / 2): the "per video" grouping.

    N is the number of distinct pedestrians of a video that were evaluated: the pairs
    ``(video_id, pedestrian_id)``, where a negative ``pedestrian_id`` (unknown track) or
    ``pedestrian_id=None`` makes every agent row a pedestrian of its own. Every pair of a video's
    pedestrians enters the denominator, but only pairs predicted together in some window (which
    must lie in one video) can collide: a pedestrian pair counts once in M if it collides in any
    window they share (with overlapping windows the same two people meet in several). Pool rates
    over videos as sum(M) / sum(N (N - 1) / 2).
    """
    n_rows = video_id.numel()
    if n_rows == 0:
        return 0, 0
    rows = torch.arange(n_rows, device=video_id.device)
    ped = rows if pedestrian_id is None else pedestrian_id.to(torch.int64)
    # Unknown tracks (< 0) become unique ids that cannot clash with real ones.
    ped = torch.where(ped >= 0, ped, -1 - rows)
    keys = torch.stack([video_id.to(torch.int64), ped], 1)
    uniq, person = torch.unique(keys, dim=0, return_inverse=True)
    per_video = torch.unique(uniq[:, 0], return_counts=True)[1]
    total = int((per_video * (per_video - 1) // 2).sum())
    i, j = window_pairs(window_id)
    if i.numel() == 0:
        return 0, total
    hit = pair_min_distance(trajectories, i, j) < threshold
    a, b = person[i[hit]], person[j[hit]]
    a, b = torch.minimum(a, b), torch.maximum(a, b)
    pairs = torch.unique(torch.stack([a, b], 1), dim=0)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return int(pairs.shape[0]), total
