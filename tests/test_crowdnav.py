"""The single-agent Gymnasium edge: checker, vector envs, seeding, actions, episode ends."""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import nsp_env
from nsp_env import CrowdNavEnv
from nsp_env.env import ActionError, CrowdConfig, CrowdEnv
from nsp_env.env.registration import CROWDNAV_ID
from nsp_env.routes import RouteConfig

SMALL = {"scene": "corridor", "n_background": 8, "max_steps": 30}


def make(**kwargs):
    return gymnasium.make(CROWDNAV_ID, **{**SMALL, **kwargs})


def steer(obs: np.ndarray, speed: float = 1.3, tau: float = 0.5) -> np.ndarray:
    """Relax towards ``speed`` m/s along the goal vector within ``tau`` s."""
    desired = speed * obs[2:4] / max(np.linalg.norm(obs[2:4]), 1e-9)
    return np.clip((desired - obs[:2]) / tau, -5, 5).astype(np.float32)


def brake(obs: np.ndarray, dt: float = 0.4) -> np.ndarray:
    """Stop within one step and stand still."""
    return np.clip(-obs[:2] / dt, -5, 5).astype(np.float32)


def rollout(env, seed: int, steps: int, action_seed: int = 0):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(rng.uniform(-5, 5, 2).astype(np.float32))
        out.append(np.append(obs, [reward, info["min_distance"]]))
        if term or trunc:
            break
    return out


def test_registered_on_import_and_passes_env_checker() -> None:
    assert CROWDNAV_ID in gymnasium.registry and nsp_env.CrowdNavEnv is CrowdNavEnv
    env = make()
    assert isinstance(env.unwrapped, CrowdNavEnv)
    with warnings.catch_warnings():
        # Expected advice: unbounded observation Box and an m/s^2 (not [-1, 1]) action Box,
        # both as in the multi-agent env; a headless "human" render.
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    env.close()


def test_same_layout_and_actions_as_multi_agent_env() -> None:
    env = CrowdNavEnv(**SMALL)
    ma = CrowdEnv(scene="corridor", n_agents=9, learned_agents=1, config=env.config)
    assert env.observation_space == ma.observation_space("ped_0")
    assert env.action_space == ma.action_space("ped_0")
    obs, _ = env.reset(seed=4)
    ma_obs, _ = ma.reset(seed=4)
    np.testing.assert_array_equal(obs, ma_obs["ped_0"])
    action = np.array([1.0, -0.5], np.float32)
    obs, reward, *_ = env.step(action)
    ma_obs, ma_rewards, *_ = ma.step({"ped_0": action})
    np.testing.assert_allclose(obs, ma_obs["ped_0"], atol=1e-6)
    assert reward == pytest.approx(ma_rewards["ped_0"], abs=1e-6)


def test_seeding_reproduces_episodes_exactly() -> None:
    env = CrowdNavEnv(**SMALL)
    a, b = rollout(env, seed=3, steps=25), rollout(env, seed=3, steps=25)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    # A fresh env with the same seed, and gymnasium.make's wrapped one, agree too.
    for other in (CrowdNavEnv(**SMALL), make()):
        for x, y in zip(a, rollout(other, seed=3, steps=25), strict=True):
            np.testing.assert_array_equal(x, y)
    c = rollout(env, seed=4, steps=25)
    assert not np.array_equal(a[0], c[0])
    # np_random (seeded by the API) is not what drives the crowd.
    env.reset(seed=3)
    env.np_random = np.random.default_rng(12345)
    obs_after, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs_after, a[0])


def test_sync_and_async_vector_envs() -> None:
    fns = [lambda: make(n_background=4, max_steps=6)] * 2
    sync = gymnasium.vector.SyncVectorEnv(fns)
    asyn = gymnasium.vector.AsyncVectorEnv(fns)
    try:
        results = []
        for vec in (sync, asyn):
            obs, _ = vec.reset(seed=7)
            assert obs.shape == (2, *vec.single_observation_space.shape)
            vec.action_space.seed(0)
            trace = [obs]
            ends = 0
            for _ in range(8):  # past the 6-step limit: autoreset
                obs, reward, term, trunc, info = vec.step(vec.action_space.sample())
                trace.append(obs)
                ends += int(np.sum(term | trunc))
                assert info["min_distance"].shape == (2,)  # autoreset steps carry reset infos
            assert ends >= 2
            results.append(np.stack(trace))
        np.testing.assert_array_equal(results[0], results[1])
        # Environment i got seed 7 + i, so the two copies differ.
        assert not np.array_equal(results[0][0, 0], results[0][0, 1])
    finally:
        sync.close()
        asyn.close()


