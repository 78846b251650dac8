"""The three NSP-SFM forces, each against hand-computable cases, gradchecks and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from nsp_env.physics import (
    CrowdState,
    FixedParameters,
    ForceConfig,
    ObstacleField,
    compute_forces,
    desired_velocity,
    find_neighbours,
    goal_attraction,
    pair_repulsion,
    pedestrian_repulsion,
)
from nsp_env.physics.neighbours import NeighbourPairs

F64 = torch.float64
DT = 0.4
R_COL = 100.0
R_ENV = 50.0
K_ENV = 65.0

# A 120 x 100 (W x H) free map with one obstacle block, columns 60..69 and rows 40..49. Its
# pixel centres average to (65.0, 45.0) px.
W, H = 120, 100
BLOCK = (slice(40, 50), slice(60, 70))  # [rows, cols]
BLOCK_CENTROID = (65.0, 45.0)


def block_field(weak_block: tuple[slice, slice] | None = None, border_column: bool = False):
    obstacle = np.zeros((H, W), dtype=bool)
    obstacle[BLOCK] = True
    if border_column:
        obstacle[:, W - 1] = True
    weak = np.zeros_like(obstacle)
    if weak_block is not None:
        weak[weak_block] = True
    return ObstacleField(obstacle, weak)


def env_force(field, position, velocity, k_env=K_ENV, lambda_weak=0.2, min_distance=1.0):
    pos = torch.tensor(position, dtype=F64).reshape(1, -1, 2)
    vel = torch.tensor(velocity, dtype=F64).reshape(1, -1, 2)
    return field.repulsion(pos, vel, k_env, R_ENV, lambda_weak, min_distance)[0]


def inverse_distance(p, c, k=K_ENV):
    """k (p - c) / |p - c|^2, by hand."""
    dx, dy = p[0] - c[0], p[1] - c[1]
    d2 = dx * dx + dy * dy
    return [k * dx / d2, k * dy / d2]


# ------------------------------------------------------------------------------ F_goal


def test_desired_velocity_is_distance_over_time_left() -> None:
    pos = torch.tensor([[[10.0, 20.0], [0.0, 0.0]]], dtype=F64)
    goal = torch.tensor([[[70.0, -40.0], [0.0, 12.0]]], dtype=F64)
    time_left = torch.tensor([[4.0, 2.4]], dtype=F64)
    v = desired_velocity(pos, goal, time_left, DT)
    torch.testing.assert_close(v, torch.tensor([[[15.0, -15.0], [0.0, 5.0]]], dtype=F64))


@pytest.mark.parametrize("time_left", [DT, 0.3, 1e-9, 0.0, -0.4, -100.0])
def test_desired_velocity_floors_time_left_at_one_step(time_left: float) -> None:
    pos = torch.tensor([[[0.0, 0.0]]], dtype=F64)
    goal = torch.tensor([[[6.0, -8.0]]], dtype=F64)
    v = desired_velocity(pos, goal, torch.tensor([[time_left]], dtype=F64), DT)
    # Last step or missed deadline: aim to arrive within one step of dt.
    torch.testing.assert_close(v, torch.tensor([[[6.0 / DT, -8.0 / DT]]], dtype=F64))


def test_desired_velocity_cap() -> None:
    pos = torch.zeros(1, 3, 2, dtype=F64)
    goal = torch.tensor([[[300.0, 400.0], [3.0, 4.0], [0.0, 0.0]]], dtype=F64)
    time_left = torch.ones(1, 3, dtype=F64)
    v = desired_velocity(pos, goal, time_left, DT, max_speed=50.0)
    # |v_des| = 500 is capped to 50 along the same direction; 5 < 50 is unchanged; at the goal 0.
    torch.testing.assert_close(v, torch.tensor([[[30.0, 40.0], [3.0, 4.0], [0.0, 0.0]]], dtype=F64))


def test_goal_attraction_relaxes_towards_desired_velocity() -> None:
    v = torch.tensor([[[1.0, 2.0], [-3.0, 0.5]]], dtype=F64)
    v_des = torch.tensor([[[5.0, -2.0], [-3.0, 0.5]]], dtype=F64)
    tau = torch.tensor([[0.5, 1.3]], dtype=F64)
    f = goal_attraction(v, v_des, tau)
    torch.testing.assert_close(f, torch.tensor([[[8.0, -8.0], [0.0, 0.0]]], dtype=F64))


def _single_agent_state(position, velocity, goal, time_left, dtype=F64):
    return CrowdState(
        position=torch.tensor([[position]], dtype=dtype),
        velocity=torch.tensor([[velocity]], dtype=dtype),
        goal=torch.tensor([[goal]], dtype=dtype),
        time_left=torch.tensor([[time_left]], dtype=dtype),
        alive=torch.ones(1, 1, dtype=torch.bool),
    )


def test_stationary_agent_ten_px_from_goal_on_its_last_step() -> None:
    # 10 px away along (0.6, 0.8), one step of 0.4 s left, tau = 0.5 s, free map:
    # v_des = 10 / 0.4 = 25 px/s, a = (25 - 0) / 0.5 = 50 px/s^2 towards the goal.
    field = ObstacleField(np.zeros((H, W), bool), np.zeros((H, W), bool))
    state = _single_agent_state([30.0, 30.0], [0.0, 0.0], [36.0, 38.0], DT)
    forces, pairs, _ = compute_forces(
        state, field, FixedParameters(tau=0.5, k_pair=25, k_env=65), ForceConfig(dt=DT)
    )
    assert len(pairs) == 0
    torch.testing.assert_close(forces.goal, torch.tensor([[[30.0, 40.0]]], dtype=F64))
    torch.testing.assert_close(forces.total, forces.goal)


# ------------------------------------------------------------------------------- F_col


@pytest.mark.parametrize("d", [0.5, 15.0, 42.0, 99.0])
@pytest.mark.parametrize("k", [25.0, 50.0])
def test_pair_magnitude_and_direction(d: float, k: float) -> None:
    # Neighbour j sits at angle 30 deg from n, distance d: n is pushed the other way.
    a = math.radians(30.0)
    offset = torch.tensor([[-d * math.cos(a), -d * math.sin(a)]], dtype=F64)  # p_n - p_j
    f = pair_repulsion(offset, torch.tensor([d], dtype=F64), torch.tensor([k], dtype=F64), R_COL)
    expected = k * math.exp(-d / R_COL) * torch.tensor([[-math.cos(a), -math.sin(a)]], dtype=F64)
    torch.testing.assert_close(f, expected)


def test_pair_force_at_r_col_is_k_over_e() -> None:
    f = pair_repulsion(
        torch.tensor([[0.0, R_COL]], dtype=F64),
        torch.tensor([R_COL], dtype=F64),
        torch.tensor([40.0], dtype=F64),
        R_COL,
    )
    torch.testing.assert_close(f, torch.tensor([[0.0, 40.0 / math.e]], dtype=F64))


def _stationary(points, dtype=F64):
    pos = torch.tensor([points], dtype=dtype)
    return pos, torch.zeros_like(pos), torch.ones(pos.shape[:2], dtype=torch.bool)


def _f_col(points, k=25.0):
    pos, vel, alive = _stationary(points)
    pairs = find_neighbours(pos, vel, alive, R_COL, math.pi / 3, 25)
    k_pair = torch.full((len(pairs),), k, dtype=F64)
    return pedestrian_repulsion(pairs, k_pair, R_COL, 1, pos.shape[1])[0], pairs


def test_two_agents_repel_symmetrically() -> None:
    f, pairs = _f_col([[100.0, 100.0], [130.0, 140.0]], k=25.0)  # d = 50
    assert len(pairs) == 2
    mag = 25.0 * math.exp(-0.5)
    torch.testing.assert_close(f[0], torch.tensor([-0.6 * mag, -0.8 * mag], dtype=F64))
    torch.testing.assert_close(f[1], -f[0])


@pytest.mark.parametrize("d", [R_COL, R_COL + 1e-3, 250.0])
def test_no_pair_at_or_beyond_r_col(d: float) -> None:
    f, pairs = _f_col([[0.0, 0.0], [d, 0.0]])
    assert len(pairs) == 0
    assert torch.equal(f, torch.zeros_like(f))


def test_coincident_agents_get_finite_opposite_forces() -> None:
    f, pairs = _f_col([[50.0, 50.0], [50.0, 50.0]], k=30.0)
    assert len(pairs) == 2
    assert torch.isfinite(f).all()
    torch.testing.assert_close(f[0] + f[1], torch.zeros(2, dtype=F64))
    # Full strength (exp(0) = 1) along the x axis.
    torch.testing.assert_close(f.norm(dim=-1), torch.tensor([30.0, 30.0], dtype=F64))


def test_coincident_pair_force_float32_without_tie_sign() -> None:
    f = pair_repulsion(torch.zeros(1, 2), torch.zeros(1), torch.tensor([10.0]), R_COL)
    assert torch.isfinite(f).all() and math.isclose(float(f.norm()), 10.0, rel_tol=1e-6)


def test_sum_over_neighbours_is_sum_of_pair_forces() -> None:
    pts = [
        [200.0, 200.0],
        [230.0, 200.0],
        [200.0, 260.0],
        [150.0, 170.0],
        [205.0, 195.0],
        [400.0, 400.0],
    ]  # the last is out of range
    k = 25.0
    f, pairs = _f_col(pts, k=k)
    p0 = np.array(pts[0])
    expected = np.zeros(2)
    for q in pts[1:]:
        r = p0 - np.array(q)
        d = np.linalg.norm(r)
        if d < R_COL:
            expected += k * math.exp(-d / R_COL) * r / d
    torch.testing.assert_close(f[0], torch.tensor(expected, dtype=F64))
    assert torch.equal(f[5], torch.zeros(2, dtype=F64))


def test_per_pair_k_is_used() -> None:
    pos, vel, alive = _stationary([[0.0, 0.0], [10.0, 0.0], [0.0, 20.0]])
    pairs = find_neighbours(pos, vel, alive, R_COL, math.pi / 3, 25)
    k = torch.arange(1, len(pairs) + 1, dtype=F64) * 7.0
    f = pedestrian_repulsion(pairs, k, R_COL, 1, 3)[0]
    expected = torch.zeros(3, 2, dtype=F64)
    for p in range(len(pairs)):
        n = int(pairs.agent[p])
        expected[n] += (
            k[p] * torch.exp(-pairs.distance[p] / R_COL) * (pairs.offset[p] / pairs.distance[p])
        )
    torch.testing.assert_close(f, expected)


# ------------------------------------------------------------------------------- F_env

# Agent positions and velocities whose quadrant view box holds the whole block.
TOWARDS_BLOCK = [
    ("+x", [40.3, 44.2], [5.0, 0.0]),
    ("-x", [90.5, 45.5], [-3.0, 0.0]),
    ("+y", [65.2, 20.7], [0.0, 2.0]),
    ("-y", [64.0, 75.0], [0.0, -2.0]),
    ("+x+y", [45.5, 25.5], [1.0, 3.0]),
    ("-x-y", [85.5, 65.5], [-2.0, -1.0]),
    ("+x-y", [45.5, 65.5], [4.0, -1.0]),
    ("-x+y", [85.5, 25.5], [-1.0, 1.0]),
]


@pytest.mark.parametrize(("name", "position", "velocity"), TOWARDS_BLOCK)
def test_env_force_towards_block(name: str, position, velocity) -> None:
    field = block_field()
    f = env_force(field, [position], [velocity])[0]
    expected = torch.tensor(inverse_distance(position, BLOCK_CENTROID), dtype=F64)
    torch.testing.assert_close(f, expected)
    # It pushes away from the block: opposite to the direction to the centroid.
    to_block = torch.tensor(BLOCK_CENTROID, dtype=F64) - torch.tensor(position, dtype=F64)
    assert float(f @ to_block) < 0


def test_env_force_uses_only_pixels_inside_the_box() -> None:
    # Moving +x at row 70: rows [45, 95) hold block rows 45..49 only; centroid (65, 47.5).
    position = [40.3, 70.0]
    f = env_force(block_field(), [position], [[1.0, 0.0]])[0]
    torch.testing.assert_close(f, torch.tensor(inverse_distance(position, (65.0, 47.5)), dtype=F64))


@pytest.mark.parametrize(
    ("position", "velocity"),
    [
        ([40.3, 44.2], [-5.0, 0.0]),  # block behind (the +x side), walking -x
        ([80.0, 45.0], [5.0, 0.0]),  # walked past it
        ([65.0, 20.0], [0.0, -1.0]),  # above it, walking up
        ([65.0, 80.0], [0.0, 1.0]),  # below it, walking down
        ([45.5, 25.5], [-1.0, -1.0]),  # diagonal, away
        ([60.5, 45.5], [-1.0, 0.0]),  # the -x box [X - R, X) excludes the agent's own column
    ],
)
def test_env_force_zero_when_walking_away(position, velocity) -> None:
    f = env_force(block_field(), [position], [velocity])[0]
    assert torch.equal(f, torch.zeros(2, dtype=F64))


def test_stationary_agent_sees_a_centred_box() -> None:
    field = block_field()
    # Box [X - 25, X + 25) on both axes. At (65.5, 30.5): rows [5, 55) hold the whole block.
    f = env_force(field, [[65.5, 30.5]], [[0.0, 0.0]])[0]
    torch.testing.assert_close(
        f, torch.tensor(inverse_distance([65.5, 30.5], (65.0, 45.0)), dtype=F64)
    )
    # At (65.5, 20.5): rows [0, 45) hold block rows 40..44 only, centroid y = 42.5.
    f = env_force(field, [[65.5, 20.5]], [[0.0, 0.0]])[0]
    torch.testing.assert_close(
        f, torch.tensor(inverse_distance([65.5, 20.5], (65.0, 42.5)), dtype=F64)
    )
    # Zero velocity on one axis only: centred on that axis, quadrant on the other.
    # Walking +x at (30.5, 60.5): cols [30, 80), rows [35, 85) -> whole block.
    f = env_force(field, [[30.5, 60.5]], [[2.0, 0.0]])[0]
    torch.testing.assert_close(
        f, torch.tensor(inverse_distance([30.5, 60.5], (65.0, 45.0)), dtype=F64)
    )
    # At (30.5, 75.5) the centred rows [50, 100) miss the block (rows 40..49).
    f = env_force(field, [[30.5, 75.5]], [[2.0, 0.0]])[0]
    assert torch.equal(f, torch.zeros(2, dtype=F64))


def test_weak_pixels_weigh_lambda_weak() -> None:
    # A weak block at columns 60..69, rows 60..69 (centroid (65, 65)) next to the obstacle.
    field = block_field(weak_block=(slice(60, 70), slice(60, 70)))
    p = [45.5, 50.5]
    f = env_force(field, [p], [[1.0, 1.0]], lambda_weak=0.2)[0]  # box cols [45, 95) rows [50, 100)
    # Only obstacle rows >= 50 count: none. Weak: whole block.
    torch.testing.assert_close(f, 0.2 * torch.tensor(inverse_distance(p, (65.0, 65.0)), dtype=F64))
    p = [45.5, 35.5]  # box rows [35, 85): both blocks, two separate centroids
    f = env_force(field, [p], [[1.0, 1.0]], lambda_weak=0.2)[0]
    expected = np.array(inverse_distance(p, BLOCK_CENTROID)) + 0.2 * np.array(
        inverse_distance(p, (65.0, 65.0))
    )
    torch.testing.assert_close(f, torch.tensor(expected, dtype=F64))
    f0 = env_force(field, [p], [[1.0, 1.0]], lambda_weak=0.0)[0]
    torch.testing.assert_close(f0, torch.tensor(inverse_distance(p, BLOCK_CENTROID), dtype=F64))


def test_k_env_scales_and_may_be_per_agent() -> None:
    field = block_field()
    pos = [[40.3, 44.2], [90.5, 45.5]]
    vel = [[5.0, 0.0], [-3.0, 0.0]]
    base = env_force(field, pos, vel, k_env=1.0)
    per_agent = env_force(field, pos, vel, k_env=torch.tensor([[10.0, 3.0]], dtype=F64))
    torch.testing.assert_close(per_agent, base * torch.tensor([[10.0], [3.0]], dtype=F64))


@pytest.mark.parametrize(
    ("position", "velocity", "centroid"),
    [
        # At the right border walking out: box cols [118, 168) clipped to [118, 120): the
        # border column's pixels in rows [25, 75), centroid (119.5, 50.0).
        ([118.5, 50.5], [3.0, 0.0], (119.5, 50.0)),
        # Outside the map walking back in: cols [75, 125) clipped to [75, 120).
        ([125.0, 50.5], [-3.0, 0.0], (119.5, 50.0)),
        # On the last column itself walking out (+x box includes its own column).
        ([119.9, 10.2], [1.0, 1.0], (119.5, 35.0)),
    ],
)
def test_env_box_clipped_at_map_border(position, velocity, centroid) -> None:
    field = block_field(border_column=True)
    f = env_force(field, [position], [velocity])[0]
    torch.testing.assert_close(f, torch.tensor(inverse_distance(position, centroid), dtype=F64))


@pytest.mark.parametrize(
    ("position", "velocity"),
    [
        ([0.2, 0.3], [-1.0, -1.0]),  # top-left corner, walking out of the map
        ([-30.0, 50.0], [-1.0, 0.0]),  # outside, walking away
        ([500.0, -500.0], [0.0, 0.0]),  # far outside, stationary
        ([119.99, 99.99], [1.0, 1.0]),  # bottom-right corner, walking out
        ([-1e9, 1e9], [-1.0, 1.0]),
        ([0.0, 0.0], [0.0, 0.0]),
    ],
)
def test_env_force_at_and_beyond_border_is_finite(position, velocity) -> None:
    field = block_field(border_column=True)
    f = env_force(field, [position], [velocity])
    assert torch.isfinite(f).all()
    if position[0] < 0 or position[1] < 0:
        assert torch.equal(f, torch.zeros_like(f))  # nothing of the map is in the box


def test_agent_on_the_centroid_gets_a_bounded_force() -> None:
    field = block_field()
    # Stationary on the block's centroid: delta = 0, the distance is raised to min_distance.
    f = env_force(field, [[65.0, 45.0]], [[0.0, 0.0]])
    assert torch.isfinite(f).all() and torch.equal(f, torch.zeros_like(f))
    # Just off it: |F| = k |delta| / max(|delta|^2, m^2) <= k / m.
    for off in (1e-6, 0.05, 0.3, 0.99):
        for min_distance in (1.0, 2.0):
            f = env_force(field, [[65.0 + off, 45.0]], [[0.0, 0.0]], min_distance=min_distance)
            expected = K_ENV * off / min_distance**2
            torch.testing.assert_close(f[0], torch.tensor([expected, 0.0], dtype=F64))
            assert float(f.norm()) <= K_ENV / min_distance + 1e-9


def test_free_map_has_no_env_force() -> None:
    field = ObstacleField(np.zeros((H, W), bool), np.zeros((H, W), bool))
    g = torch.Generator().manual_seed(0)
    pos = torch.rand(2, 50, 2, generator=g, dtype=F64) * 200 - 40
    vel = torch.randn(2, 50, 2, generator=g, dtype=F64)
    f = field.repulsion(pos, vel, K_ENV, R_ENV, 0.2)
    assert torch.equal(f, torch.zeros_like(f))


def test_mismatched_masks_rejected() -> None:
    with pytest.raises(ValueError, match="equal shape"):
        ObstacleField(np.zeros((4, 5), bool), np.zeros((5, 4), bool))


# ---------------------------------------------------------------------------- gradchecks


def test_gradcheck_goal() -> None:
    g = torch.Generator().manual_seed(0)
    goal = torch.tensor([[[300.0, 40.0], [10.0, 10.0], [0.0, 0.0]]], dtype=F64)
    time_left = torch.tensor([[3.2, 0.1, 1.0]], dtype=F64)
    pos = (torch.rand(1, 3, 2, generator=g, dtype=F64) * 100).requires_grad_()
    vel = torch.randn(1, 3, 2, generator=g, dtype=F64).requires_grad_()
    tau = (torch.rand(1, 3, generator=g, dtype=F64) + 0.4).requires_grad_()

    def f_goal(p, v, t, max_speed=None):
        return goal_attraction(v, desired_velocity(p, goal, time_left, DT, max_speed), t)

    assert torch.autograd.gradcheck(f_goal, (pos, vel, tau))
    # With the speed cap active for some agents (|v_des| > 60) and not for others.
    assert torch.autograd.gradcheck(lambda p, v, t: f_goal(p, v, t, 60.0), (pos, vel, tau))


def test_gradcheck_pair_force() -> None:
    g = torch.Generator().manual_seed(1)
    offset = (torch.randn(6, 2, generator=g, dtype=F64) * 40).requires_grad_()
    k = (torch.rand(6, generator=g, dtype=F64) * 100).requires_grad_()

    def f_col(r, k):
        return pair_repulsion(r, torch.linalg.vector_norm(r, dim=-1), k, R_COL)

    assert torch.autograd.gradcheck(f_col, (offset, k))


def test_gradcheck_pedestrian_repulsion_wrt_positions() -> None:
    # Through the packed pairs: positions -> offsets -> summed forces.
    g = torch.Generator().manual_seed(2)
    pos = (torch.rand(1, 6, 2, generator=g, dtype=F64) * 120).requires_grad_()
    vel = torch.zeros(1, 6, 2, dtype=F64)
    alive = torch.ones(1, 6, dtype=torch.bool)
    pairs0 = find_neighbours(pos.detach(), vel, alive, R_COL, math.pi / 3, 25)
    assert len(pairs0) > 4
    k = torch.full((len(pairs0),), 25.0, dtype=F64, requires_grad=True)

    def f(p, k):
        offset = p[pairs0.env, pairs0.agent] - p[pairs0.env, pairs0.other]
        pairs = NeighbourPairs(
            pairs0.env,
            pairs0.agent,
            pairs0.other,
            offset,
            torch.linalg.vector_norm(offset, dim=-1),
            6,
        )
        return pedestrian_repulsion(pairs, k, R_COL, 1, 6)

    assert torch.autograd.gradcheck(f, (pos, k))
    # The packed search itself carries gradients to the positions too.
    pairs = find_neighbours(pos, vel, alive, R_COL, math.pi / 3, 25)
    out = pedestrian_repulsion(pairs, k.detach(), R_COL, 1, 6)
    (grad,) = torch.autograd.grad(out.sum() + (out**2).sum(), pos)
    (grad_ref,) = torch.autograd.grad(
        f(pos, k.detach()).sum() + (f(pos, k.detach()) ** 2).sum(), pos
    )
    torch.testing.assert_close(grad, grad_ref)


def test_gradcheck_env_force() -> None:
    field = block_field(weak_block=(slice(60, 70), slice(60, 70)))
    # Positions well inside their pixels (0.3 .. 0.7), so perturbations never change the box.
    pos = torch.tensor(
        [[[40.3, 44.4], [90.5, 45.5], [45.5, 35.5], [65.6, 30.4], [85.5, 65.5]]], dtype=F64
    ).requires_grad_()
    vel = torch.tensor([[[5.0, 0.0], [-3.0, 0.0], [1.0, 1.0], [0.0, 0.0], [-2.0, -1.0]]], dtype=F64)
    k_env = torch.tensor(K_ENV, dtype=F64, requires_grad=True)

    def f(p, k):
        return field.repulsion(p, vel, k, R_ENV, 0.2)

    assert bool((f(pos, k_env).detach().norm(dim=-1) > 0).all())
    assert torch.autograd.gradcheck(f, (pos, k_env))
    k_agent = torch.full((1, 5), K_ENV, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (pos, k_agent))


# ---------------------------------------------------------------------------- properties

_coord = st.one_of(
    st.floats(-(2.0**40), 2.0**40, allow_nan=False, width=32),
    st.floats(-60.0, 180.0, width=32),  # around the 120 x 100 map
    st.sampled_from([0.0, -1e-7, 99.999, 100.0, 119.999, 120.0, 65.0, 45.0]),
)
_vel = st.one_of(st.just(0.0), st.floats(-1e4, 1e4, width=32), st.sampled_from([-1e-30, 1e-30]))


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    points=st.lists(st.tuples(_coord, _coord, _vel, _vel), min_size=1, max_size=12),
    coincide=st.booleans(),
    min_distance=st.sampled_from([1e-3, 1.0, 5.0]),
)
def test_env_force_is_finite_everywhere(points, coincide: bool, min_distance: float) -> None:
    field = block_field(weak_block=(slice(0, 30), slice(0, 30)), border_column=True)
    pos = torch.tensor([[[x, y] for x, y, _, _ in points]], dtype=torch.float32)
    vel = torch.tensor([[[vx, vy] for _, _, vx, vy in points]], dtype=torch.float32)
    if coincide:
        pos[:] = pos[0, 0]
    f = field.repulsion(pos, vel, K_ENV, R_ENV, 0.2, min_distance)
    assert torch.isfinite(f).all()
    assert bool((f.norm(dim=-1) <= (1 + 0.2) * K_ENV / min_distance * (1 + 1e-5)).all())


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    points=st.lists(st.tuples(_coord, _coord, _vel, _vel), min_size=1, max_size=12),
    coincide=st.booleans(),
    time_left=st.sampled_from([-5.0, -0.4, 0.0, 1e-12, 0.4, 4.8, 1e6]),
    dt=st.sampled_from([1e-6, 0.04, 0.4, 10.0, 1e3]),
)
def test_all_forces_finite(points, coincide: bool, time_left: float, dt: float) -> None:
    field = block_field(weak_block=(slice(0, 30), slice(0, 30)), border_column=True)
    pos = torch.tensor([[[x, y] for x, y, _, _ in points]], dtype=torch.float32)
    vel = torch.tensor([[[vx, vy] for _, _, vx, vy in points]], dtype=torch.float32)
    if coincide:
        pos[:] = pos[0, 0]
    n = pos.shape[1]
    state = CrowdState(
        pos,
        vel,
        torch.full_like(pos, 50.0),
        torch.full((1, n), time_left),
        torch.ones(1, n, dtype=torch.bool),
    )
    forces, pairs, _ = compute_forces(state, field, FixedParameters(), ForceConfig(dt=dt))
    for name in ("goal", "pedestrian", "environment"):
        assert torch.isfinite(getattr(forces, name)).all(), name
    # F_col is bounded by k per neighbour.
    assert bool((forces.pedestrian.norm(dim=-1) <= 25.0 * 25 * (1 + 1e-5)).all())
