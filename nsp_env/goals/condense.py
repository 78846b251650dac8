"""From candidate goals to the K goals a sampler returns, batched over pedestrians.

Test-time sampling (Y-net's trick, spec 5): many candidates condensed by k-means into the K
goals, which spreads them over the modes of the sampler's distribution instead of letting them
pile up on its peak; the right thing for a best-of-K protocol. Without it, the K goals are K
independent draws; the right thing for a simulation that needs one plausible goal per
pedestrian. Either way the goals can be kept to walkable cells.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from nsp_env.goals.walkable import prefer_walkable

#: Without condensing, draws per goal kept when goals must be walkable (walkable ones first).
CANDIDATE_FACTOR = 2

#: Entries (pedestrians x candidates x goals) of one k-means block: 64 MB per table.
KMEANS_ENTRIES = 1 << 24


def kmeans(points: Tensor, k: int, iters: int, weights: Tensor | None = None) -> Tensor:
    """``[A, k, 2]`` centres of batched Lloyd k-means on ``points`` ``[A, n, 2]``.

    Initialised with the first k points; ``weights`` ``[A, n]`` (default all ones) weigh each
    point's pull on its centre, so a zero-weight point takes part in no mean. A cluster that
    empties (or holds only zero weights) keeps its centre.
    """
    centres = points[:, :k].clone()
    for _ in range(iters):
        assign = torch.cdist(points, centres).argmin(-1)  # [A, n]
        member = nn.functional.one_hot(assign, k).to(points.dtype)  # [A, n, k]
        if weights is not None:
            member = member * weights[..., None]
        mass = member.sum(1)  # [A, k]
        sums = torch.einsum("ank,anj->akj", member, points)
        centres = torch.where(mass[..., None] > 0, sums / mass.clamp_min(1e-12)[..., None], centres)
    return centres


def condense_walkable(candidates: Tensor, walkable: Tensor, k: int, iters: int) -> Tensor:
    """``[k, A, 2]`` goals: k-means centres of each pedestrian's walkable ``candidates``
    ``[C, A, 2]`` (``walkable`` ``[C, A]`` bool), seeded with its first k walkable ones.

    A pedestrian with fewer than k walkable candidates clusters all of them, walkable first
    (there is nothing better to offer it).
    """
    c = candidates.shape[0]
    if k > c:
        raise ValueError(f"asked for {k} goals from {c} candidates")
    ordered = prefer_walkable(candidates, walkable, c).transpose(0, 1)  # [A, C, 2]
    count = walkable.sum(0)  # [A]
    weights = torch.arange(c)[None] < count[:, None]  # walkable ones come first
    weights = (weights | (count < k)[:, None]).to(candidates.dtype)
    # A block of pedestrians at a time bounds the [A, C, k] distance and membership tables.
    block = max(1, KMEANS_ENTRIES // (c * k))
    centres = [
        kmeans(ordered[i : i + block], k, iters, weights[i : i + block])
        for i in range(0, ordered.shape[0], block)
    ]
    return torch.cat(centres).transpose(0, 1)


def snap_to_walkable(
    goals: Tensor, goal_walkable: Tensor, candidates: Tensor, walkable: Tensor
) -> Tensor:
    """``goals`` ``[k, A, 2]`` with each goal off the walkable cells (``goal_walkable``
    ``[k, A]`` false) moved to the nearest walkable one of its pedestrian's ``candidates``
    ``[C, A, 2]`` (``walkable`` ``[C, A]``). A k-means centre is a mean of walkable points, so
    on a curved walkway or beside a wall it can fall on an obstacle. A pedestrian without a
    walkable candidate keeps its goals."""
    off = ~goal_walkable & walkable.any(0)[None]
    if not off.any():
        return goals
    slot, agent = off.nonzero(as_tuple=True)  # only the goals that move
    dist = torch.linalg.vector_norm(candidates[:, agent] - goals[slot, agent][None], dim=-1)
    nearest = dist.masked_fill(~walkable[:, agent], float("inf")).argmin(0)
    snapped = goals.clone()
    snapped[slot, agent] = candidates[nearest, agent]
    return snapped


def candidates_needed(k: int, condense: bool, walkable_only: bool, condensed_from: int) -> int:
    """How many candidates `pick_goals` wants for ``k`` goals."""
    if condense:
        return max(condensed_from, k)
    return CANDIDATE_FACTOR * k if walkable_only else k


def pick_goals(
    candidates: Tensor,
    k: int,
    walkable: Callable[[Tensor], Tensor],
    condense: bool,
    walkable_only: bool,
    kmeans_iters: int,
) -> Tensor:
    """``[k, A, 2]`` goals from ``candidates`` ``[C, A, 2]`` (C from `candidates_needed`).

    Args:
        walkable: ``[..., A, 2]`` points -> ``[..., A]`` bool, the pedestrians' maps.
        condense: k-means centres (test-time sampling) instead of the first k draws.
        walkable_only: condense only the walkable candidates and move a centre off the walkable
            cells to the nearest walkable candidate; without condensing, keep the walkable
            candidates first.
    """
    if not walkable_only:
        if not condense:
            return candidates[:k]
        everywhere = torch.ones(candidates.shape[:2], dtype=torch.bool)
        return condense_walkable(candidates, everywhere, k, kmeans_iters)
    on_walkable = walkable(candidates)
    if not condense:
        return prefer_walkable(candidates, on_walkable, k)
    centres = condense_walkable(candidates, on_walkable, k, kmeans_iters)
    return snap_to_walkable(centres, walkable(centres), candidates, on_walkable)