def test_straight_walk_through_empty_scene_reaches_goal() -> None:
    env = make(scene="plaza", n_background=0, max_steps=200)
    obs, info = env.reset(seed=0)
    assert math.isinf(info["min_distance"])
    total = 0.0
    for _ in range(200):
        obs, reward, term, trunc, info = env.step(steer(obs))
        total += reward
        if term or trunc:
            break
    assert term and not trunc and info["arrived"] and info["is_success"]
    assert info["collision_count"] == 0
    assert info["time_to_goal"] == pytest.approx(info["elapsed"])
    assert 10 < info["time_to_goal"] < 200 * 0.4
    assert total > env.unwrapped.config.reward.goal
    # The terminal observation shows the arrival, not a new goal.
    assert np.linalg.norm(obs[2:4]) <= env.unwrapped.config.goal_radius_m + 1e-6
    with pytest.raises(RuntimeError, match="call reset"):
        env.unwrapped.step(np.zeros(2, np.float32))


def test_standing_still_in_a_crowd_is_touched() -> None:
    # The paper's straight-line crowd: its flow crosses the robot's spot on this seed (with
    # routes the 30 walkers keep to the corridor's cheapest lanes and pass 3 m away).
    config = CrowdConfig(on_goal="respawn", routes=RouteConfig(mode="straight"))
    kwargs = {"scene": "corridor", "n_background": 30, "max_steps": 60, "config": config}
    env = CrowdNavEnv(**kwargs)
    obs, _ = env.reset(seed=1)
    r2 = 2 * env.radius_m
    touched = None
    for k in range(60):
        obs, reward, term, trunc, info = env.step(brake(obs))
        if info["collision"]:
            touched = k
            assert info["min_distance"] < r2
            assert reward <= env.config.reward.collision + 0.5  # penalty dominates
            break
        assert info["min_distance"] >= r2 - 1e-6
    assert touched is not None and info["collision_count"] == 1
    assert not term  # collisions do not end the episode by default
    assert set(info["forces"]) == {"goal", "pedestrian", "environment"}
    assert np.linalg.norm(info["forces"]["pedestrian"]) > 0  # the crowd pushes on it

    ends = CrowdNavEnv(**kwargs, terminate_on_collision=True)
    obs, _ = ends.reset(seed=1)
    steps = 0
    term = trunc = False
    while not (term or trunc):
        obs, _, term, trunc, info = ends.step(brake(obs))
        steps += 1
    assert term and steps == touched + 1 and info["collision"] and not info["is_success"]


def test_action_validation() -> None:
    env = CrowdNavEnv(**SMALL)
    env.reset(seed=0)
    for bad in ([np.nan, 0.0], [0.0, np.inf]):
        with pytest.raises(ActionError, match="NaN or infinite"):
            env.step(np.array(bad))
    with pytest.raises(ActionError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ActionError, match="not numeric"):
        env.step("fast")
    *_, info = env.step(np.array([50.0, 0.0]))
    assert info["action_clipped"]
    assert np.abs(info["acceleration"]).max() <= 5.0 + 1e-4
    strict = CrowdNavEnv(**SMALL, config=CrowdConfig(action_out_of_bounds="error"))
    strict.reset(seed=0)
    with pytest.raises(ActionError, match="outside"):
        strict.step(np.array([0.0, -6.0]))


def test_robot_speed_and_acceleration_limits() -> None:
    env = CrowdNavEnv(**SMALL, max_speed_mps=0.8, max_acceleration_mps2=1.0)
    assert env.action_space.high.tolist() == [1.0, 1.0]
    obs, _ = env.reset(seed=0)
    assert np.linalg.norm(obs[:2]) <= 0.8 + 1e-5
    position = env.sim.state.position[0, 0].clone()
    limited = False
    for _ in range(10):
        obs, *_, info = env.step(np.array([1.0, 1.0], np.float32))
        limited |= info["speed_limited"]
        assert np.linalg.norm(obs[:2]) <= 0.8 + 1e-5
        moved = torch.linalg.vector_norm(env.sim.state.position[0, 0] - position)
        assert float(moved) * env.scene.metres_per_pixel <= 0.8 * 0.4 + 1e-4
        position = env.sim.state.position[0, 0].clone()
    assert limited
    same = CrowdNavEnv(**SMALL, radius_m=0.3)  # the corridor crowd's radius: nothing changes
    assert same.radius_m == pytest.approx(0.3) and same.sim.uniform_radius
    with pytest.raises(ValueError, match="radius_m"):
        CrowdNavEnv(**SMALL, radius_m=0.0)


