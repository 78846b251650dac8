"""Numerical robustness: no NaN or inf from the forces, the physics step or ``env.step``.

Hypothesis drives the degenerate cases: zero velocities, coincident agents, agents on the map
border or outside the map, reached goals (position == goal), passed deadlines, very large and
very small dt and extreme (finite) parameters; and, through the PettingZoo env, arbitrary finite
actions in the action space including its edges (and beyond them: clipped).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nsp_env import crowd_v0
from nsp_env.env import CrowdConfig
from nsp_env.physics import (
    CrowdState,
    FixedParameters,
    ForceConfig,
    ObstacleField,
    apply_position_noise,
    compute_forces,
    desired_velocity,
    find_neighbours,
    goal_attraction,
    pair_repulsion,
    pedestrian_repulsion,
    semi_implicit_euler,
    step,
)

F64 = torch.float64
W, H = 80, 60  # a small map: an obstacle block and an obstacle border column
SETTINGS = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def finite(*tensors: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def small_field() -> ObstacleField:
    obstacle = np.zeros((H, W), dtype=bool)
    obstacle[20:30, 30:45] = True
    obstacle[:, W - 1] = True
    weak = np.zeros_like(obstacle)
    weak[40:50, 5:15] = True
    return ObstacleField(obstacle, weak)


FIELD = small_field()

# -- strategies ---------------------------------------------------------------------------------

#: Coordinates: inside, exactly on the border (0, W, H), just and far outside the map.
special_coordinate = st.sampled_from(
    [0.0, -0.0, 1e-7, float(W), float(H), float(W) - 1e-4, -1.0, -1e4, 1e5, W + 0.5, 35.0, 25.0]
)
coordinate = st.one_of(st.floats(-200.0, 300.0, allow_nan=False), special_coordinate)
#: Velocities: zero (exactly, and signed zero), tiny, ordinary and very fast.
special_speed = st.sampled_from([0.0, -0.0, 1e-30, -1e-30, 1e-7, 1e4, -1e4])
velocity_component = st.one_of(st.floats(-500.0, 500.0, allow_nan=False), special_speed)
dt_strategy = st.one_of(
    st.sampled_from([1e-6, 1e-3, 0.4, 10.0, 1e3]), st.floats(1e-6, 1e3, allow_nan=False)
)
#: Time to the deadline: far ahead, exactly zero (last step), passed, tiny.
time_left_strategy = st.one_of(
    st.floats(-1e4, 1e4, allow_nan=False), st.sampled_from([0.0, -0.0, 1e-9, -1e-9, 1e6])
)
positive_param = st.one_of(st.sampled_from([1e-3, 1e-2, 1.0, 65.0, 1e3, 1e5]), st.floats(1e-3, 1e5))


@st.composite
def crowd_states(draw, max_agents: int = 8) -> CrowdState:
    """A [1, N, 2] state with degenerate cases mixed in (coincident, at goal, dead slots)."""
    n = draw(st.integers(1, max_agents))
    pts = draw(st.lists(st.tuples(coordinate, coordinate), min_size=n, max_size=n))
    vel = draw(st.lists(st.tuples(velocity_component, velocity_component), min_size=n, max_size=n))
    goals = draw(st.lists(st.tuples(coordinate, coordinate), min_size=n, max_size=n))
    time_left = draw(st.lists(time_left_strategy, min_size=n, max_size=n))
    alive = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    pos = torch.tensor(pts, dtype=F64)
    goal = torch.tensor(goals, dtype=F64)
    if n > 1 and draw(st.booleans()):  # coincident agents
        pos[1:] = pos[0]
    if draw(st.booleans()):  # some goals reached exactly
        reached = torch.tensor(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
        goal[reached] = pos[reached]
    if draw(st.booleans()):
        alive = [True] * n
    dtype = draw(st.sampled_from([F64, torch.float32]))  # the simulator runs in float32
    return CrowdState(
        position=pos[None].to(dtype),
        velocity=torch.tensor(vel, dtype=F64)[None].to(dtype),
        goal=goal[None].to(dtype),
        time_left=torch.tensor(time_left, dtype=F64)[None].to(dtype),
        alive=torch.tensor(alive, dtype=torch.bool)[None],
    )


@st.composite
def force_configs(draw) -> ForceConfig:
    cap = draw(st.one_of(st.none(), positive_param))
    return ForceConfig(
        dt=draw(dt_strategy),
        r_col=draw(st.sampled_from([1e-3, 1.0, 100.0, 1e4])),
        omega=draw(st.sampled_from([1e-3, math.pi / 3, math.pi])),
        max_neighbours=draw(st.integers(1, 30)),
        r_env=draw(st.sampled_from([1e-3, 0.4, 1.0, 50.0, 1e3])),
        lambda_weak=draw(st.sampled_from([0.0, 0.2, 1e3])),
        min_env_distance=draw(st.sampled_from([1e-6, 1.0, 100.0])),
        max_desired_speed=cap,
    )


@st.composite
def fixed_parameters(draw) -> FixedParameters:
    return FixedParameters(
        tau=draw(positive_param), k_pair=draw(positive_param), k_env=draw(positive_param)
    )


# -- the forces one by one ---------------------------------------------------------------------


@SETTINGS
@given(state=crowd_states(), dt=dt_strategy, cap=st.one_of(st.none(), positive_param))
def test_desired_velocity_is_finite(state: CrowdState, dt: float, cap: float | None) -> None:
    v = desired_velocity(state.position, state.goal, state.time_left, dt, cap)
    assert finite(v)
    reached = (state.goal == state.position).all(-1)
    assert bool((v[reached] == 0).all())  # a reached goal asks for no motion
    if cap is not None:
        speed = torch.linalg.vector_norm(v, dim=-1)
        assert bool((speed <= cap * (1 + 1e-6)).all())  # float32 rounding of the rescale


@SETTINGS
@given(state=crowd_states(), dt=dt_strategy, tau=positive_param)
def test_goal_attraction_is_finite(state: CrowdState, dt: float, tau: float) -> None:
    v_des = desired_velocity(state.position, state.goal, state.time_left, dt)
    tau_t = torch.full(state.alive.shape, tau, dtype=state.position.dtype)
    f = goal_attraction(state.velocity, v_des, tau_t)
    assert finite(f)


@SETTINGS
@given(
    offset=st.lists(st.tuples(velocity_component, velocity_component), min_size=1, max_size=6),
    k=positive_param,
    r_col=st.sampled_from([1e-3, 1.0, 100.0, 1e4]),
)
def test_pair_repulsion_is_finite(offset, k: float, r_col: float) -> None:
    off = torch.tensor(offset, dtype=F64)
    dist = torch.linalg.vector_norm(off, dim=-1)
    tie = torch.where(torch.arange(len(off)) % 2 == 0, 1.0, -1.0)
    f = pair_repulsion(off, dist, torch.full_like(dist, k), r_col, tie)
    assert finite(f)
    assert bool((torch.linalg.vector_norm(f, dim=-1) <= k * (1 + 1e-12)).all())


@SETTINGS
@given(state=crowd_states(), config=force_configs(), k=positive_param)
def test_pedestrian_repulsion_is_finite(state: CrowdState, config: ForceConfig, k: float) -> None:
    pairs = find_neighbours(
        state.position,
        state.velocity,
        state.alive,
        config.r_col,
        config.omega,
        config.max_neighbours,
    )
    assert finite(pairs.offset, pairs.distance)
    k_pair = torch.full((len(pairs),), k, dtype=state.position.dtype)
    f = pedestrian_repulsion(pairs, k_pair, config.r_col, 1, state.n_agents)
    assert finite(f)


@SETTINGS
@given(state=crowd_states(), config=force_configs(), k_env=positive_param)
def test_environment_repulsion_is_finite(
    state: CrowdState, config: ForceConfig, k_env: float
) -> None:
    f = FIELD.repulsion(
        state.position,
        state.velocity,
        k_env,
        config.r_env,
        config.lambda_weak,
        config.min_env_distance,
    )
    assert finite(f)
    # Per-agent k_env too.
    k = torch.full(state.alive.shape, k_env, dtype=state.position.dtype)
    assert finite(FIELD.repulsion(state.position, state.velocity, k, config.r_env, 0.2))


@SETTINGS
@given(state=crowd_states(), dt=dt_strategy, a=st.tuples(velocity_component, velocity_component))
def test_integrator_and_noise_are_finite(state: CrowdState, dt: float, a) -> None:
    dtype = state.position.dtype
    acc = torch.tensor(a, dtype=dtype).expand_as(state.position)
    p, v = semi_implicit_euler(state.position, state.velocity, acc, dt)
    assert finite(p, v)
    alpha = torch.tensor(a, dtype=dtype).expand_as(state.position) * 1e-3
    p2, v2 = apply_position_noise(state.position, p, alpha, dt)
    assert finite(p2, v2)


# -- the whole physics step ---------------------------------------------------------------------


@SETTINGS
@given(state=crowd_states(), config=force_configs(), params=fixed_parameters())
def test_physics_step_is_finite(
    state: CrowdState, config: ForceConfig, params: FixedParameters
) -> None:
    forces, pairs, _ = compute_forces(state, FIELD, params, config)
    assert finite(forces.goal, forces.pedestrian, forces.environment, pairs.distance)
    result = step(state, FIELD, params, config)
    s = result.state
    assert finite(s.position, s.velocity, s.time_left, result.acceleration)
    # Dead slots neither move nor keep a velocity.
    dead = ~state.alive
    assert torch.equal(s.position[dead], state.position[dead])
    assert bool((s.velocity[dead] == 0).all())


#: Semi-implicit Euler of the goal relaxation is stable only for dt < 4/3 tau (at the deadline,
#: v_des = (p_T - p) / dt, the position error joins the loop; `check_stable_time_step`).
@pytest.mark.parametrize(("tau", "dt"), [(1e-3, 1.3e-3), (0.5, 0.4), (0.5, 0.66)])
def test_long_run_with_stable_dt_stays_finite(tau: float, dt: float) -> None:
    f32 = torch.float32
    s = CrowdState(
        position=torch.tensor([[[10.0, 10.0], [30.0, 12.0]]], dtype=f32),
        velocity=torch.zeros(1, 2, 2, dtype=f32),
        goal=torch.tensor([[[50.0, 40.0], [0.0, 0.0]]], dtype=f32),
        time_left=torch.tensor([[100.0, 100.0]], dtype=f32),
        alive=torch.ones(1, 2, dtype=torch.bool),
    )
    config, params = ForceConfig(dt=dt), FixedParameters(tau=tau)
    for t in range(300):
        s = step(s, FIELD, params, config).state
        assert finite(s.position, s.velocity), f"non-finite after step {t}"


@pytest.mark.parametrize(("tau", "dt"), [(1e-3, 0.4), (0.5, 0.67), (0.5, 10.0)])
def test_unstable_dt_is_refused_with_the_reason(tau: float, dt: float) -> None:
    """dt >= 4/3 tau would diverge (positions overflow to inf, then NaN): refused up front."""
    config = CrowdConfig(n_agents=10, dt=dt, on_goal="respawn", max_steps=10**6)
    with pytest.raises(ValueError, match=r"4/3 tau .*diverges"):
        crowd_v0.parallel_env(
            scene="crossing", config=config, crowd_model=FixedParameters(tau=tau), learned_agents=0
        )


def test_env_with_large_stable_dt_stays_finite() -> None:
    """The social force crowd (tau 0.5 s) at CrowdConfig(dt=0.6), near the stability limit."""
    config = CrowdConfig(n_agents=10, dt=0.6, on_goal="respawn", max_steps=10**6)
    e = crowd_v0.parallel_env(scene="crossing", config=config, crowd_model="sf25", learned_agents=0)
    e.reset(seed=0)
    for t in range(100):
        out = e.sim.step()
        assert finite(e.sim.state.position, e.sim.state.velocity, out.reward), t


@pytest.fixture(scope="module")
def nsp_source():
    from nsp_env.crowd_models import make_crowd_model
    from nsp_env.scenes import load_scene

    source, config = make_crowd_model("nsp", load_scene("plaza"), CrowdConfig())
    return source, config


@settings(SETTINGS, max_examples=25)
@given(state=crowd_states(max_agents=6), steps=st.integers(1, 3))
def test_nsp_crowd_model_step_is_finite(nsp_source, state: CrowdState, steps: int) -> None:
    """The shipped NSP networks on degenerate states (float32, as the simulator runs them)."""
    source, config = nsp_source
    s = state.replace(
        position=state.position.float(),
        velocity=state.velocity.float(),
        goal=state.goal.float(),
        time_left=state.time_left.float(),
    )
    source.reset(s)
    for _ in range(steps):
        result = step(s, FIELD, source, config)
        theta = result.parameters
        assert finite(theta.tau, theta.k_pair, torch.as_tensor(theta.k_env))
        f = result.forces
        assert finite(f.goal, f.pedestrian, f.environment)
        s = result.state
        assert finite(s.position, s.velocity)


# -- env.step of the PettingZoo env ---------------------------------------------------------------

N_ENV_AGENTS = 6


@pytest.fixture(scope="module", params=["default", "sf25"])
def env(request):
    kwargs = {} if request.param == "default" else {"crowd_model": "sf25"}
    config = CrowdConfig(n_agents=N_ENV_AGENTS, on_goal="respawn", max_steps=10_000)
    e = crowd_v0.parallel_env(scene="crossing", config=config, learned_agents=4, **kwargs)
    yield e
    e.close()


A_MAX = CrowdConfig().max_acceleration_mps2
action_component = st.one_of(
    st.floats(-A_MAX, A_MAX, allow_nan=False, width=32),
    st.sampled_from([-A_MAX, A_MAX, 0.0, -0.0, 1e-38, -1e-38]),
    st.floats(-1e30, 1e30, allow_nan=False),  # finite but out of bounds: clipped
)


@st.composite
def start_layouts(draw, env_width: int, env_height: int):
    """Start positions / goals px [N, 2]: random, on the border, outside, coincident, at goal."""
    kind = draw(st.sampled_from(["spawn", "border", "outside", "coincident", "at_goal"]))
    if kind == "spawn":
        return None
    g = np.random.default_rng(draw(st.integers(0, 2**16)))
    w, h = float(env_width), float(env_height)
    if kind == "border":
        edge = [(0.0, h / 2), (w, h / 2), (w / 2, 0.0), (w / 2, h), (0.0, 0.0), (w, h)]
        pos = np.array([edge[i % len(edge)] for i in range(N_ENV_AGENTS)])
    elif kind == "outside":
        pos = g.uniform([-50.0, -50.0], [w + 50, h + 50], (N_ENV_AGENTS, 2))
        pos[0] = (-30.0, -30.0)
        pos[1] = (w + 30.0, h + 30.0)
    elif kind == "coincident":
        pos = np.tile(g.uniform([0.0, 0.0], [w, h]), (N_ENV_AGENTS, 1))
    else:
        pos = g.uniform([0.0, 0.0], [w, h], (N_ENV_AGENTS, 2))
    goals = pos.copy() if kind in ("at_goal", "coincident") else g.uniform(0, [w, h], pos.shape)
    return {"positions_px": pos.astype(np.float32), "goals_px": goals.astype(np.float32)}


def check_finite_outputs(env, obs, rewards, infos) -> None:
    for agent, o in obs.items():
        assert np.isfinite(o).all(), agent
        assert env.observation_space(agent).contains(o)
    assert all(math.isfinite(r) for r in rewards.values())
    for info in infos.values():
        for force in info.get("forces", {}).values():
            assert np.isfinite(force).all()
    assert np.isfinite(env.state()).all()


@settings(SETTINGS, max_examples=25)
@given(data=st.data())
def test_env_step_with_arbitrary_actions_is_finite(env, data) -> None:
    seed = data.draw(st.integers(0, 2**31 - 1), label="seed")
    options = data.draw(start_layouts(env.scene.width, env.scene.height), label="layout")
    obs, infos = env.reset(seed=seed, options=options)
    check_finite_outputs(env, obs, {}, infos)
    for _ in range(data.draw(st.integers(1, 4), label="steps")):
        if not env.agents:
            break
        actions = {
            a: np.array(data.draw(st.tuples(action_component, action_component)), np.float32)
            for a in env.agents
        }
        obs, rewards, _term, _trunc, infos = env.step(actions)
        check_finite_outputs(env, obs, rewards, infos)
        for agent, a in actions.items():
            assert infos[agent]["action_clipped"] == bool((np.abs(a) > A_MAX).any())
