"""Test-time sampling (Y-net's trick, spec 5): many candidate goals condensed by k-means into
the K goals kept, which spreads the K goals over the modes of the sampler's distribution
instead of letting them pile up on its peak. Batched over pedestrians."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from nsp_env.goals.walkable import prefer_walkable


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
    weights |= (count < k)[:, None]
    return kmeans(ordered, k, iters, weights.to(candidates.dtype)).transpose(0, 1)
