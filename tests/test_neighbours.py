"""The neighbourhood Omega_n(t): radius, view cone, stationary agents, the 25 cap, dense == grid."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nsp_env.physics.neighbours import (
    DENSE_MAX_AGENTS,
    NeighbourPairs,
    find_neighbours,
    find_neighbours_dense,
    find_neighbours_grid,
)

R_COL = 100.0
OMEGA = math.pi / 3
SEARCHES = [find_neighbours_dense, find_neighbours_grid]


def reference_neighbours(
    pos: np.ndarray, vel: np.ndarray, alive: np.ndarray, r_col: float, omega: float, k: int
) -> set[tuple[int, int, int]]:
    """Plain per-agent loop, float64: {(b, n, j)} with j repelling n (spec 2.2 + project rules).

    Ties at the cap are broken by the smaller neighbour index.
    """
    out = set()
    b_count, n_count, _ = pos.shape
    pos = pos.astype(np.float64)
    vel = vel.astype(np.float64)
    for b in range(b_count):
        for n in range(n_count):
            if not alive[b, n]:
                continue
            speed = math.hypot(*vel[b, n])
            cands = []
            for j in range(n_count):
                if j == n or not alive[b, j]:
                    continue
                rel = pos[b, j] - pos[b, n]
                d = math.hypot(*rel)
                if not d < r_col:
                    continue
                if speed > 0 and omega < math.pi:
                    if d == 0:
                        continue  # no direction: the cosine is undefined
                    cos = float(rel @ vel[b, n]) / (d * speed)
                    if not cos > math.cos(omega):
                        continue
                cands.append((d, j))
            for _, j in sorted(cands)[:k]:
                out.add((b, n, j))
    return out


def as_set(pairs: NeighbourPairs) -> set[tuple[int, int, int]]:
    return set(zip(pairs.env.tolist(), pairs.agent.tolist(), pairs.other.tolist(), strict=True))


def sorted_pairs(pairs: NeighbourPairs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(keys [P, 3], offsets, distances) in (env, agent, other) order."""
    keys = torch.stack([pairs.env, pairs.agent, pairs.other], 1)
    n = max(pairs.n_agents, 1)
    order = torch.argsort((pairs.env * n + pairs.agent) * n + pairs.other)
    return keys[order], pairs.offset[order], pairs.distance[order]


def one_env(points, velocities=None, alive=None):
    pos = torch.tensor([points], dtype=torch.float32)
    vel = torch.zeros_like(pos) if velocities is None else torch.tensor([velocities]).float()
    al = torch.ones(pos.shape[:2], dtype=torch.bool) if alive is None else torch.tensor([alive])
    return pos, vel, al


# --------------------------------------------------------------------------- hand cases


@pytest.mark.parametrize("search", SEARCHES)
def test_radius_is_strict(search) -> None:
    # Agent 0 at the origin, stationary (full circle); others at 50, 99.9, 100, 150 px.
    pos, vel, alive = one_env([[0, 0], [50, 0], [0, 99.9], [-100, 0], [150, 0]])
    pairs = search(pos, vel, alive, R_COL, OMEGA, 25)
    assert {j for _, n, j in as_set(pairs) if n == 0} == {1, 2}


@pytest.mark.parametrize("search", SEARCHES)
def test_view_cone_half_angle(search) -> None:
    # Agent 0 walks +x. Neighbours at 59 deg and -59 deg are seen, 61 deg and behind are not.
    r = 45.0  # all pairs within r_col of each other
    pts = [[0.0, 0.0]]
    for deg in (0, 59, -59, 61, -61, 90, 180):
        a = math.radians(deg)
        pts.append([r * math.cos(a), r * math.sin(a)])
    vel = [[1.0, 0.0]] + [[0.0, 0.0]] * 7
    pos, v, alive = one_env(pts, vel)
    pairs = search(pos, v, alive, R_COL, OMEGA, 25)
    seen = {j for _, n, j in as_set(pairs) if n == 0}
    assert seen == {1, 2, 3}
    # The stationary agents see everyone within r_col, behind or not (full circle).
    assert {j for _, n, j in as_set(pairs) if n == 7} == {0, 1, 2, 3, 4, 5, 6}


@pytest.mark.parametrize("search", SEARCHES)
def test_cone_rotates_with_velocity(search) -> None:
    # Heading -y (up in the image): only the agent above is seen.
    pos, vel, alive = one_env(
        [[0, 0], [0, -40], [0, 40], [40, 0]], [[0, -3.0], [0, 0], [0, 0], [0, 0]]
    )
    pairs = search(pos, vel, alive, R_COL, OMEGA, 25)
    assert {j for _, n, j in as_set(pairs) if n == 0} == {1}


