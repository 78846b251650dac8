"""Inter-agent repulsion F_col (paper eq. 5, spec 2.2).

U_nj = r_col k_nj exp(-||r_nj|| / r_col), and F_col^n = -grad_{r_nj} sum_j U_nj, whose analytic form

    F_col^n = sum_j k_nj exp(-d_nj / r_col) r_nj / d_nj,    d_nj = ||r_nj||, r_nj = p_n - p_j.

Each pair pushes n away from j with magnitude k_nj exp(-d / r_col): at most k_nj, k_nj / e at r_col.
"""

from __future__ import annotations

import torch
from torch import Tensor

from nsp_env.physics.neighbours import NeighbourPairs

#: Distances below this are treated as coincident agents, px.
COINCIDENT_PX = 1e-4


def pair_repulsion(
    offset: Tensor, distance: Tensor, k: Tensor, r_col: float, tie_sign: Tensor | None = None
) -> Tensor:
    """``[P, 2]`` force of j on n for each pair, px/s^2; k ``[P]`` (or scalar) in px/s^2.

    Coincident agents have no direction to push along; they are pushed apart along +-x, with
    ``tie_sign`` ``[P]`` (+1 or -1, opposite for the two members of a pair) choosing the side.
    """
    safe = distance.clamp_min(COINCIDENT_PX)
    unit = offset / safe.unsqueeze(-1)
    coincident = (distance < COINCIDENT_PX).unsqueeze(-1)
    if bool(coincident.any()):
        fallback = torch.zeros_like(offset)
        fallback[:, 0] = 1.0 if tie_sign is None else tie_sign.to(offset.dtype)
        unit = torch.where(coincident, fallback, unit)
    magnitude = k * torch.exp(-distance / r_col)
    return magnitude.unsqueeze(-1) * unit


def pedestrian_repulsion(
    pairs: NeighbourPairs, k: Tensor, r_col: float, n_envs: int, n_agents: int
) -> Tensor:
    """F_col for every agent, ``[B, N, 2]`` px/s^2, summed over its packed neighbour pairs."""
    tie_sign = torch.where(pairs.agent > pairs.other, 1.0, -1.0)
    per_pair = pair_repulsion(pairs.offset, pairs.distance, k, r_col, tie_sign)
    total = per_pair.new_zeros(n_envs * n_agents, 2)
    total.index_add_(0, pairs.flat_agent_index, per_pair)
    return total.view(n_envs, n_agents, 2)
