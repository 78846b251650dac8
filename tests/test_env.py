"""The PettingZoo edge: API conformance, seeding, actions, learned agents, rendering."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from nsp_env import crowd_v0
from nsp_env.env import ActionError, CrowdConfig
from nsp_env.env.observation import observation_size


def small_env(**kwargs):
    kwargs.setdefault("scene", "corridor")
    kwargs.setdefault("n_agents", 12)
    kwargs.setdefault("config", CrowdConfig(n_agents=12, max_steps=40))
    return crowd_v0.parallel_env(**kwargs)


def test_parallel_api() -> None:
    parallel_api_test(small_env(), num_cycles=60)


def test_aec_api() -> None:
    api_test(crowd_v0.env(scene="corridor", n_agents=6), num_cycles=30)


def test_parallel_seed() -> None:
    parallel_seed_test(lambda: small_env(), num_cycles=30)


def _rollout(env, seed: int, steps: int) -> np.ndarray:
    env.reset(seed=seed)
    states = [env.state()]
    for _ in range(steps):
        if not env.agents:
            break
        # Walk straight at the goal: a fixed, deterministic policy of the observations.
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
        states.append(env.state())
    return np.stack(states)


def test_same_seed_same_episode_over_100_steps() -> None:
    env = crowd_v0.parallel_env(
        scene="plaza", n_agents=30, learned_agents=0, config=CrowdConfig(max_steps=150)
    )
    # With learned_agents=0 every pedestrian is a background agent; step via the simulator.
    first = env.sim.reset(seed=7)
    traj_a = [first.position.clone()]
    for _ in range(120):
        env.sim.step()
        traj_a.append(env.sim.state.position.clone())
    env.sim.reset(seed=7)
    traj_b = [env.sim.state.position.clone()]
    for _ in range(120):
        env.sim.step()
        traj_b.append(env.sim.state.position.clone())
    env.sim.reset(seed=8)
    traj_c = [env.sim.state.position.clone()]
    for _ in range(120):
        env.sim.step()
        traj_c.append(env.sim.state.position.clone())
    a, b, c = (np.stack([t.numpy() for t in tr]) for tr in (traj_a, traj_b, traj_c))
    np.testing.assert_array_equal(a, b)  # bitwise identical
    assert np.abs(a - c).max() > 10.0  # a different seed gives a different crowd


def test_same_seed_through_dict_api() -> None:
    env = small_env()
    a = _rollout(env, seed=3, steps=100)
    b = _rollout(env, seed=3, steps=100)
    c = _rollout(small_env(), seed=4, steps=100)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or np.abs(a - c).max() > 1e-3


def test_spaces_and_layout() -> None:
    env = small_env()
    obs, infos = env.reset(seed=0)
    agent = env.agents[0]
    assert env.observation_space(agent).shape == (observation_size(env.config.observation),)
    assert env.action_space(agent).shape == (2,)
    assert env.action_space(agent).high[0] == pytest.approx(env.config.max_acceleration_mps2)
    o = obs[agent]
    assert o.dtype == np.float32 and np.isfinite(o).all()
    # own velocity in m/s is a walking speed; the goal vector is the goal minus the position.
    speed = np.linalg.norm(o[:2])
    assert 0.3 < speed < 2.5
    i = env.agent_name_mapping[agent]
    state = env.state().reshape(-1, 7)
    np.testing.assert_allclose(o[2:4], state[i, 4:6] - state[i, 0:2], rtol=1e-5, atol=1e-4)
    assert o[4] > 0  # time to deadline
    assert env.state().shape == env.state_space.shape


def test_action_errors_name_the_problem() -> None:
    env = small_env()
    env.reset(seed=0)
    good = {a: np.zeros(2) for a in env.agents}
    with pytest.raises(ActionError, match="unknown agents"):
        env.step({**good, "ped_999": np.zeros(2)})
    with pytest.raises(ActionError, match="no action for live agents"):
        env.step(dict(list(good.items())[1:]))
    with pytest.raises(ActionError, match="NaN or infinite"):
        env.step({**good, env.agents[0]: np.array([np.nan, 0.0])})
    with pytest.raises(ActionError, match=r"shape \(2,\)"):
        env.step({**good, env.agents[0]: np.zeros(3)})
    with pytest.raises(ActionError, match="not numeric"):
        env.step({**good, env.agents[0]: "fast"})
    _, _, _, _, infos = env.step({**good, env.agents[0]: np.array([100.0, 0.0])})
    assert infos[env.agents[0]]["action_clipped"]
    strict = small_env(config=CrowdConfig(n_agents=12, action_out_of_bounds="error"))
    strict.reset(seed=0)
    with pytest.raises(ActionError, match="outside"):
        strict.step({a: np.array([100.0, 0.0]) for a in strict.agents})


def test_learned_agents_mix_with_background() -> None:
    env = crowd_v0.parallel_env(scene="plaza", n_agents=40, learned_agents=3)
    obs, _ = env.reset(seed=1)
    assert env.possible_agents == ["ped_0", "ped_1", "ped_2"]
    assert set(obs) == set(env.possible_agents)
    # Background agents (3..39) keep walking under the crowd model while learned ones stand.
    start = env.sim.state.position.clone()
    for _ in range(5):
        _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    moved = (env.sim.state.position - start).norm(dim=-1)[0]
    # Most walk on; the few that meet someone in these 2 s yield (the crowd model avoids).
    assert (moved[3:] > 20).float().mean() > 0.8
    # Learned agents applied zero acceleration: they kept their start velocity.
    assert "forces" in infos["ped_0"] and infos["ped_0"]["forces"]["goal"].shape == (2,)
    with pytest.raises(ActionError, match="unknown agent"):
        env.action_space("ped_10")


def test_goal_termination_removes_agent() -> None:
    env = small_env(n_agents=1, config=CrowdConfig(n_agents=1, max_steps=400))
    obs, _ = env.reset(
        seed=0, options={"positions_px": [[100.0, 150.0]], "goals_px": [[300.0, 150.0]]}
    )
    done = False
    for _ in range(100):
        # A steering controller: relax towards 1.3 m/s along the goal vector within 0.5 s.
        o = obs["ped_0"]
        desired = 1.3 * o[2:4] / np.linalg.norm(o[2:4])
        obs, rewards, terms, truncs, infos = env.step({"ped_0": (desired - o[:2]) / 0.5})
        if terms.get("ped_0"):
            done = True
            assert rewards["ped_0"] > env.config.reward.goal * 0.9
            break
    assert done and env.agents == []


def _arrivals_soon(background_on_goal: str | None):
    """Four pedestrians (two learned) 1 m short of their goals, 30 steps on."""
    config = CrowdConfig(n_agents=4, max_steps=50, background_on_goal=background_on_goal)
    env = crowd_v0.parallel_env(scene="plaza", learned_agents=2, config=config, crowd_model="sf25")
    env.reset(seed=0)
    start = env.sim.state.position[0].clone()
    offset = torch.tensor([1.0 / env.scene.metres_per_pixel, 0.0])
    env.reset(seed=0, options={"positions_px": start, "goals_px": start + offset})
    arrived = torch.zeros(4, dtype=torch.bool)
    mpp = env.scene.metres_per_pixel
    for _ in range(30):
        if env.agents:  # the learned pair steers at its goals (0.8 m/s along +x)
            v_x = env.sim.state.velocity[0, :2, 0] * mpp
            env.step({a: np.array([2.0 * float(v_x[int(a[4:])] < 0.8), 0.0]) for a in env.agents})
            outcome = env._last_outcome
        else:  # they left: the background walks on, stepped by the simulator
            outcome = env.sim.step()
        arrived |= outcome.arrived[0]
    return env, arrived


def test_background_keeps_its_density_by_default() -> None:
    env, arrived = _arrivals_soon(None)
    assert env.config.background_on_goal == "respawn"
    assert arrived.all()  # learned and background pedestrians all reached their goals
    assert env.agents == []  # the learned ones left (on_goal="leave")
    alive = env.sim.state.alive[0]
    assert alive.tolist() == [False, False, True, True]  # the background walks on
    old, arrived = _arrivals_soon("leave")  # the behaviour before: everybody leaves
    assert arrived.all() and not old.sim.state.alive.any()


def test_truncation_at_step_limit() -> None:
    env = small_env(config=CrowdConfig(n_agents=12, max_steps=5))
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, truncs, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(truncs.values()) and env.agents == []


def test_render_rgb_array_and_headless_human() -> None:
    env = small_env(render_mode="rgb_array")
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    human = small_env(render_mode="human")
    human.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        human.step({a: np.zeros(2) for a in human.agents})
        human.render()
    human.close()


def test_bad_reset_options() -> None:
    env = small_env()
    with pytest.warns(UserWarning, match="unknown reset options"):
        env.reset(seed=0, options={"position": [[0, 0]]})
    with pytest.raises(ValueError, match="positions_px must have shape"):
        env.reset(seed=0, options={"positions_px": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="velocities_px contains NaN"):
        n = env.config.n_agents
        env.reset(seed=0, options={"velocities_px": np.full((n, 2), np.nan)})
    history = np.zeros((n, 8, 2)) + np.arange(8)[None, :, None]
    with pytest.raises(ValueError, match=r"histories_px must have shape .* L >= 2"):
        env.reset(seed=0, options={"histories_px": history[:, :1]})
    with pytest.raises(ValueError, match="histories_px contains NaN"):
        env.reset(seed=0, options={"histories_px": np.where(history > 6, np.inf, history)})
    with pytest.raises(ValueError, match="do not also give positions_px"):
        env.reset(seed=0, options={"histories_px": history, "positions_px": history[:, -1]})


def _towards_centre(env) -> dict:
    """Full acceleration (5 m/s^2) towards the plaza's centre (30 m, 20 m), open floor."""
    state = env.state().reshape(env.config.n_agents, 7)
    actions = {}
    for a in env.agents:
        d = np.array([30.0, 20.0]) - state[env.agent_name_mapping[a], :2]
        actions[a] = (5.0 * d / np.linalg.norm(d)).astype(np.float32)
    return actions