@pytest.mark.parametrize("search", SEARCHES)
def test_dead_agents_neither_see_nor_are_seen(search) -> None:
    pos, vel, alive = one_env([[0, 0], [10, 0], [20, 0]], alive=[True, False, True])
    got = as_set(search(pos, vel, alive, R_COL, OMEGA, 25))
    assert got == {(0, 0, 2), (0, 2, 0)}


@pytest.mark.parametrize("search", SEARCHES)
def test_environments_do_not_mix(search) -> None:
    pos = torch.tensor([[[0.0, 0.0], [5.0, 0.0]], [[1.0, 0.0], [500.0, 0.0]]])
    vel = torch.zeros_like(pos)
    alive = torch.ones(2, 2, dtype=torch.bool)
    assert as_set(search(pos, vel, alive, R_COL, OMEGA, 25)) == {(0, 0, 1), (0, 1, 0)}


@pytest.mark.parametrize("search", SEARCHES)
def test_cap_keeps_the_nearest(search) -> None:
    # 40 agents in a row at 1..40 px from agent 0 (stationary): the 25 nearest are 1..25.
    pts = [[0.0, 0.0]] + [[float(i), 0.0] for i in range(1, 41)]
    pos, vel, alive = one_env(pts)
    pairs = search(pos, vel, alive, R_COL, OMEGA, 25)
    assert {j for _, n, j in as_set(pairs) if n == 0} == set(range(1, 26))
    counts = torch.bincount(pairs.agent, minlength=41)
    assert int(counts.max()) == 25


@pytest.mark.parametrize("search", SEARCHES)
def test_offset_and_distance(search) -> None:
    pos, vel, alive = one_env([[10, 20], [13, 24]])
    pairs = search(pos, vel, alive, R_COL, OMEGA, 25)
    _, off, dist = sorted_pairs(pairs)
    # (0 <- 1): r_01 = p_0 - p_1 = (-3, -4); (1 <- 0): (3, 4).
    torch.testing.assert_close(off, torch.tensor([[-3.0, -4.0], [3.0, 4.0]]))
    torch.testing.assert_close(dist, torch.tensor([5.0, 5.0]))
    assert pairs.n_agents == 2
    torch.testing.assert_close(pairs.flat_agent_index, torch.tensor([0, 1]))


@pytest.mark.parametrize("search", SEARCHES)
def test_coincident_moving_agents_are_not_neighbours_but_stationary_ones_are(search) -> None:
    # A moving agent has no direction to a coincident one (the cone test is undefined there);
    # a stationary agent sees the full disc, including d = 0.
    pos, vel, alive = one_env([[5, 5], [5, 5]], [[1.0, 0.0], [0.0, 0.0]])
    assert as_set(search(pos, vel, alive, R_COL, OMEGA, 25)) == {(0, 1, 0)}


@pytest.mark.parametrize("cap", [1, 25])
def test_ties_at_the_cap_break_by_index(cap: int) -> None:
    # 90 stationary agents stacked on 3 points 30 px apart: every distance is tied many times,
    # and each agent has 89 candidates, so the cap binds. Both searches keep the same agents:
    # the nearest, ties to the smaller index.
    g = torch.Generator().manual_seed(3)
    spots = torch.tensor([[500.0, 500.0], [530.0, 500.0], [500.0, 530.0]])
    pos = spots[torch.randint(0, 3, (1, 90), generator=g)]
    vel = torch.zeros_like(pos)
    alive = torch.ones(1, 90, dtype=torch.bool)
    ref = reference_neighbours(pos.numpy(), vel.numpy(), alive.numpy(), R_COL, OMEGA, cap)
    for search in SEARCHES:
        pairs = search(pos, vel, alive, R_COL, OMEGA, cap)
        assert as_set(pairs) == ref
        assert torch.equal(torch.bincount(pairs.agent, minlength=90), torch.full((90,), cap))


def test_dispatch_threshold() -> None:
    g = torch.Generator().manual_seed(0)
    for n in (DENSE_MAX_AGENTS, DENSE_MAX_AGENTS + 1):
        pos = torch.rand(1, n, 2, generator=g) * 800
        vel = torch.randn(1, n, 2, generator=g)
        alive = torch.ones(1, n, dtype=torch.bool)
        got = as_set(find_neighbours(pos, vel, alive, R_COL, OMEGA, 25))
        ref = reference_neighbours(pos.numpy(), vel.numpy(), alive.numpy(), R_COL, OMEGA, 25)
        assert got == ref