R_ROBOT, R_PED = 0.6, 0.3  # m (corridor: 0.04 m/px, the crowd's radius 7.5 px = 0.3 m)


def _standing_pair(gap_m: float, radius_m: float | None):
    """A controlled agent and one background pedestrian, both at rest, ``gap_m`` apart, the
    pedestrian keeping its (zero) velocity; one step of standing still."""
    from policies import ConstantVelocityPolicy

    env = CrowdNavEnv(
        scene="corridor",
        n_background=1,
        max_steps=5,
        radius_m=radius_m,
        background_policy=ConstantVelocityPolicy(),
    )
    mpp = env.scene.metres_per_pixel
    positions = np.array([[750.0, 150.0], [750.0 + gap_m / mpp, 150.0]])
    goals = np.array([[1400.0, 150.0], [100.0, 150.0]])
    env.reset(seed=0, options={"positions_px": positions, "goals_px": goals})
    env.sim.state = env.sim.state.replace(velocity=torch.zeros_like(env.sim.state.velocity))
    *_, info = env.step(np.zeros(2, np.float32))
    assert info["min_distance"] == pytest.approx(gap_m, abs=1e-4)  # nobody moved
    return env, info


def test_robot_radius_sets_the_contact_distance() -> None:
    robot, info = _standing_pair(0.8, R_ROBOT)  # 2 r_ped < 0.8 m < r_robot + r_ped
    assert robot.radius_m == R_ROBOT and robot.crowd_radius_m == pytest.approx(R_PED)
    radii = robot.sim.radii_px[0] * robot.scene.metres_per_pixel
    torch.testing.assert_close(radii, torch.tensor([R_ROBOT, R_PED]))
    assert not robot.sim.uniform_radius and robot.sim.radius_px == pytest.approx(7.5)
    assert info["collision"] and info["collision_count"] == 1
    _, info = _standing_pair(0.8, None)  # a pedestrian-sized agent at that distance: no contact
    assert not info["collision"]
    _, info = _standing_pair(R_ROBOT + R_PED + 0.02, R_ROBOT)  # just beyond r_robot + r_ped
    assert not info["collision"]
    # The rendered frame draws each disc at its own radius.
    np.testing.assert_allclose(robot.sim.render_arrays()["radius_px"], [15.0, 7.5])


def test_robot_radius_in_a_crowd() -> None:
    env = CrowdNavEnv(scene="corridor", n_background=30, max_steps=40, radius_m=R_ROBOT)
    contact = R_ROBOT + R_PED
    wide = 0  # contacts a pedestrian-sized agent would not have had
    for seed in (1, 2):
        obs, info = env.reset(seed=seed)
        # Spawning keeps separation_radii * (r_i + r_j) / 2 = r_robot + r_ped between centres.
        assert info["min_distance"] >= contact - 1e-5
        for _ in range(40):
            obs, _, term, trunc, info = env.step(brake(obs))
            d = info["min_distance"]
            if abs(d - contact) > 1e-4:  # away from the touching boundary
                assert info["collision"] == (d < contact), d
            wide += int(info["collision"] and d >= 2 * R_PED)
            if term or trunc:
                break
    assert wide > 0


def test_robot_keeps_its_own_radius_from_walls() -> None:
    # The corridor's north wall covers rows y < 30 px; drive the agent into it at full speed.
    ends = {}
    for radius_m in (R_ROBOT, None):
        env = CrowdNavEnv(scene="corridor", n_background=0, max_steps=30, radius_m=radius_m)
        env.reset(seed=0, options={"positions_px": [[750.0, 150.0]], "goals_px": [[1400.0, 150.0]]})
        lowest = math.inf
        for _ in range(15):
            env.step(np.array([0.0, -5.0], np.float32))
            p = env.sim.state.position[0, 0]
            clearance, _, _ = env.sim.walls.lookup(p)
            lowest = min(lowest, float(clearance) * env.scene.metres_per_pixel)
        ends[radius_m] = lowest
    assert ends[R_ROBOT] >= R_ROBOT - 0.02  # its disc, not the pedestrian's, stays out
    assert ends[R_ROBOT] <= R_ROBOT + 0.05  # and it did reach the wall
    assert R_PED - 0.02 <= ends[None] <= R_PED + 0.05


