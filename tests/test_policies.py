"""Policies (issue 4): every policy on every built-in scene, NSP against its own window rollout,
predictors through the adapter, background agents mixed into the env, seeding, ORCA, replay, and
the black-box LSTM predictor."""

from __future__ import annotations

import dataclasses
import functools
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from nsp_env import crowd_v0
from nsp_env.env import CrowdConfig, CrowdSimulator, SpawnConfig
from nsp_env.models.checkpoint import save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.deep_predictor import (
    LSTMPredictor,
    LSTMPredictorConfig,
    load_lstm_predictor,
    save_lstm_predictor,
)
from nsp_env.models.networks import NSPModel
from nsp_env.models.registry import CHECKPOINT_DIR
from nsp_env.models.window_rollout import rollout_windows
from nsp_env.scenes import BUILTIN_SCENES, load_scene
from nsp_env.training.deep_predictor import PredictorTrainConfig, evaluate, train_predictor
from policies import (
    ConstantVelocityPolicy,
    MixedPolicy,
    NSPPolicy,
    ORCAPolicy,
    Policy,
    PredictionContext,
    PredictorPolicy,
    ReplayPolicy,
    SocialForcePolicy,
    constant_velocity_predictor,
    lstm_predictor_policy,
    reset_from_histories,
)
from policies.orca import obstacle_polygons

try:
    import pyrvo  # noqa: F401

    HAVE_PYRVO = True
except ImportError:
    HAVE_PYRVO = False

needs_pyrvo = pytest.mark.skipif(not HAVE_PYRVO, reason="pyrvo (the 'orca' extra) not installed")
SHIPPED_LSTM = CHECKPOINT_DIR / "lstm_predictor.safetensors"


@pytest.fixture(scope="module")
def nsp() -> tuple[NSPModel, AlphaCVAE]:
    """Random-weight NSP networks and CVAE (the shipped SDD checkpoint is not needed)."""
    torch.manual_seed(0)
    model = NSPModel(NSPConfig.for_dataset("sdd"))
    return model, AlphaCVAE(model.config)


def _lstm_policy(**kwargs) -> PredictorPolicy:
    if SHIPPED_LSTM.is_file():
        return lstm_predictor_policy(**kwargs)
    torch.manual_seed(0)
    return PredictorPolicy(LSTMPredictor().predict, **kwargs)


