"""One NSP-SFM step: batched code == a plain per-agent float64 reference; integrator; control."""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from nsp_env.physics import (
    CrowdState,
    FixedParameters,
    ForceConfig,
    ForceParameters,
    ObstacleField,
    apply_position_noise,
    compute_forces,
    semi_implicit_euler,
    step,
)
from nsp_env.physics.neighbours import DENSE_MAX_AGENTS, NeighbourPairs

F64 = torch.float64
MAP_W, MAP_H = 600, 400


# ------------------------------------------------------------------ the plain reference


def ref_neighbours(pos, vel, alive, b, n, cfg: ForceConfig) -> list[int]:
    """Omega_n for one agent: alive, within r_col, inside +-omega (full circle when
    stationary), the nearest max_neighbours (ties: smaller index)."""
    speed = math.hypot(*vel[b, n])
    cands = []
    for j in range(pos.shape[1]):
        if j == n or not alive[b, j]:
            continue
        rel = pos[b, j] - pos[b, n]
        d = math.hypot(*rel)
        if not d < cfg.r_col:
            continue
        # A moving agent sees only inside its cone (no direction at d = 0).
        if (
            speed > 0
            and cfg.omega < math.pi
            and (d == 0 or not float(rel @ vel[b, n]) / (d * speed) > math.cos(cfg.omega))
        ):
            continue
        cands.append((d, j))
    return [j for _, j in sorted(cands)[: cfg.max_neighbours]]