def test_grid_handles_far_outliers() -> None:
    # One agent a million pixels away must not make the cell grid huge (memory) or wrong.
    g = torch.Generator().manual_seed(1)
    pos = torch.rand(2, 300, 2, generator=g) * 1000
    pos[0, 0] = torch.tensor([1e6, -1e6])
    pos[1, 5] = torch.tensor([-3e9, 2e9])
    pos[1, 6] = torch.tensor([-3e9, 2e9 + 10])
    vel = torch.randn(2, 300, 2, generator=g)
    vel[1, 6] = 0.0
    alive = torch.ones(2, 300, dtype=torch.bool)
    got = as_set(find_neighbours_grid(pos, vel, alive, R_COL, OMEGA, 25))
    assert (1, 6, 5) in got
    assert got == reference_neighbours(pos.numpy(), vel.numpy(), alive.numpy(), R_COL, OMEGA, 25)


def test_grid_ignores_dead_slots_with_garbage_positions() -> None:
    pos, vel, alive = one_env([[0, 0], [10, 0], [math.nan, math.inf]], alive=[True, True, False])
    got = as_set(find_neighbours_grid(pos, vel, alive, R_COL, OMEGA, 25))
    assert got == {(0, 0, 1), (0, 1, 0)}


@pytest.mark.parametrize("search", SEARCHES)
def test_no_alive_agents(search) -> None:
    pos, vel, alive = one_env([[0, 0], [1, 1]], alive=[False, False])
    pairs = search(pos, vel, alive, R_COL, OMEGA, 25)
    assert len(pairs) == 0 and pairs.offset.shape == (0, 2) and pairs.distance.shape == (0,)


# ------------------------------------------------------------- random crowds vs reference


@pytest.mark.parametrize("n", [40, 300])
@pytest.mark.parametrize("search", SEARCHES)
def test_random_crowd_matches_reference(search, n: int) -> None:
    g = torch.Generator().manual_seed(n)
    pos = torch.rand(2, n, 2, generator=g) * torch.tensor([900.0, 500.0]) - 50
    vel = torch.randn(2, n, 2, generator=g) * 30
    vel[torch.rand(2, n, generator=g) < 0.2] = 0.0  # stationary agents
    alive = torch.rand(2, n, generator=g) > 0.15
    got = as_set(search(pos, vel, alive, R_COL, OMEGA, 25))
    ref = reference_neighbours(pos.numpy(), vel.numpy(), alive.numpy(), R_COL, OMEGA, 25)
    assert len(ref) > n  # crowded enough to be a test
    assert got == ref


# Positions: a mix of a few lattice points (coincident agents, many per cell so the cap binds)
# and free floats inside and far outside a 1000 x 600 map.
_lattice = st.tuples(st.sampled_from([0.0, 3.0, 99.5, 100.0, 250.0]), st.sampled_from([0.0, 7.0]))
_free = st.tuples(st.floats(-400, 1400, allow_nan=False, width=32), st.floats(-400, 1000, width=32))
_velocity = st.one_of(
    st.just((0.0, 0.0)),
    st.tuples(st.sampled_from([-1.0, 0.0, 1.0]), st.sampled_from([-1.0, 0.0, 1.0])),
    st.tuples(st.floats(-50, 50, width=32), st.floats(-50, 50, width=32)),
)
_agent = st.tuples(st.one_of(_lattice, _free), _velocity, st.booleans() | st.just(True))


@settings(
    max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    crowd=st.lists(_agent, min_size=1, max_size=70),
    n_envs=st.integers(1, 2),
    cap=st.sampled_from([1, 3, 25]),
    omega=st.sampled_from([OMEGA, math.pi / 6, math.pi]),
)
def test_dense_equals_grid(crowd, n_envs: int, cap: int, omega: float) -> None:
    pos = torch.tensor([[p for p, _, _ in crowd]] * n_envs, dtype=torch.float32)
    vel = torch.tensor([[v for _, v, _ in crowd]] * n_envs, dtype=torch.float32)
    alive = torch.tensor([[a for _, _, a in crowd]] * n_envs)
    if n_envs == 2:  # make the two environments differ
        pos[1] = pos[1].flip(0)
        alive[1] = alive[1].flip(0)
    dense = find_neighbours_dense(pos, vel, alive, R_COL, omega, cap)
    grid = find_neighbours_grid(pos, vel, alive, R_COL, omega, cap)
    kd, od, dd = sorted_pairs(dense)
    kg, og, dg = sorted_pairs(grid)
    assert torch.equal(kd, kg)
    torch.testing.assert_close(od, og, rtol=0, atol=0)
    torch.testing.assert_close(dd, dg, rtol=0, atol=0)
    ref = reference_neighbours(pos.numpy(), vel.numpy(), alive.numpy(), R_COL, omega, cap)
    # Float32 vs float64 may disagree only for pairs at the radius/cone/cap boundary.
    assert len(as_set(dense) ^ ref) <= max(2, len(ref) // 50)
    # No agent ever exceeds the cap.
    if len(dense):
        assert int(torch.bincount(dense.flat_agent_index).max()) <= cap