@functools.cache
def _spawn(scene, config: CrowdConfig, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    state = CrowdSimulator(scene, config).reset(seed=seed)
    return state.position[0], state.velocity[0]


def _straight_tracks(scene, n_agents: int, frames: int, seed: int, config=None) -> torch.Tensor:
    """Tracks ``[N, frames, 2]`` from the spawn a simulator draws with this seed."""
    config = dataclasses.replace(config or CrowdConfig(), n_agents=n_agents)
    position, velocity = _spawn(scene, config, seed)
    k = torch.arange(frames, dtype=torch.float32).view(1, -1, 1)
    return position[:, None] + k * config.dt * velocity[:, None]


def make_policy(name: str, scene, n_agents: int, steps: int, seed: int, nsp) -> Policy:
    model, cvae = nsp
    if name == "nsp":
        return NSPPolicy(model)
    if name == "nsp_stochastic":
        return NSPPolicy(model, cvae, stochastic=True)
    if name in ("sf25", "sf50"):
        return SocialForcePolicy.preset(name)
    if name == "constant_velocity":
        return ConstantVelocityPolicy()
    if name == "orca":
        return ORCAPolicy()
    if name == "replay":
        return ReplayPolicy(_straight_tracks(scene, n_agents, steps // 2 + 2, seed))
    if name == "predictor_cv":
        return PredictorPolicy(constant_velocity_predictor, replan_every=2)
    if name == "lstm":
        return _lstm_policy()
    if name == "mixed":
        quarter = n_agents // 4
        tracks = _straight_tracks(scene, n_agents, steps + 1, seed)
        tracks[:quarter] = float("nan")
        tracks[2 * quarter :] = float("nan")
        return MixedPolicy(
            [(range(quarter), ORCAPolicy()), (range(quarter, 2 * quarter), ReplayPolicy(tracks))],
            default=NSPPolicy(model, cvae, stochastic=True),
        )
    raise KeyError(name)


POLICIES = [
    "nsp",
    "nsp_stochastic",
    "sf25",
    "sf50",
    "constant_velocity",
    pytest.param("orca", marks=needs_pyrvo),
    "replay",
    "predictor_cv",
    "lstm",
    pytest.param("mixed", marks=needs_pyrvo),
]


def _run_without_nan(name: str, scene_name: str, n_agents: int, steps: int, nsp) -> None:
    scene = load_scene(scene_name)
    policy = make_policy(name, scene, n_agents, steps, seed=0, nsp=nsp)
    assert isinstance(policy, Policy)
    config = CrowdConfig(n_agents=n_agents, max_steps=steps, on_goal="respawn")
    sim = CrowdSimulator(scene, config, background_policy=policy)
    sim.reset(seed=0)
    for _ in range(steps):
        outcome = sim.step()
        assert torch.isfinite(outcome.reward).all()
    state = sim.state
    assert state.alive.all()
    assert torch.isfinite(state.position).all() and torch.isfinite(state.velocity).all()


@pytest.mark.parametrize("scene_name", BUILTIN_SCENES)
@pytest.mark.parametrize("name", POLICIES)
def test_every_policy_steps_200_agents_fast(name: str, scene_name: str, nsp) -> None:
    _run_without_nan(name, scene_name, n_agents=200, steps=3, nsp=nsp)


@pytest.mark.slow
@pytest.mark.parametrize("scene_name", BUILTIN_SCENES)
@pytest.mark.parametrize("name", POLICIES)
def test_every_policy_steps_200_agents_300_steps(name: str, scene_name: str, nsp) -> None:
    _run_without_nan(name, scene_name, n_agents=200, steps=300, nsp=nsp)


# -- NSP against its own rollout on real windows ---------------------------------------------
@pytest.fixture(scope="module")
def nsp_windows(data_root: Path):
    """The first two NSP SDD test windows of 3+ agents with no context edges (only that window's
    agents are neighbours, as in the simulator)."""
    from nsp_env.datasets import load_nsp_split

    batch = load_nsp_split(data_root, "test")
    has_context = torch.zeros(batch.num_agents, dtype=torch.bool)
    has_context[batch.neighbour_agent[~batch.neighbour_is_predicted]] = True
    windows = []
    for w in torch.unique(batch.window_id).tolist():
        rows = batch.window_id == w
        if rows.sum() >= 3 and batch.has_neighbours[rows].all() and not has_context[rows].any():
            windows.append(batch.select(rows))
        if len(windows) == 2:
            break
    assert windows, "no NSP test window without context agents"
    return windows


def _window_config(window) -> CrowdConfig:
    return CrowdConfig(
        n_agents=window.num_agents,
        walls="none",  # only the paper's physics acts
        contact_mode="sense",
        max_desired_speed_mps=None,
        goal_radius_m=1e-6,  # nobody leaves the scene on arrival:
        arrival="endpoint",  # a swept step can pass within 1e-6 m of the goal (the window's end)
    )


def _window_sim(window, policy: NSPPolicy, data_root: Path) -> CrowdSimulator:
    scene = load_scene(f"sdd/{window.scene_names[0]}", root=data_root)
    return CrowdSimulator(
        scene, _window_config(window), background_policy=policy, force_config=policy.force_config()
    )


def _twelve_steps(sim: CrowdSimulator) -> torch.Tensor:
    """``[A, 12, 2]`` positions of environment 0 over the next 12 steps (one NSP window)."""
    frames = []
    for _ in range(12):
        sim.step()
        frames.append(sim.state.position[0])
    return torch.stack(frames, 1)


def _start(sim: CrowdSimulator, window) -> None:
    """The window's 8 observed frames as history, its endpoint as goal, 12 steps of 0.4 s left."""
    reset_from_histories(
        sim, window.positions[:, :8], goals_px=window.goals_oracle, time_left=12 * 0.4, seed=3
    )


@pytest.mark.data
def test_nsp_policy_reproduces_nsp_one_step_prediction(
    nsp, nsp_windows, data_root: Path, tmp_path: Path
) -> None:
    model, cvae = nsp
    path = save_nsp(tmp_path / "random.safetensors", model, cvae)
    pairs = env_force = 0.0
    for n, window in enumerate(nsp_windows):
        policy = NSPPolicy.from_checkpoint(path, stochastic=True)
        sim = _window_sim(window, policy, data_root)
        fields = {0: sim.field}
        for stochastic in (False, True):
            policy.stochastic = stochastic
            _start(sim, window)
            generator = torch.Generator().set_state(sim.generator.get_state())
            outcome = sim.step()
            alpha_fn = (lambda _s, h, _p, g=generator: cvae.sample(h, g)) if stochastic else None
            with torch.no_grad():
                expected = rollout_windows(model, window, fields=fields, alpha_fn=alpha_fn)
            torch.testing.assert_close(sim.state.position[0], expected[:, 0], atol=1e-3, rtol=0)
            pairs += len(outcome.physics.pairs)
            env_force += float(outcome.forces.environment.abs().sum())
        if n == 0:  # and the whole deterministic 12-step rollout (receding window not yet due)
            policy.stochastic = False
            _start(sim, window)
            frames = _twelve_steps(sim)
            with torch.no_grad():
                expected = rollout_windows(model, window, fields=fields)
            torch.testing.assert_close(frames, expected, atol=1e-2, rtol=0)
    assert pairs > 0 and env_force > 0  # the comparison exercised F_col and F_env


@pytest.mark.data
def test_env_nsp_crowd_warmed_on_histories_reproduces_the_window_rollout(
    nsp, nsp_windows, data_root: Path
) -> None:
    """The env's own NSP crowd (`NSPCrowdModel`, no policy) started with ``histories_px``
    warms its LSTMs on the observed frames: its 12 steps are NSP's window rollout."""
    from nsp_env.models.crowd_model import NSPCrowdModel

    model, _ = nsp
    window = nsp_windows[0]
    scene = load_scene(f"sdd/{window.scene_names[0]}", root=data_root)
    sim = CrowdSimulator(
        scene,
        _window_config(window),
        crowd_model=NSPCrowdModel(model),
        force_config=model.config.force_config(),
    )
    _start(sim, window)
    frames = _twelve_steps(sim)
    with torch.no_grad():
        expected = rollout_windows(model, window, fields={0: sim.field})
    torch.testing.assert_close(frames, expected, atol=1e-2, rtol=0)
    # The default straight-line warm-up from the same start state gives another first step.
    last, previous = window.positions[:, 7], window.positions[:, 6]
    state = sim.reset(
        seed=3,
        positions_px=last,
        goals_px=window.goals_oracle,
        velocities_px=(last - previous) / 0.4,
    )
    sim.state = state.replace(time_left=torch.full_like(state.time_left, 12 * 0.4))
    sim.step()
    assert not torch.allclose(sim.state.position[0], expected[:, 0], atol=1e-2, rtol=0)


def test_nsp_policy_is_the_fast_path_and_validates(nsp) -> None:
    model, cvae = nsp
    policy = NSPPolicy(model, cvae, stochastic=True)
    sim = CrowdSimulator(load_scene("plaza"), CrowdConfig(n_agents=8), background_policy=policy)
    assert sim.crowd_model is policy.parameter_source
    with pytest.raises(ValueError, match="CVAE"):
        NSPPolicy(model, None, stochastic=True)
    with pytest.raises(ValueError, match="crowd_model"):
        CrowdSimulator(
            load_scene("plaza"),
            CrowdConfig(n_agents=8),
            crowd_model=SocialForcePolicy().parameter_source,
            background_policy=policy,
        )
    with pytest.raises(TypeError, match="crowd_model"):
        CrowdSimulator(
            load_scene("plaza"), CrowdConfig(n_agents=8), background_policy=policy.parameter_source
        )
    bad = CrowdSimulator(
        load_scene("plaza"), CrowdConfig(n_agents=4, dt=0.2), background_policy=NSPPolicy(model)
    )
    with pytest.raises(ValueError, match="dt"):
        bad.reset(seed=0)


def test_nsp_partial_reset_keeps_other_agents_state(nsp) -> None:
    model, _ = nsp
    policy = NSPPolicy(model)
    sim = CrowdSimulator(load_scene("plaza"), CrowdConfig(n_agents=10), background_policy=policy)
    sim.reset(seed=1)
    for _ in range(3):
        sim.step()
    source = policy.parameter_source
    h_before = source.goal_state[0].clone()
    hist_before = source._history.clone()
    agents = torch.zeros(1, 10, dtype=torch.bool)
    agents[0, [2, 5]] = True
    p, v = sim.state.position[0, [2, 5]].clone(), sim.state.velocity[0, [2, 5]].clone()
    policy.reset(sim, agents, sim.generator)  # two new agents mid-episode
    changed = (source.goal_state[0] != h_before).any(-1)
    assert changed[[2, 5]].all() and not changed[[0, 1, 3, 4, 6, 7, 8, 9]].any()
    assert torch.equal(source._history[[0, 1, 3]], hist_before[[0, 1, 3]])
    sim.step()  # feeds the current frame: the new agents' history is a straight line ending at p
    lag = torch.arange(7, -1, -1, dtype=torch.float32).view(1, 8, 1)
    expected = p[:, None] - lag * sim.config.dt * v[:, None]
    torch.testing.assert_close(source._history[[2, 5]], expected, atol=1e-3, rtol=0)
    assert torch.isfinite(sim.state.position).all()


# -- predictors --------------------------------------------------------------------------------
def _cv_pair(replan_every: int, steps: int = 40):
    config = CrowdConfig(n_agents=60, walls="none", max_steps=steps)
    scene = load_scene("plaza")
    out = []
    for policy in (
        ConstantVelocityPolicy(),
        PredictorPolicy(constant_velocity_predictor, replan_every),
    ):
        sim = CrowdSimulator(scene, config, background_policy=policy)
        sim.reset(seed=4)
        traj = [sim.state.position.clone()]
        for _ in range(steps):
            sim.step()
            traj.append(sim.state.position.clone())
        out.append(torch.stack(traj))
    return out


@pytest.mark.parametrize("replan_every", [1, 4])
def test_predictor_policy_around_constant_velocity_equals_constant_velocity(replan_every) -> None:
    cv, predicted = _cv_pair(replan_every)
    assert (cv[-1] - cv[0]).abs().max() > 50  # they moved
    torch.testing.assert_close(predicted, cv, atol=1e-2, rtol=0)


def goal_seeking_predictor(history: torch.Tensor, context: PredictionContext) -> torch.Tensor:
    """A user-written predictor: K = 3 straight walks towards the goal at 0.8, 1.2, 1.6 m/s.

    Lives in this test file to show that any callable works through the adapter; it uses the
    context (goals, scale) and returns samples ``[M, K, 12, 2]`` in metres (units="m").
    """
    assert isinstance(context, PredictionContext)
    assert history.shape[1:] == (8, 2) and context.goal.shape == (history.shape[0], 2)
    assert context.histories.shape[:2] == context.alive.shape
    assert context.units == "m" and context.scene is not None
    last = history[:, -1]
    to_goal = context.goal - last
    direction = to_goal / torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True).clamp_min(1e-6)
    speeds = torch.tensor([0.8, 1.2, 1.6]).view(1, 3, 1, 1)
    k = torch.arange(1, 13, dtype=torch.float32).view(1, 1, 12, 1) * context.dt
    return last[:, None, None] + direction[:, None, None] * speeds * k


def test_user_predictor_through_the_adapter() -> None:
    config = CrowdConfig(n_agents=20, max_steps=60)

    def run(seed: int) -> torch.Tensor:
        policy = PredictorPolicy(goal_seeking_predictor, units="m", sample="random")
        sim = CrowdSimulator(load_scene("plaza"), config, background_policy=policy)
        sim.reset(seed=seed)
        start = torch.linalg.vector_norm(sim.state.goal - sim.state.position, dim=-1)
        for _ in range(12):
            sim.step()
        end = torch.linalg.vector_norm(sim.state.goal - sim.state.position, dim=-1)
        assert (end < start - 120).float().mean() > 0.8  # heading for their goals
        return sim.state.position.clone()

    a, b, c = run(2), run(2), run(3)
    assert torch.equal(a, b) and not torch.equal(a, c)

    def numpy_predictor(history):  # numpy out, no context, shorter horizon
        return constant_velocity_predictor(history, horizon=4).numpy()

    sim = CrowdSimulator(
        load_scene("plaza"),
        CrowdConfig(n_agents=6),
        background_policy=PredictorPolicy(numpy_predictor, replan_every=4),
    )
    sim.reset(seed=0)
    for _ in range(9):
        sim.step()
    assert torch.isfinite(sim.state.position).all()

    broken = PredictorPolicy(lambda h: h[:, :3, :1])
    sim = CrowdSimulator(load_scene("plaza"), CrowdConfig(n_agents=6), background_policy=broken)
    sim.reset(seed=0)
    with pytest.raises(ValueError, match="must return"):
        sim.step()
    with pytest.raises(ValueError, match="horizon"):
        sim = CrowdSimulator(
            load_scene("plaza"),
            CrowdConfig(n_agents=6),
            background_policy=PredictorPolicy(lambda h: constant_velocity_predictor(h, 2), 3),
        )
        sim.reset(seed=0)
        sim.step()


def test_predictor_warm_start_uses_real_histories() -> None:
    n = 5
    torch.manual_seed(0)
    steps = torch.randn(n, 8, 2) * 5 + torch.tensor([8.0, 3.0])
    history = torch.tensor([700.0, 500.0]) + steps.cumsum(1)
    policy = PredictorPolicy(constant_velocity_predictor)
    config = CrowdConfig(n_agents=n, walls="none")
    sim = CrowdSimulator(load_scene("plaza"), config, background_policy=policy)
    reset_from_histories(sim, history, seed=0)
    sim.step()
    torch.testing.assert_close(sim.state.position[0], 2 * history[:, -1] - history[:, -2])


def test_partial_reset_of_a_history_policy() -> None:
    policy = PredictorPolicy(constant_velocity_predictor)
    sim = CrowdSimulator(load_scene("plaza"), CrowdConfig(n_agents=6), background_policy=policy)
    sim.reset(seed=0)
    for _ in range(3):
        sim.step()
    before = policy.history.sync(sim).clone()
    agents = torch.zeros(1, 6, dtype=torch.bool)
    agents[0, 1] = True
    policy.reset(sim, agents, sim.generator)
    after = policy.history.positions
    assert torch.equal(after[0, [0, 2, 3, 4, 5]], before[0, [0, 2, 3, 4, 5]])
    assert not torch.equal(after[0, 1], before[0, 1])
    assert torch.equal(after[0, 1, -1], sim.state.position[0, 1])


# -- mixing, the fast path, seeding --------------------------------------------------------------
def test_force_model_background_is_the_crowd_model_path() -> None:
    scene = load_scene("corridor")
    config = CrowdConfig(n_agents=40, max_steps=50)

    def run(**kwargs) -> torch.Tensor:
        sim = CrowdSimulator(scene, config, **kwargs)
        sim.reset(seed=9)
        for _ in range(30):
            sim.step()
        return sim.state.position.clone()

    default = run()
    fast = run(background_policy=SocialForcePolicy())
    slow = run(background_policy=MixedPolicy([(range(40), SocialForcePolicy())]))
    assert torch.equal(default, fast)
    torch.testing.assert_close(slow, fast, atol=1e-3, rtol=0)


def test_mixing_keeps_background_agents_out_of_the_agent_dicts() -> None:
    n = 10
    scene = load_scene("plaza")
    slow = SpawnConfig(preferred_speed_mps=0.3, speed_std_mps=0.0, min_speed_mps=0.1)
    config = CrowdConfig(n_agents=n, walls="none", max_steps=20, spawn=slow)
    tracks = _straight_tracks(scene, n, 60, seed=0, config=config)
    tracks[:3] = float("nan")  # ped_0..2 are learned; 3..9 replay recorded tracks
    env = crowd_v0.parallel_env(
        scene=scene,
        n_agents=n,
        learned_agents=3,
        config=config,
        background_policy=ReplayPolicy(tracks),
    )
    positions = tracks[:, 0].clone()
    positions[0] = tracks[3, 0] + torch.tensor([5.0, 0.0])  # ped_0 touches background agent 3
    positions[1:3] = torch.tensor([[100.0, 100.0], [1400.0, 900.0]])
    obs, _ = env.reset(seed=0, options={"positions_px": positions.numpy()})
    learned = ["ped_0", "ped_1", "ped_2"]
    assert env.possible_agents == learned and sorted(obs) == learned
    mpp = scene.metres_per_pixel
    # The nearest neighbour in ped_0's observation is background agent 3, 5 px away.
    np.testing.assert_allclose(obs["ped_0"][5:7], [-5 * mpp, 0.0], atol=1e-5)
    assert obs["ped_0"][9] == 1.0
    state = env.sim.state
    before = torch.linalg.vector_norm(state.goal[0, 0] - state.position[0, 0])
    obs, rewards, terms, truncs, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    for d in (obs, rewards, terms, truncs, infos):
        assert sorted(d) == learned
    assert infos["ped_0"]["colliding"]  # touching a background agent is a collision ...
    state = env.sim.state
    after = torch.linalg.vector_norm(state.goal[0, 0] - state.position[0, 0])
    progress = float(before - after) * mpp
    assert rewards["ped_0"] == pytest.approx(progress + config.reward.collision, abs=1e-4)
    for _ in range(5):  # ... and the background agents walk their recorded tracks
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    state = env.sim.state
    alive = state.alive[0, 3:]
    torch.testing.assert_close(
        state.position[0, 3:][alive], tracks[3:, 6][alive], atol=1e-3, rtol=0
    )


def three_speeds(history: torch.Tensor) -> torch.Tensor:
    """K = 3 samples ``[M, 3, 12, 2]``: constant velocity at half, full and 1.5 x the speed."""
    cv, last = constant_velocity_predictor(history), history[:, -1:]
    return torch.stack([last + (cv - last) * s for s in (0.5, 1.0, 1.5)], 1)


def test_seeded_runs_are_identical(nsp) -> None:
    model, cvae = nsp

    def run(seed: int) -> np.ndarray:
        background = MixedPolicy(
            [
                (range(0, 10), ORCAPolicy() if HAVE_PYRVO else SocialForcePolicy()),
                (range(10, 20), NSPPolicy(model, cvae, stochastic=True)),
            ],
            default=PredictorPolicy(three_speeds, sample="random"),  # env generator picks
        )
        env = crowd_v0.parallel_env(
            scene="plaza",
            n_agents=24,
            learned_agents=[21, 22],
            config=CrowdConfig(max_steps=12),
            background_policy=background,
        )
        env.reset(seed=seed)
        states = [env.state()]
        while env.agents:
            env.step({a: np.array([0.5, -0.5], np.float32) for a in env.agents})
            states.append(env.state())
        return np.stack(states)

    torch.manual_seed(1)  # the global RNG plays no part: every draw is the env's generator
    a = run(11)
    torch.manual_seed(2)
    b = run(11)
    c = run(12)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or np.abs(a - c).max() > 1e-2


def test_mixed_policy_rejects_overlapping_groups() -> None:
    policy = MixedPolicy([(range(0, 5), ConstantVelocityPolicy()), ([4, 6], SocialForcePolicy())])
    sim = CrowdSimulator(load_scene("plaza"), CrowdConfig(n_agents=8), background_policy=policy)
    with pytest.raises(ValueError, match="overlap"):
        sim.reset(seed=0)


# -- ORCA ---------------------------------------------------------------------------------------
@needs_pyrvo
def test_orca_avoids_a_head_on_collision() -> None:
    config = CrowdConfig(n_agents=2, walls="none", max_steps=60)
    positions = torch.tensor([[500.0, 500.0], [800.0, 500.0]])
    goals = positions.flip(0)
    closest = {}
    for name, policy in (("orca", ORCAPolicy(obstacles=False)), ("cv", ConstantVelocityPolicy())):
        sim = CrowdSimulator(load_scene("plaza"), config, background_policy=policy)
        sim.reset(seed=0, positions_px=positions, goals_px=goals)
        sim.state = sim.state.replace(velocity=(goals - positions)[None] / 8.0)
        gaps = []
        for _ in range(20):
            sim.step()
            gaps.append(
                float(torch.linalg.vector_norm(sim.state.position[0, 0] - sim.state.position[0, 1]))
            )
        closest[name] = min(gaps)
    radius = load_scene("plaza").agent_radius_px
    assert closest["cv"] < radius  # walking straight they meet
    assert closest["orca"] > 1.9 * radius


def test_obstacle_polygons_orientation() -> None:
    mask = np.zeros((60, 60), bool)
    mask[10:20, 10:30] = True  # a solid block
    mask[30:58, 30:58] = True
    mask[36:52, 36:52] = False  # a ring: solid outside, free hole inside
    polygons = obstacle_polygons(mask)
    areas = []
    for p in polygons:
        x, y = p[:, 0], p[:, 1]
        areas.append(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    assert len(polygons) == 3
    assert sum(a > 0 for a in areas) == 2 and sum(a < 0 for a in areas) == 1


def test_orca_import_error_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrvo", None)
    with pytest.raises(ImportError, match=r"nsp-env\[orca\]"):
        ORCAPolicy()


# -- replay -------------------------------------------------------------------------------------
def test_replay_follows_recorded_tracks_then_stops() -> None:
    scene = load_scene("plaza")
    tracks = _straight_tracks(scene, 12, 10, seed=5)
    replay = ReplayPolicy(tracks, after_end="stop")
    config = CrowdConfig(n_agents=12, walls="none", goal_radius_m=1e-6)
    sim = CrowdSimulator(scene, config, background_policy=replay)
    sim.reset(seed=5, positions_px=tracks[:, 0])
    for k in range(1, 10):
        sim.step()
        torch.testing.assert_close(sim.state.position[0], tracks[:, k], atol=1e-3, rtol=0)
    sim.step()  # the track is over: stand still
    assert torch.linalg.vector_norm(sim.state.velocity, dim=-1).max() < 1e-3
    assert replay.driven.all()
    placed = replay.place(torch.zeros(1, 12, 2), frame=-1)
    torch.testing.assert_close(placed[0], tracks[:, -1])


@pytest.mark.data
def test_replay_dataset_window_next_to_simulated_agents(nsp, nsp_windows, data_root) -> None:
    model, _ = nsp
    window = nsp_windows[0]
    a, n = window.num_agents, window.num_agents + 6
    replay = ReplayPolicy.from_windows(window, n_agents=n, start_frame=7)
    background = MixedPolicy([(replay.driven, replay)], default=NSPPolicy(model))
    scene = load_scene(f"sdd/{window.scene_names[0]}", root=data_root)
    # Nobody leaves on arrival (an end-point test at 1e-6 m; a swept step may pass the goal).
    config = CrowdConfig(n_agents=n, walls="none", goal_radius_m=1e-6, arrival="endpoint")
    sim = CrowdSimulator(scene, config, background_policy=background)
    spawned = sim.reset(seed=0)
    sim.reset(
        seed=0,
        positions_px=replay.place(spawned.position),
        goals_px=replay.place(spawned.goal, frame=-1),
    )
    for _ in range(12):
        sim.step()
    torch.testing.assert_close(
        sim.state.position[0, :a], window.positions[:, 19], atol=1e-2, rtol=0
    )
    assert torch.isfinite(sim.state.position).all()


# -- the black-box LSTM predictor ---------------------------------------------------------------
def test_lstm_predictor_shapes_invariance_and_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = LSTMPredictor(LSTMPredictorConfig(hidden_dim=32, embed_dim=16))
    history = torch.cumsum(torch.randn(7, 8, 2) * 5, 1) + 300
    out = model.predict(history)
    assert out.shape == (7, 12, 2)
    torch.testing.assert_close(model.predict(history + 100.0), out + 100.0, atol=1e-3, rtol=0)
    path = save_lstm_predictor(tmp_path / "p.safetensors", model, card={"note": "x"})
    loaded, card = load_lstm_predictor(path)
    assert card == {"note": "x"} and loaded.config == model.config
    assert torch.equal(loaded.predict(history), out)
    with pytest.raises(ValueError, match="history"):
        model.predict(torch.zeros(3, 5, 2))


def test_lstm_training_is_deterministic() -> None:
    torch.manual_seed(0)
    tracks = torch.cumsum(torch.randn(24, 20, 2) * 3 + 5, 1)
    config = PredictorTrainConfig(epochs=2, batch_size=8, seed=7)
    small = LSTMPredictorConfig(hidden_dim=16, embed_dim=8)
    a, info_a = train_predictor(tracks[:16], tracks[16:], small, config, log=lambda *_: None)
    b, info_b = train_predictor(tracks[:16], tracks[16:], small, config, log=lambda *_: None)
    for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    assert info_a["val_ade_px"] == info_b["val_ade_px"]


@pytest.mark.skipif(not SHIPPED_LSTM.is_file(), reason="shipped LSTM predictor not built yet")
def test_shipped_lstm_predictor_is_small_and_documented() -> None:
    assert SHIPPED_LSTM.stat().st_size < 2 * 1024 * 1024
    model, card = load_lstm_predictor("lstm_predictor")
    assert card["test"]["ade_px"] < card["test_constant_velocity"]["ade_px"]
    assert SHIPPED_LSTM.with_suffix(".md").is_file()
    policy = lstm_predictor_policy(replan_every=2)
    assert policy.card == card


@pytest.mark.data
@pytest.mark.skipif(not SHIPPED_LSTM.is_file(), reason="shipped LSTM predictor not built yet")
def test_shipped_lstm_predictor_test_ade_matches_its_card(data_root: Path) -> None:
    from nsp_env.datasets import load_nsp_split

    model, card = load_lstm_predictor("lstm_predictor")
    test = load_nsp_split(data_root, "test").positions
    ade, fde = evaluate(model, test)
    assert ade == pytest.approx(card["test"]["ade_px"], abs=1e-3)
    assert fde == pytest.approx(card["test"]["fde_px"], abs=1e-3)
    assert ade < 16.07  # better than constant velocity on the same windows


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small batches (a few agents) run faster single-threaded, above all on a busy machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