def ref_box(p: float, v: float, r_env: float, size: int) -> tuple[int, int]:
    """The view box along one axis, clipped to [0, size)."""
    side = int(round(r_env))
    x = math.floor(p)
    lo = x if v > 0 else (x - side if v < 0 else x - side // 2)
    return min(max(lo, 0), size), min(max(lo + side, 0), size)


def ref_env_term(mask, p, c0, c1, r0, r1, min_distance) -> np.ndarray:
    rows, cols = np.nonzero(mask[r0:r1, c0:c1])
    if rows.size == 0:
        return np.zeros(2)
    centroid = np.array([cols.mean() + c0 + 0.5, rows.mean() + r0 + 0.5])
    delta = p - centroid
    return delta / max(float(delta @ delta), min_distance**2)


def k_of_pair(b, n, j) -> float:
    """Per-pair repulsion strength used by `PairSource` (and by the reference)."""
    return 10.0 + ((7 * n + 3 * j + 11 * b) % 41)


def reference_step(state: dict, obstacle, weak, cfg: ForceConfig, control=None, controlled=None):
    """Plain loops over agents, float64: the three forces and semi-implicit Euler."""
    pos, vel, goal = state["position"], state["velocity"], state["goal"]
    time_left, alive, tau, k_env = state["time_left"], state["alive"], state["tau"], state["k_env"]
    bn = pos.shape[:2]
    f_goal, f_col, f_env = np.zeros((*bn, 2)), np.zeros((*bn, 2)), np.zeros((*bn, 2))
    new_pos, new_vel = pos.copy(), np.zeros_like(vel)
    h, w = obstacle.shape
    for b in range(bn[0]):
        for n in range(bn[1]):
            if not alive[b, n]:
                continue
            p, v = pos[b, n], vel[b, n]
            v_des = (goal[b, n] - p) / max(time_left[b, n], cfg.dt)
            if cfg.max_desired_speed is not None:
                s = np.linalg.norm(v_des)
                if s > cfg.max_desired_speed:
                    v_des = v_des * cfg.max_desired_speed / s
            f_goal[b, n] = (v_des - v) / tau[b, n]
            for j in ref_neighbours(pos, vel, alive, b, n, cfg):
                r = p - pos[b, j]
                d = np.linalg.norm(r)
                unit = r / d if d > 0 else np.array([1.0 if n > j else -1.0, 0.0])
                f_col[b, n] += k_of_pair(b, n, j) * math.exp(-d / cfg.r_col) * unit
            c0, c1 = ref_box(p[0], v[0], cfg.r_env, w)
            r0, r1 = ref_box(p[1], v[1], cfg.r_env, h)
            term = ref_env_term(obstacle, p, c0, c1, r0, r1, cfg.min_env_distance)
            term = term + cfg.lambda_weak * ref_env_term(
                weak, p, c0, c1, r0, r1, cfg.min_env_distance
            )
            f_env[b, n] = k_env[b, n] * term
            a = f_goal[b, n] + f_col[b, n] + f_env[b, n]
            if control is not None and (controlled is None or controlled[b, n]):
                a = control[b, n]
            new_vel[b, n] = v + cfg.dt * a  # velocity first ...
            new_pos[b, n] = p + cfg.dt * new_vel[b, n]  # ... then position with the new velocity
    return {
        "goal": f_goal,
        "pedestrian": f_col,
        "environment": f_env,
        "position": new_pos,
        "velocity": new_vel,
    }


@dataclasses.dataclass
class PairSource:
    """A parameter source with per-agent tau and k_env and per-pair k (like the NSP nets)."""

    tau: torch.Tensor
    k_env: torch.Tensor

    def reset(self, state, env_mask=None) -> None:
        pass

    def parameters(self, state: CrowdState, pairs: NeighbourPairs) -> ForceParameters:
        k = 10.0 + ((7 * pairs.agent + 3 * pairs.other + 11 * pairs.env) % 41)
        dtype = state.position.dtype
        return ForceParameters(self.tau.to(dtype), k.to(dtype), self.k_env.to(dtype))


@functools.lru_cache(maxsize=8)
def random_map(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random rectangles and discs of obstacle and weak pixels plus scattered obstacle pixels."""
    rng = np.random.default_rng(seed)
    obstacle = np.zeros((MAP_H, MAP_W), dtype=np.uint8)
    weak = np.zeros_like(obstacle)
    for mask, count in ((obstacle, 25), (weak, 10)):
        for _ in range(count):
            x, y = int(rng.integers(0, MAP_W)), int(rng.integers(0, MAP_H))
            if rng.random() < 0.5:
                w, h = rng.integers(3, 60, 2)
                mask[y : y + h, x : x + w] = 1
            else:
                cv2.circle(mask, (x, y), int(rng.integers(3, 30)), 1, -1)
    obstacle = obstacle.astype(bool) | (rng.random((MAP_H, MAP_W)) < 0.01)  # scattered pixels
    weak = weak.astype(bool) & ~obstacle
    return obstacle, weak


@functools.lru_cache(maxsize=4)
def _random_field(seed: int) -> ObstacleField:
    return ObstacleField(*random_map(seed))


def random_crowd(seed: int, b: int, n: int):
    g = torch.Generator().manual_seed(seed)
    span = torch.tensor([MAP_W + 60.0, MAP_H + 60.0])
    pos = torch.rand(b, n, 2, generator=g) * span - 30  # some outside the map
    vel = torch.randn(b, n, 2, generator=g) * 30
    u = torch.rand(b, n, generator=g)
    vel[u < 0.15] = 0.0  # stationary
    vel[(u >= 0.15) & (u < 0.25), 0] = 0.0  # moving along y only
    vel[(u >= 0.25) & (u < 0.3), 1] = 0.0  # moving along x only
    pos[0, 1] = pos[0, 0]  # a coincident pair of stationary agents
    vel[0, :2] = 0.0
    goal = torch.rand(b, n, 2, generator=g) * span - 30
    time_left = torch.rand(b, n, generator=g) * 6 - 1  # some at / past the deadline
    alive = torch.rand(b, n, generator=g) > 0.1
    alive[0, :2] = True
    tau = 0.4 + torch.rand(b, n, generator=g)
    k_env = 30 + 70 * torch.rand(b, n, generator=g)
    return pos, vel, goal, time_left, alive, tau, k_env


def _numpy(*ts):
    return [t.numpy().astype(np.float64) if t.is_floating_point() else t.numpy() for t in ts]


@pytest.mark.parametrize("n", [40, 300])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_step_matches_reference(n: int, dtype) -> None:
    assert (n > DENSE_MAX_AGENTS) == (n == 300)  # both neighbour searches are exercised
    obstacle, weak = random_map(n)
    field = ObstacleField(obstacle, weak)
    cfg = ForceConfig(dt=0.4, max_desired_speed=90.0)
    pos, vel, goal, time_left, alive, tau, k_env = random_crowd(n, 2, n)
    state = CrowdState(pos.to(dtype), vel.to(dtype), goal.to(dtype), time_left.to(dtype), alive)
    result = step(state, field, PairSource(tau, k_env), cfg)
    p, v, g, tl, al, ta, ke = _numpy(pos, vel, goal, time_left, alive, tau, k_env)
    ref = reference_step(
        {
            "position": p,
            "velocity": v,
            "goal": g,
            "time_left": tl,
            "alive": al,
            "tau": ta,
            "k_env": ke,
        },
        obstacle,
        weak,
        cfg,
    )
    # Every force term is exercised.
    assert np.abs(ref["pedestrian"]).max() > 1 and np.abs(ref["environment"]).max() > 1
    assert (np.linalg.norm(ref["environment"], axis=-1) > 0).sum() > n // 4
    for name in ("goal", "pedestrian", "environment"):
        got = getattr(result.forces, name).double().numpy()
        scale = np.abs(ref[name]).max()
        atol = 1e-9 * scale if dtype == torch.float64 else 2e-5 * scale
        np.testing.assert_allclose(got, ref[name], rtol=1e-4, atol=atol, err_msg=name)
    for name in ("position", "velocity"):
        got = getattr(result.state, name).double().numpy()
        scale = np.abs(ref[name]).max()
        atol = 1e-9 * scale if dtype == torch.float64 else 1e-5 * scale
        np.testing.assert_allclose(got, ref[name], rtol=1e-4, atol=atol, err_msg=name)
    torch.testing.assert_close(result.state.time_left, state.time_left - cfg.dt)
    assert torch.equal(result.state.alive, alive)
    torch.testing.assert_close(result.acceleration, result.forces.total)


# ------------------------------------------------------------------------- integrator


def test_semi_implicit_euler_updates_velocity_first() -> None:
    p, v, a = torch.tensor([1.0, 2.0]), torch.tensor([3.0, -1.0]), torch.tensor([2.0, 4.0])
    p1, v1 = semi_implicit_euler(p, v, a, 0.5)
    torch.testing.assert_close(v1, torch.tensor([4.0, 1.0]))  # v + dt a
    torch.testing.assert_close(p1, torch.tensor([3.0, 2.5]))  # p + dt v' (explicit: [2.5, 1.5])


def test_apply_position_noise_recomputes_velocity() -> None:
    before = torch.tensor([[[0.0, 0.0]]])
    after = torch.tensor([[[4.0, 2.0]]])
    alpha = torch.tensor([[[1.0, -3.0]]])
    p, v = apply_position_noise(before, after, alpha, 0.4)
    torch.testing.assert_close(p, torch.tensor([[[5.0, -1.0]]]))
    torch.testing.assert_close(v, torch.tensor([[[12.5, -2.5]]]))


def _free_field():
    return ObstacleField(np.zeros((MAP_H, MAP_W), bool), np.zeros((MAP_H, MAP_W), bool))


def _state(points, velocities, goals, time_left=4.0, alive=None, dtype=F64):
    pos = torch.tensor([points], dtype=dtype)
    n = pos.shape[1]
    return CrowdState(
        pos,
        torch.tensor([velocities], dtype=dtype),
        torch.tensor([goals], dtype=dtype),
        torch.full((1, n), time_left, dtype=dtype),
        torch.ones(1, n, dtype=torch.bool) if alive is None else torch.tensor([alive]),
    )


def test_step_with_alpha() -> None:
    state = _state([[100.0, 100.0]], [[10.0, 0.0]], [[300.0, 100.0]])
    cfg = ForceConfig()
    plain = step(state, _free_field(), FixedParameters(), cfg)
    alpha = torch.tensor([[[2.0, -1.0]]], dtype=F64)
    noisy = step(state, _free_field(), FixedParameters(), cfg, alpha=alpha)
    torch.testing.assert_close(noisy.state.position, plain.state.position + alpha)
    torch.testing.assert_close(
        noisy.state.velocity, (noisy.state.position - state.position) / cfg.dt
    )


def test_custom_integrator_is_used() -> None:
    def explicit_euler(p, v, a, dt):
        return p + dt * v, v + dt * a

    state = _state([[100.0, 100.0]], [[10.0, 0.0]], [[300.0, 100.0]])
    res = step(state, _free_field(), FixedParameters(), ForceConfig(), integrator=explicit_euler)
    torch.testing.assert_close(res.state.position, torch.tensor([[[104.0, 100.0]]], dtype=F64))


def test_dead_agents_do_not_move_and_exert_no_force() -> None:
    pts = [[100.0, 100.0], [120.0, 100.0], [100.0, 130.0], [60.0, 90.0]]
    vel = [[5.0, 0.0], [-5.0, 0.0], [0.0, 0.0], [3.0, 1.0]]
    goals = [[500.0, 100.0], [10.0, 100.0], [100.0, 300.0], [400.0, 300.0]]
    field = ObstacleField(*random_map(3))
    src, cfg = FixedParameters(), ForceConfig()
    full = _state(pts, vel, goals, alive=[True, False, True, True])
    res = step(full, field, src, cfg)
    # The dead slot keeps its position, its velocity is zeroed, and it feels no force.
    torch.testing.assert_close(res.state.position[0, 1], full.position[0, 1])
    assert torch.equal(res.state.velocity[0, 1], torch.zeros(2, dtype=F64))
    assert torch.equal(res.forces.total[0, 1], torch.zeros(2, dtype=F64))
    assert not bool(((res.pairs.agent == 1) | (res.pairs.other == 1)).any())
    # The others move exactly as if the dead agent were not there at all.
    keep = [0, 2, 3]
    without = _state([pts[i] for i in keep], [vel[i] for i in keep], [goals[i] for i in keep])
    ref = step(without, field, src, cfg)
    torch.testing.assert_close(res.state.position[0, keep], ref.state.position[0])
    torch.testing.assert_close(res.forces.pedestrian[0, keep], ref.forces.pedestrian[0])
    # ... while alive, agent 1 does push agent 0 (so the comparison means something).
    alive_res = step(full.replace(alive=torch.ones(1, 4, dtype=torch.bool)), field, src, cfg)
    assert not torch.allclose(alive_res.forces.pedestrian[0, 0], res.forces.pedestrian[0, 0])


def test_controlled_agent_follows_control_exactly() -> None:
    pts = [[100.0, 100.0], [130.0, 100.0], [100.0, 140.0]]
    vel = [[5.0, 0.0], [-5.0, 0.0], [0.0, 2.0]]
    goals = [[500.0, 100.0], [10.0, 100.0], [100.0, 300.0]]
    state = _state(pts, vel, goals)
    cfg, src = ForceConfig(), FixedParameters()
    field = ObstacleField(*random_map(4))
    free = step(state, field, src, cfg)
    control = torch.tensor([[[7.0, -3.0], [100.0, 100.0], [0.0, 0.0]]], dtype=F64)
    controlled = torch.tensor([[True, False, True]])
    res = step(state, field, src, cfg, control=control, controlled=controlled)
    dt = cfg.dt
    for i in (0, 2):  # v' = v + dt u, p' = p + dt v'
        v1 = state.velocity[0, i] + dt * control[0, i]
        torch.testing.assert_close(res.state.velocity[0, i], v1)
        torch.testing.assert_close(res.state.position[0, i], state.position[0, i] + dt * v1)
        torch.testing.assert_close(res.acceleration[0, i], control[0, i])
    # The uncontrolled agent follows its forces, as without control.
    torch.testing.assert_close(res.state.position[0, 1], free.state.position[0, 1])
    torch.testing.assert_close(res.acceleration[0, 1], free.forces.total[0, 1])
    # Forces are still computed (for display) for the controlled agents.
    torch.testing.assert_close(res.forces.total, free.forces.total)


def test_control_without_mask_drives_every_alive_agent() -> None:
    state = _state(
        [[100.0, 100.0], [300.0, 100.0]],
        [[1.0, 0.0], [0.0, 0.0]],
        [[500.0, 100.0], [0.0, 0.0]],
        alive=[True, False],
    )
    control = torch.tensor([[[2.0, 2.0], [9.0, 9.0]]], dtype=F64)
    res = step(state, _free_field(), FixedParameters(), ForceConfig(), control=control)
    torch.testing.assert_close(res.acceleration[0, 0], control[0, 0])
    # A dead slot is neither moved nor accelerated, even when listed as controlled.
    for controlled in (None, torch.tensor([[True, True]])):
        res = step(
            state,
            _free_field(),
            FixedParameters(),
            ForceConfig(),
            control=control,
            controlled=controlled,
        )
        torch.testing.assert_close(res.state.position[0, 1], state.position[0, 1])
        assert torch.equal(res.acceleration[0, 1], torch.zeros(2, dtype=F64))


def test_last_step_lands_on_goal_without_other_forces() -> None:
    # Stationary, 10 px from the goal, one step left, tau = dt: v_des = 25 px/s,
    # a = 25 / 0.4, v' = 25 px/s, p' = p + 0.4 * 25 = goal exactly.
    state = _state([[30.0, 30.0]], [[0.0, 0.0]], [[36.0, 38.0]], time_left=0.4)
    res = step(state, _free_field(), FixedParameters(tau=0.4), ForceConfig(dt=0.4))
    torch.testing.assert_close(res.acceleration, torch.tensor([[[37.5, 50.0]]], dtype=F64))
    torch.testing.assert_close(res.state.position, state.goal)


# ------------------------------------------------------------------------- properties

_coord = st.one_of(
    st.floats(-(2.0**36), 2.0**36, allow_nan=False, width=32),
    st.floats(-40.0, 640.0, width=32),
    st.sampled_from([0.0, 599.999, 600.0, 399.999, 400.0, -1e-6]),
)
_velocity = st.one_of(st.just(0.0), st.floats(-500.0, 500.0, width=32))


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    agents=st.lists(
        st.tuples(_coord, _coord, _velocity, _velocity, st.booleans()), min_size=1, max_size=10
    ),
    coincident=st.integers(0, 3),
    time_left=st.sampled_from([-3.0, 0.0, 1e-9, 0.4, 10.0]),
    dt=st.sampled_from([1e-6, 1e-3, 0.4, 5.0, 1e3]),
    goal_scale=st.sampled_from([0.0, 1.0, 1e4]),
)
def test_one_step_is_finite(agents, coincident, time_left, dt, goal_scale) -> None:
    pos = torch.tensor([[[x, y] for x, y, *_ in agents]], dtype=torch.float32)
    vel = torch.tensor([[[vx, vy] for _, _, vx, vy, _ in agents]], dtype=torch.float32)
    alive = torch.tensor([[a for *_, a in agents]])
    pos[0, : coincident + 1] = pos[0, 0]  # a stack of coincident agents
    n = pos.shape[1]
    goal = torch.full_like(pos, 300.0) * goal_scale
    state = CrowdState(pos, vel, goal, torch.full((1, n), time_left), alive)
    res = step(state, _random_field(5), FixedParameters(), ForceConfig(dt=dt))
    for t in (res.state.position, res.state.velocity, res.forces.total, res.acceleration):
        assert torch.isfinite(t).all()
    assert torch.equal(res.state.position[~alive], pos[~alive])


def test_compute_forces_zero_for_dead_and_finite_for_stack() -> None:
    # Twenty agents on one spot, stationary, some dead: finite, bounded forces.
    pos = torch.full((1, 20, 2), 250.0)
    alive = torch.arange(20)[None] % 4 != 0
    state = CrowdState(pos, torch.zeros_like(pos), pos + 10, torch.ones(1, 20), alive)
    forces, pairs, _ = compute_forces(
        state, ObstacleField(*random_map(6)), FixedParameters(), ForceConfig()
    )
    assert torch.isfinite(forces.total).all()
    assert torch.equal(forces.total[~alive], torch.zeros_like(forces.total[~alive]))
    assert len(pairs) == 15 * 14
    assert bool((forces.pedestrian.norm(dim=-1) <= 25.0 * 14 + 1e-3).all())