def test_learned_agents_keep_to_the_speed_limit() -> None:
    """Full throttle for 20 steps: never faster than max_speed_mps, and the limit is reported."""
    env = crowd_v0.parallel_env(scene="plaza", n_agents=4, learned_agents=2, crowd_model="sf25")
    env.reset(seed=0)
    limited_once = False
    for _ in range(20):
        _, _, _, _, infos = env.step(_towards_centre(env))
        speed = np.linalg.norm(env.state().reshape(4, 7)[:2, 2:4], axis=1)
        assert (speed <= 2.5 * (1 + 1e-5)).all(), speed
        limited_once |= any(info["speed_limited"] for info in infos.values())
        if not env.agents:
            break
    assert limited_once
    with pytest.raises(ValueError, match="max_speed_mps must be positive"):
        crowd_v0.parallel_env(scene="plaza", n_agents=4, max_speed_mps=0.0)


def test_speed_limit_can_be_lifted() -> None:
    env = crowd_v0.parallel_env(
        scene="plaza", n_agents=4, learned_agents=1, crowd_model="sf25", max_speed_mps=None
    )
    assert (
        env.max_speed_mps == 2.5
    )  # None means the config's default, CrowdConfig.max_desired_speed_mps
    free = crowd_v0.parallel_env(
        scene="plaza", n_agents=4, learned_agents=1, crowd_model="sf25", max_speed_mps=float("inf")
    )
    free.reset(seed=0)
    for _ in range(4):
        free.step(_towards_centre(free))
    assert np.linalg.norm(free.state().reshape(4, 7)[0, 2:4]) > 2.5
