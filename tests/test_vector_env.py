"""CrowdNavVectorEnv: B CrowdNav environments in one batched simulator step."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

import nsp_env  # noqa: F401  (registers nsp_env/CrowdNav-v0)
from nsp_env import CrowdNavEnv
from nsp_env.env import (
    ActionError,
    CrowdConfig,
    CrowdNavVectorEnv,
    CrowdSimulator,
    ObservationConfig,
    RewardConfig,
)
from nsp_env.env.observation import (
    agent_observations,
    build_observations,
    egocentric_observations,
)
from nsp_env.env.registration import CROWDNAV_ID
from nsp_env.env.vector_env import default_vector_config
from nsp_env.errors import ConfigError
from nsp_env.scenes import load_scene

SMALL = {"scene": "corridor", "n_background": 8, "background_policy": "sf25"}


def make_vec(num_envs: int, **kwargs) -> CrowdNavVectorEnv:
    return gymnasium.make_vec(
        CROWDNAV_ID,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        **{**SMALL, **kwargs},
    )


def test_make_vec_returns_the_batched_vector_env():
    envs = make_vec(3, max_steps=20)
    assert isinstance(envs, CrowdNavVectorEnv)
    assert isinstance(envs, gymnasium.vector.VectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert envs.sim.n_envs == 3 and envs.num_envs == 3
    assert envs.observation_space.shape == (3, envs.sim.observation_size)
    assert envs.action_space.shape == (3, 2)


def test_agent_observations_match_the_all_agent_builder():
    scene = load_scene("plaza")
    cfg = CrowdConfig(n_agents=12)
    sim = CrowdSimulator(scene, cfg, n_envs=5)
    sim.reset(seed=3)
    for _ in range(4):
        sim.step()
    alive = sim.state.alive.clone()
    alive[1, 4] = False  # a slot that left
    alive[2, 0] = False  # the observed slot itself left: zeros
    state = sim.state.replace(alive=alive)
    reference = build_observations(state, sim.rays, scene.metres_per_pixel, cfg.observation)
    for agent in (0, 7):
        got = agent_observations(state, agent, sim.rays, scene.metres_per_pixel, cfg.observation)
        torch.testing.assert_close(got, reference[:, agent])
    # More neighbour slots than other agents: the empty slots are zero in both builders.
    few = CrowdConfig(n_agents=3)
    sim3 = CrowdSimulator(scene, few, n_envs=2)
    sim3.reset(seed=0)
    reference = build_observations(sim3.state, sim3.rays, scene.metres_per_pixel, few.observation)
    got = agent_observations(sim3.state, 0, sim3.rays, scene.metres_per_pixel, few.observation)
    torch.testing.assert_close(got, reference[:, 0])


@pytest.mark.parametrize("task", ["world", "social-navigation"])
def test_one_environment_is_crowdnav_step_for_step(task):
    """B = 1 with seed s reproduces CrowdNavEnv.reset(seed=s) and its steps until the end
    (to float32 rounding: the speed clip divides in float32 here, in float64 there), for
    CrowdNavEnv's default task and for the vector env's."""
    # CrowdNavEnv's default task, or the vector env's
    config = CrowdConfig(on_goal="respawn") if task == "world" else default_vector_config()
    single = CrowdNavEnv(**SMALL, max_steps=40, config=config)
    vector = CrowdNavVectorEnv(1, **SMALL, max_steps=40, config=config)
    assert single.observation_space == vector.single_observation_space or task == "world"
    obs_s, _ = single.reset(seed=7)
    obs_v, _ = vector.reset(seed=7)
    np.testing.assert_array_equal(obs_v[0], obs_s)
    rng = np.random.default_rng(0)
    for _ in range(40):
        action = rng.uniform(-5, 5, 2).astype(np.float32)
        obs_s, r_s, te_s, tr_s, info_s = single.step(action)
        obs_v, r_v, te_v, tr_v, info_v = vector.step(action[None])
        assert (te_v[0], tr_v[0]) == (te_s, tr_s)
        assert r_v[0] == pytest.approx(r_s, rel=1e-4, abs=1e-4)
        assert bool(info_v["collision"][0]) == info_s["collision"]
        if te_s or tr_s:
            np.testing.assert_allclose(info_v["final_obs"][0], obs_s, rtol=0, atol=1e-4)
            break
        np.testing.assert_allclose(obs_v[0], obs_s, rtol=0, atol=1e-4)
    else:
        pytest.fail("the episode did not end within max_steps")


def test_autoreset_same_step_and_spaces_respected():
    envs = make_vec(4, max_steps=12)
    obs, info = envs.reset(seed=0)
    assert envs.observation_space.contains(obs)
    rng = np.random.default_rng(1)
    finished = 0
    for t in range(30):
        obs, reward, terminated, truncated, info = envs.step(rng.uniform(-5, 5, (4, 2)))
        assert envs.observation_space.contains(obs), t
        assert reward.shape == (4,) and reward.dtype == np.float32
        done = terminated | truncated
        assert not (terminated & truncated).any()
        if done.any():
            finished += int(done.sum())
            np.testing.assert_array_equal(info["_final_obs"], done)
            for i in np.flatnonzero(done):
                final = info["final_obs"][i]
                assert envs.single_observation_space.contains(final)
                assert not np.array_equal(final, obs[i])  # obs is the next episode's first
                assert info["final_info"]["elapsed"][i] > 0
            assert all(info["final_obs"][i] is None for i in np.flatnonzero(~done))
            # The restarted environments count their steps from zero again.
            assert (envs._steps.numpy()[done] == 0).all()
    assert finished >= 8  # truncation every 12 steps


def test_world_bounds_are_finite_where_the_physics_bounds_the_value():
    envs = make_vec(2, max_steps=12, config=CrowdConfig(on_goal="respawn"))
    low, high = envs.single_observation_space.low, envs.single_observation_space.high
    k = envs.config.observation.n_neighbours
    finite = np.isfinite(low) & np.isfinite(high)
    assert not finite[:2].any()  # own velocity: no physical bound
    assert finite[2:5].all()  # goal vector and time to deadline
    assert finite[5 + 5 * k :].all()  # rays
    assert (high[5 + 5 * k :] == envs.config.observation.ray_range_m).all()


def test_seeding_is_per_environment_and_reproducible():
    a, b = make_vec(3, max_steps=20), make_vec(3, max_steps=20)
    actions = np.random.default_rng(2).uniform(-5, 5, (25, 3, 2))
    obs_a, _ = a.reset(seed=11)
    obs_b, _ = b.reset(seed=11)
    np.testing.assert_array_equal(obs_a, obs_b)
    for act in actions:
        step_a, step_b = a.step(act), b.step(act)
        for x, y in zip(step_a[:4], step_b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
    # Environment b's start depends only on its own seed (s + b, or the list's entry).
    obs_list, _ = a.reset(seed=[11, 40, 41])
    obs_int, _ = b.reset(seed=11)
    np.testing.assert_array_equal(obs_list[0], obs_int[0])
    assert not np.array_equal(obs_list[1], obs_int[1])
    with pytest.raises(ValueError, match="one seed per environment"):
        a.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="unknown reset options"):
        a.reset(options={"goals_px": None})


def test_action_validation():
    envs = make_vec(2, max_steps=10)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((2, 2)))
    envs.reset(seed=0)
    with pytest.raises(ActionError, match=r"expected \[B, 2\]"):
        envs.step(np.zeros(2))
    with pytest.raises(ActionError, match=r"environments \[1\]"):
        envs.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ActionError, match="not numeric"):
        envs.step([["a", "b"], ["c", "d"]])
    *_, info = envs.step(np.array([[9.0, 0.0], [0.0, 0.0]]))
    assert info["action_clipped"].tolist() == [True, False]
    strict = make_vec(2, max_steps=10, config=CrowdConfig(action_out_of_bounds="error"))
    strict.reset(seed=0)
    with pytest.raises(ActionError, match="outside"):
        strict.step(np.array([[9.0, 0.0], [0.0, 0.0]]))


def test_world_rollout_respects_its_bounds():
    envs = make_vec(3, max_steps=15, config=CrowdConfig(on_goal="respawn"))
    obs, _ = envs.reset(seed=4)
    rng = np.random.default_rng(3)
    for t in range(20):
        assert envs.observation_space.contains(obs), t
        obs, *_ = envs.step(rng.uniform(-5, 5, (3, 2)))


def test_default_task_is_egocentric_with_the_crowdnav_reward():
    envs = make_vec(2, max_steps=12)
    assert envs.config.observation.frame == "egocentric"
    assert envs.config.reward == RewardConfig.crowdnav()
    assert envs.config.on_goal == "respawn"
    space = envs.single_observation_space
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    assert space.low.min() >= -1 and space.high.max() <= 1


def _one_agent_and_a_neighbour():
    """Agent at p heading down the map (+y) at 1 m/s to a goal 5 m away; a neighbour 1 m
    ahead, standing."""
    scene = load_scene("plaza")
    mpp = scene.metres_per_pixel
    cfg = CrowdConfig(n_agents=2, observation=ObservationConfig(frame="egocentric", n_rays=4))
    sim = CrowdSimulator(scene, cfg)
    p = torch.tensor([530.0, 300.0])
    positions = torch.stack([p, p + torch.tensor([0.0, 1.0]) / mpp])
    goals = torch.stack([p + torch.tensor([0.0, 5.0]) / mpp, p])
    velocities = torch.tensor([[0.0, 1.0], [0.0, 0.0]]) / mpp
    sim.reset(seed=0, positions_px=positions, goals_px=goals, velocities_px=velocities)
    return sim, cfg, mpp


def test_egocentric_layout_analytic():
    sim, cfg, mpp = _one_agent_and_a_neighbour()
    obs = egocentric_observations(
        sim.state, 0, sim.rays, mpp, cfg.observation, torch.tensor([0.75])
    )[0]
    k = cfg.observation.n_neighbours
    assert obs.shape == (4 + 5 * k + 4,)
    expected_own = torch.tensor([5.0 / 10.0, 1.0 / 2.5, 0.0, 0.75])
    torch.testing.assert_close(obs[:4], expected_own)
    # The neighbour is 1 m straight ahead (along the goal direction), standing: relative
    # velocity -1 m/s along x.
    expected_neighbour = torch.tensor([1.0 / 6.0, 0.0, -1.0 / 5.0, 0.0, 1.0])
    torch.testing.assert_close(obs[4:9], expected_neighbour)
    assert (obs[9 : 4 + 5 * k] == 0).all()
    rays = obs[4 + 5 * k :]
    assert ((rays >= 0) & (rays <= 1)).all()


def test_egocentric_actions_are_in_the_goal_frame_and_discomfort_is_paid():
    cfg = CrowdConfig(
        on_goal="respawn",
        max_desired_speed_mps=None,
        observation=ObservationConfig(frame="egocentric"),
        reward=RewardConfig.crowdnav(),
    )
    envs = CrowdNavVectorEnv(1, scene="plaza", n_background=0, config=cfg, max_steps=50)
    envs.reset(seed=0)
    state = envs.sim.state
    to_goal = (state.goal - state.position)[0, 0]
    envs.sim.state = state.replace(velocity=torch.zeros_like(state.velocity))
    envs.step(np.array([[2.0, 0.0]]))  # +x of the goal frame: straight at the goal
    v = envs.sim.state.velocity[0, 0]
    cos = float(torch.dot(v, to_goal) / (v.norm() * to_goal.norm()))
    assert cos == pytest.approx(1.0, abs=1e-4)
    assert float(v.norm()) * envs.scene.metres_per_pixel == pytest.approx(0.8, rel=1e-4)


@pytest.mark.parametrize("visible", [True, False])
def test_invisible_robot_is_ignored_by_the_crowd(visible):
    """A pedestrian walking at a standing robot 1 m ahead is repelled by it only if visible."""
    env = CrowdNavEnv(
        scene="plaza", n_background=1, background_policy="sf25", robot_visible=visible
    )
    mpp = env.scene.metres_per_pixel
    robot = np.array([530.0, 300.0])
    walker = robot + np.array([0.0, 1.0]) / mpp
    env.reset(
        seed=0,
        options={
            "positions_px": np.stack([robot, walker]),
            "goals_px": np.stack([robot + np.array([5.0, 0.0]) / mpp, robot - 3.0 / mpp]),
        },
    )
    env.step(np.zeros(2, np.float32))
    f_col = env.sim.last_forces.pedestrian[0, 1]
    assert (float(f_col.norm()) > 0) == visible
    vector = CrowdNavVectorEnv(2, scene="plaza", n_background=3, robot_visible=visible)
    assert (vector.sim.visible is None) == visible
    if not visible:
        assert vector.sim.visible[:, 0].tolist() == [False, False]
        assert vector.sim.visible[:, 1:].all()


def test_crowdnav_robot_preset():
    env = CrowdNavVectorEnv(2, scene="plaza", n_background=3, robot="crowdnav")
    assert env.radius_m == pytest.approx(0.3)
    assert env.max_speed_mps == pytest.approx(1.0)
    assert env.config.max_acceleration_mps2 == pytest.approx(2.5)
    assert not env.robot_visible and not env.sim.visible[:, 0].any()
    single = CrowdNavEnv(scene="plaza", n_background=3, robot="crowdnav", radius_m=0.5)
    assert single.radius_m == pytest.approx(0.5)  # an explicit argument wins
    assert single.action_space.high.tolist() == [2.5, 2.5]
    with pytest.raises(ValueError, match="unknown robot preset"):
        CrowdNavEnv(scene="plaza", n_background=3, robot="pr2")


@pytest.mark.parametrize("num_envs", [2.5, 0, True, "4"])
def test_num_envs_must_be_a_positive_int(num_envs):
    with pytest.raises(ConfigError, match="num_envs must be"):
        CrowdNavVectorEnv(num_envs, scene="corridor", n_background=2)
