"""Omega_n(t) among given candidate pairs (dataset neighbours, context agents).

In the environment every agent is simulated and `find_neighbours` searches them all. On dataset
windows the candidates are given, as packed edges (agent n, neighbour state); this module applies
the same rule to them: d < r_col, inside the +-omega view cone of n's velocity (full circle for a
stationary n), nearest ``max_neighbours`` kept.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def in_view(
    offset: Tensor, distance: Tensor, velocity: Tensor, r_col: float, omega: float
) -> Tensor:
    """``[...]`` bool: the neighbour at r_nj = ``offset`` (= p_n - p_j) is in n's neighbourhood.

    ``velocity`` is n's velocity broadcast to ``offset``'s shape. Coincident agents (d = 0) are
    only neighbours of a stationary agent, whose view is the full circle.
    """
    mask = distance < r_col
    if omega >= math.pi:
        return mask
    speed = torch.linalg.vector_norm(velocity, dim=-1)
    ahead = -(offset * velocity).sum(-1)  # (p_j - p_n) . v_n
    return mask & ((ahead > math.cos(omega) * distance * speed) | (speed == 0))


def rank_in_segment(segment: Tensor, distance: Tensor, n_segments: int) -> Tensor:
    """``[E]`` rank of each edge by distance among the edges of the same segment (0 = nearest)."""
    by_distance = torch.argsort(distance, stable=True)
    order = by_distance[torch.argsort(segment[by_distance], stable=True)]
    sorted_segment = segment[order]
    counts = torch.bincount(sorted_segment, minlength=n_segments)
    starts = counts.cumsum(0) - counts
    rank = torch.empty_like(segment)
    rank[order] = torch.arange(len(order), device=segment.device) - starts[sorted_segment]
    return rank


def select_candidates(
    offset: Tensor,
    agent_velocity: Tensor,
    segment: Tensor,
    n_segments: int,
    r_col: float,
    omega: float,
    max_neighbours: int,
) -> tuple[Tensor, Tensor]:
    """Which candidate edges are real neighbours. Returns (keep mask ``[E]``, distance ``[E]``).

    Args:
        offset: ``[E, 2]`` r_nj = p_n - p_j per candidate, px.
        agent_velocity: ``[E, 2]`` v_n of the edge's agent, px/s.
        segment: ``[E]`` id of the edge's agent (edges compete for the nearest-k slots per id).
        n_segments: number of distinct ids (upper bound).
    """
    distance = torch.linalg.vector_norm(offset, dim=-1)
    keep = in_view(offset, distance, agent_velocity, r_col, omega)
    if keep.any():
        masked = torch.where(keep, distance, torch.full_like(distance, math.inf))
        keep &= rank_in_segment(segment, masked, n_segments) < max_neighbours
    return keep, distance
