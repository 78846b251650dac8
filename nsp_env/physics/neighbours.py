"""The neighbourhood Omega_n(t): who repels whom (paper Fig. 4a, spec 2.2).

Agent j is a neighbour of agent n when both are alive, j != n, ||p_n - p_j|| < r_col and j lies
inside n's view cone, the +-omega sector around n's velocity. A stationary agent has no heading,
so it sees the full circle (project decision; the NSP code gives it no neighbours at all). Of the
qualifying agents the nearest ``max_neighbours`` are kept.

The result is *packed*: one row per real (n, j) pair, so the Collision-Network and the force run
on real pairs only, never on padded slots.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor


@dataclasses.dataclass(frozen=True)
class NeighbourPairs:
    """P directed pairs (n <- j): agent ``other`` repels agent ``agent`` in environment ``env``.

    Attributes:
        env: ``[P]`` int64 environment index b.
        agent: ``[P]`` int64 index n of the repelled agent.
        other: ``[P]`` int64 index j of the neighbour.
        offset: ``[P, 2]`` r_nj = p_n - p_j, px.
        distance: ``[P]`` ||r_nj||, px.
    """

    env: Tensor
    agent: Tensor
    other: Tensor
    offset: Tensor
    distance: Tensor

    def __len__(self) -> int:
        return int(self.env.shape[0])

    n_agents: int = 0  #: N, agent slots per environment (for flat indices)

    @property
    def flat_agent_index(self) -> Tensor:
        """``[P]`` index of the repelled agent in a flattened ``[B * N]`` layout."""
        return self.env * self.n_agents + self.agent

    @property
    def flat_other_index(self) -> Tensor:
        """``[P]`` index of the neighbour in a flattened ``[B * N]`` layout."""
        return self.env * self.n_agents + self.other


def in_neighbourhood(
    dx: Tensor, dy: Tensor, vx: Tensor, vy: Tensor, r_col: float, omega: float
) -> tuple[Tensor, Tensor]:
    """Geometric test of Omega_n for r_nj = (dx, dy) = p_n - p_j and v_n = (vx, vy) (broadcast).

    Returns (mask, d^2). The cone test cos(angle(p_j - p_n, v_n)) > cos(omega) is evaluated
    without square roots: with b = r_nj . v_n, it reads b < -cos(omega) |v_n| d, i.e. for
    omega < pi/2, b < 0 and b^2 > cos^2(omega) |v_n|^2 d^2. A stationary agent (v_n = 0) sees the
    full circle.
    """
    d2 = dx * dx + dy * dy
    mask = d2 < r_col * r_col
    if omega >= math.pi:
        return mask, d2
    behind = dx * vx + dy * vy
    speed2 = vx * vx + vy * vy
    c = math.cos(omega)
    if c > 0:
        in_cone = (behind < 0) & (behind * behind > (c * c) * speed2 * d2)
    else:
        in_cone = behind < -c * torch.sqrt(speed2 * d2)
    return mask & (in_cone | (speed2 == 0)), d2


def _keep_nearest(mask: Tensor, distance: Tensor, k: int, index: Tensor | None = None) -> Tensor:
    """Restrict each row of ``mask`` (last dim = candidates) to its k nearest entries.

    Ties in distance are broken by the smaller agent ``index`` (the candidates' agent indices,
    same shape as ``mask``; the column number when None), so the kept set does not depend on
    the order in which a search lists its candidates.
    """
    if mask.shape[-1] <= k or not bool((mask.sum(-1) > k).any()):
        return mask
    masked = torch.where(mask, distance, torch.full_like(distance, math.inf))
    if index is None:
        by_index = None
    else:
        by_index = index.argsort(dim=-1, stable=True)
        masked = masked.gather(-1, by_index)
    nearest = masked.argsort(dim=-1, stable=True)[..., :k]
    if by_index is not None:
        nearest = by_index.gather(-1, nearest)
    return mask & torch.zeros_like(mask).scatter_(-1, nearest, True)


def _keep_nearest_packed(row: Tensor, distance: Tensor, k: int, n_rows: int) -> Tensor | None:
    """``[P]`` bool: of packed pairs sorted by (row, candidate index), each row's k nearest;
    None when no row has more than k (all are kept).

    Ties in distance keep the smaller candidate index (stable sorts), as `_keep_nearest` does.
    """
    counts = torch.bincount(row, minlength=n_rows)
    if not bool((counts > k).any()):
        return None
    by_distance = distance.argsort(stable=True)
    order = by_distance[row[by_distance].argsort(stable=True)]  # by (row, distance, index)
    start = counts.cumsum(0) - counts
    rank = torch.arange(row.shape[0], device=row.device) - start[row[order]]
    keep = torch.zeros_like(row, dtype=torch.bool)
    keep[order] = rank < k
    return keep


def find_neighbours_dense(
    position: Tensor,
    velocity: Tensor,
    alive: Tensor,
    r_col: float,
    omega: float,
    max_neighbours: int,
) -> NeighbourPairs:
    """All-pairs search, O(N^2) time and memory: the reference, and fastest for small N.

    Only the distance test runs on all N^2 pairs; the few within r_col are packed first and the
    cone, alive and j != n tests run on them alone.
    """
    b, n, _ = position.shape
    x, y = position[..., 0], position[..., 1]
    dx = x[:, :, None] - x[:, None, :]  # r_nj = p_n - p_j
    dy = y[:, :, None] - y[:, None, :]
    d2 = dx * dx + dy * dy  # the same rounding as `in_neighbourhood`
    close = d2 < r_col * r_col  # NaN positions (allowed in dead slots) compare False
    close.diagonal(dim1=1, dim2=2).fill_(False)  # j != n
    if not bool(alive.all()):
        close &= alive[:, :, None] & alive[:, None, :]
    flat = close.view(-1).nonzero().squeeze(1)
    row, other = flat // n, flat % n  # row = b * N + n, the flat index of agent n
    # `index_select` gathers (2-3x faster than boolean-mask or advanced indexing here).
    pair_dx, pair_dy, pair_d2 = (t.view(-1).index_select(0, flat) for t in (dx, dy, d2))
    v = velocity.reshape(-1, 2).index_select(0, row)
    keep, _ = in_neighbourhood(pair_dx, pair_dy, v[:, 0], v[:, 1], r_col, omega)
    kept = keep.nonzero().squeeze(1)
    row, other, pair_dx, pair_dy, pair_d2 = (
        t.index_select(0, kept) for t in (row, other, pair_dx, pair_dy, pair_d2)
    )
    nearest = _keep_nearest_packed(row, pair_d2, max_neighbours, b * n)
    if nearest is not None:
        row, other, pair_dx, pair_dy, pair_d2 = (
            t[nearest] for t in (row, other, pair_dx, pair_dy, pair_d2)
        )
    return NeighbourPairs(
        env=row // n,
        agent=row % n,
        other=other,
        offset=torch.stack([pair_dx, pair_dy], -1),
        distance=torch.sqrt(pair_d2),
        n_agents=n,
    )


# 3 x 3 block of cells around an agent's own cell.
_CELL_OFFSETS = [(dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]


def find_neighbours_grid(
    position: Tensor,
    velocity: Tensor,
    alive: Tensor,
    r_col: float,
    omega: float,
    max_neighbours: int,
) -> NeighbourPairs:
    """Cell-list search on a grid of r_col cells: O(N M) time and memory, M = max cell load.

    Agents are bucketed into square cells of side r_col (cell indices are clamped to +-2^20,
    which keeps any two agents closer than r_col in adjacent cells; only occupied cells are
    stored); each agent then tests only the agents of its 3 x 3 block of cells.
    """
    b, n, _ = position.shape
    device = position.device
    flat_pos = position.reshape(b * n, 2)
    flat_vel = velocity.reshape(b * n, 2)
    flat_alive = alive.reshape(b * n)
    # Dead slots may hold any position (even NaN); they go to a sentinel bucket. Cell indices
    # are clamped to +-2^20 (a 1-Lipschitz map: agents closer than r_col stay in adjacent
    # cells), and only occupied cells are stored, so memory does not grow with the crowd's
    # spread (one agent far off the map must not allocate a huge grid).
    live_pos = torch.where(flat_alive[:, None], flat_pos.detach(), 0.0)
    limit = 1 << 20
    cell = torch.floor((live_pos / r_col).clamp(-limit, limit)).to(torch.int64) + (limit + 1)
    side = 2 * limit + 3  # cell +- 1 stays in [0, side)
    env_index = torch.arange(b, device=device).repeat_interleave(n)
    sentinel = torch.iinfo(torch.int64).max
    key = (env_index * side + cell[:, 1]) * side + cell[:, 0]
    key = torch.where(flat_alive, key, sentinel)
    cells, bucket, counts = torch.unique(key, return_inverse=True, return_counts=True)
    if not bool(flat_alive.any()):
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return NeighbourPairs(
            empty, empty, empty, position.new_zeros(0, 2), position.new_zeros(0), n
        )
    order = torch.argsort(bucket, stable=True)
    starts = counts.cumsum(0) - counts
    load = int(counts[cells != sentinel].max())

    # Candidate slots [A, 9, M]: the m-th agent of each of the 9 surrounding cells.
    shift = torch.tensor(_CELL_OFFSETS, dtype=torch.int64, device=device)  # [9, 2]
    around = cell[:, None, :] + shift[None]  # [A, 9, 2]
    around_key = (env_index[:, None] * side + around[..., 1]) * side + around[..., 0]
    where = torch.searchsorted(cells, around_key).clamp_max(cells.shape[0] - 1)
    occupied = cells[where] == around_key
    slot = torch.arange(load, device=device)
    valid = slot[None, None, :] < torch.where(occupied, counts[where], 0)[..., None]
    gather_at = (starts[where][..., None] + slot).clamp_max(b * n - 1)
    candidate = order[gather_at].reshape(b * n, 9 * load)  # flat agent index
    valid = valid.reshape(b * n, 9 * load)

    dx = flat_pos[:, 0:1] - flat_pos[candidate, 0]  # r_nj = p_n - p_j, [A, C]
    dy = flat_pos[:, 1:2] - flat_pos[candidate, 1]
    mask, d2 = in_neighbourhood(dx, dy, flat_vel[:, 0:1], flat_vel[:, 1:2], r_col, omega)
    self_index = torch.arange(b * n, device=device)[:, None]
    mask &= valid & flat_alive[:, None] & (candidate != self_index)
    mask = _keep_nearest(mask, d2, max_neighbours, index=candidate)
    row, col = mask.nonzero(as_tuple=True)
    other_flat = candidate[row, col]
    return NeighbourPairs(
        env=row // n,
        agent=row % n,
        other=other_flat % n,
        offset=torch.stack([dx[row, col], dy[row, col]], -1),
        distance=torch.sqrt(d2[row, col]),
        n_agents=n,
    )


#: Above this many agents per environment the grid search beats the all-pairs one.
DENSE_MAX_AGENTS = 256


def find_neighbours(
    position: Tensor,
    velocity: Tensor,
    alive: Tensor,
    r_col: float,
    omega: float,
    max_neighbours: int,
) -> NeighbourPairs:
    """Omega_n(t) for all agents of all environments, as packed pairs (spec 2.2).

    Dispatches to the all-pairs search for small crowds and the cell-list search for large ones;
    both give the same pairs (tests check this).
    """
    search = (
        find_neighbours_dense if position.shape[1] <= DENSE_MAX_AGENTS else find_neighbours_grid
    )
    return search(position, velocity, alive, r_col, omega, max_neighbours)