def test_robot_with_own_radius_passes_env_checker() -> None:
    env = make(radius_m=0.45, max_speed_mps=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    env.close()


def test_background_policy_options() -> None:
    from nsp_env.physics.parameters import SOCIAL_FORCE_PRESETS
    from policies import ConstantVelocityPolicy, SocialForcePolicy

    assert CrowdNavEnv(**SMALL, background_policy="sf50").sim.crowd_model.k_pair == 50.0
    src = SOCIAL_FORCE_PRESETS["sf25"]
    assert CrowdNavEnv(**SMALL, background_policy=src).sim.crowd_model is src
    policy = SocialForcePolicy(k_pair=40.0)
    env = CrowdNavEnv(**SMALL, background_policy=policy)
    assert env.sim.crowd_model is policy.parameter_source
    # Any Policy object drives the background through the simulator.
    still = CrowdNavEnv(**SMALL, background_policy=ConstantVelocityPolicy())
    still.reset(seed=0)
    v0 = still.sim.state.velocity[0, 1:].clone()
    still.step(np.zeros(2, np.float32))
    kept = torch.linalg.vector_norm(still.sim.state.velocity[0, 1:] - v0, dim=-1) < 1e-4
    assert float(kept.float().mean()) >= 0.75  # all but those sliding along a wall
    forced = CrowdNavEnv(**SMALL, background_policy="sf25")
    forced.reset(seed=0)
    forced.step(np.zeros(2, np.float32))
    kept = torch.linalg.vector_norm(forced.sim.state.velocity[0, 1:] - v0, dim=-1) < 1e-4
    assert float(kept.float().mean()) < 0.25
    with pytest.raises(ValueError, match="unknown crowd model"):
        CrowdNavEnv(**SMALL, background_policy="nope")
    with pytest.raises(TypeError, match="background_policy"):
        CrowdNavEnv(**SMALL, background_policy=3.0)


def test_render_and_reset_options() -> None:
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"start": [0, 0]})
    positions = np.stack([np.linspace(100, 1400, 9), np.full(9, 150.0)], -1)
    obs, _ = env.reset(seed=0, options={"positions_px": positions})
    assert np.allclose(env.unwrapped.sim.state.position[0].numpy(), positions)
    env.close()


def test_simulator_per_agent_radii() -> None:
    from nsp_env.env.simulator import CrowdSimulator
    from nsp_env.scenes import load_scene

    scene = load_scene("corridor")
    config = CrowdConfig(n_agents=12)
    radii = 5.0 + 10.0 * torch.rand(2, 12, generator=torch.Generator().manual_seed(0))
    sim = CrowdSimulator(scene, config, n_envs=2, agent_radius_px=radii)
    assert sim.radii_px.shape == (2, 12) and not sim.uniform_radius
    assert sim.radius_px == scene.agent_radius_px  # mixed radii: the crowd's default
    state = sim.reset(seed=0)
    d = torch.cdist(state.position, state.position)
    need = radii[:, :, None] + radii[:, None, :]  # separation_radii (2) * (r_i + r_j) / 2
    off = ~torch.eye(12, dtype=torch.bool)
    assert bool((d[:, off] >= need[:, off] - 1e-3).all())
    outcome = sim.step()
    contacts = outcome.contacts
    pairs_d = d.new_tensor(
        [
            float(torch.linalg.vector_norm(sim.state.position[b, i] - sim.state.position[b, j]))
            for b, i, j in contacts.tolist()
        ]
    )
    assert bool((pairs_d < need[contacts[:, 0], contacts[:, 1], contacts[:, 2]]).all())
    # Uniform radii (a scalar or an equal [N]) behave like the scalar.
    assert CrowdSimulator(scene, config, agent_radius_px=np.full(12, 9.0)).radius_px == 9.0
    assert CrowdSimulator(scene, config, agent_radius_px=9.0).uniform_radius
    assert CrowdSimulator(scene, config).radii_px.unique().tolist() == [scene.agent_radius_px]
    with pytest.raises(ValueError, match="agent_radius_px"):
        CrowdSimulator(scene, config, agent_radius_px=np.ones(5))
    with pytest.raises(ValueError, match="agent_radius_px"):
        CrowdSimulator(scene, config, agent_radius_px=-1.0)
