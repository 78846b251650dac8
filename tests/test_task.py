"""The task layer (nsp_env.task): swept arrival, reward, episode flags; the simulator uses it."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from nsp_env.env import CrowdConfig, CrowdSimulator, RewardConfig
from nsp_env.scenes import load_scene
from nsp_env.task import (
    discomfort_penalty,
    endpoint_arrival,
    episode_end,
    navigation_reward,
    reached_goal,
    swept_arrival,
)
from nsp_env.task.arrival import segment_distance


def test_segment_distance_analytic():
    start = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    end = torch.tensor([[2.0, 0.0], [2.0, 0.0], [2.0, 0.0], [1.0, 1.0]])
    point = torch.tensor([[1.0, 0.5], [3.0, 0.0], [-3.0, 4.0], [4.0, 5.0]])
    # perpendicular foot inside; beyond the end; before the start; a zero-length step
    expected = torch.tensor([0.5, 1.0, 5.0, 5.0])
    torch.testing.assert_close(segment_distance(start, end, point), expected)


def test_segment_distance_matches_dense_sampling():
    g = torch.Generator().manual_seed(0)
    start, end, point = (torch.randn(4, 50, 2, generator=g, dtype=torch.float64) for _ in "abc")
    t = torch.linspace(0, 1, 20001, dtype=torch.float64)
    samples = start[..., None, :] + t[:, None] * (end - start)[..., None, :]
    reference = torch.linalg.vector_norm(samples - point[..., None, :], dim=-1).min(-1).values
    torch.testing.assert_close(segment_distance(start, end, point), reference, atol=1e-6, rtol=0)


def test_a_step_over_the_disc_arrives_only_when_swept():
    # 2.5 m/s x 0.4 s = 1 m step passing 0.4 m off-centre of a 0.6 m disc: both ends outside.
    start, end = torch.tensor([-0.5, 0.4]), torch.tensor([0.5, 0.4])
    goal = torch.zeros(2)
    assert bool(swept_arrival(start, end, goal, 0.6))
    assert not bool(endpoint_arrival(end, goal, 0.6))
    assert not bool(reached_goal(start, end, goal, 0.6, "endpoint"))
    assert not bool(swept_arrival(start, end, goal, 0.39))  # passes at 0.4 m: not within 0.39
    with pytest.raises(ValueError, match="arrival mode"):
        reached_goal(start, end, goal, 0.6, "nearby")


def test_navigation_reward_golden():
    cfg = RewardConfig(progress_per_m=1.0, collision=-0.5, goal=10.0, time_per_step=-0.01)
    progress = torch.tensor([[0.3, -0.2, 1.0]])
    colliding = torch.tensor([[False, True, True]])
    arrived = torch.tensor([[False, False, True]])
    alive = torch.tensor([[True, True, False]])
    reward = navigation_reward(progress, colliding, arrived, alive, cfg)
    torch.testing.assert_close(reward, torch.tensor([[0.29, -0.71, 0.0]]))


def test_episode_end_flags_exclusive():
    arrived = torch.tensor([True, False, False, False])
    colliding = torch.tensor([False, True, False, True])
    steps = torch.tensor([300, 300, 10, 5])
    term, trunc = episode_end(arrived, colliding, steps, 300, terminate_on_collision=True)
    assert term.tolist() == [True, True, False, True]
    assert trunc.tolist() == [False, False, False, False]
    term, trunc = episode_end(arrived, colliding, steps, 300)
    assert term.tolist() == [True, False, False, False]
    assert trunc.tolist() == [False, True, False, False]


def _fly_past(arrival: str) -> bool:
    """One agent, 2.5 m/s along +x, passing 0.4 m beside its goal in the middle of a step."""
    scene = load_scene("plaza")
    mpp = scene.metres_per_pixel
    cfg = CrowdConfig(n_agents=1, arrival=arrival, max_desired_speed_mps=None)
    sim = CrowdSimulator(scene, cfg)
    start = torch.tensor([[530.0, 350.0]])  # open ground
    goal = start + torch.tensor([[0.5, 0.4]]) / mpp  # the step ends 1 m along x
    sim.reset(
        seed=0, positions_px=start, goals_px=goal, velocities_px=torch.tensor([[2.5 / mpp, 0]])
    )
    controlled = torch.ones(1, 1, dtype=torch.bool)
    outcome = sim.step(control=torch.zeros(1, 1, 2), controlled=controlled)
    moved = (sim.state.position - start) * mpp
    torch.testing.assert_close(moved, torch.tensor([[[1.0, 0.0]]]))
    return bool(outcome.arrived[0, 0])


def test_simulator_arrival_is_swept_by_default():
    assert CrowdConfig().arrival == "swept"
    assert _fly_past("swept")
    assert not _fly_past("endpoint")
    with pytest.raises(ValueError, match="arrival must be"):
        CrowdConfig(arrival="maybe")


def test_reset_envs_restarts_only_the_masked_environments():
    scene = load_scene("plaza")
    sim = CrowdSimulator(scene, CrowdConfig(n_agents=6, on_goal="respawn"), n_envs=3)
    sim.reset(seed=1)
    for _ in range(3):
        sim.step()
    before = sim.state.clone()
    mask = torch.tensor([False, True, False])
    g = [torch.Generator().manual_seed(s) for s in (10, 11, 12)]
    after = sim.reset_envs(mask, g)
    for name in ("position", "velocity", "goal", "time_left", "alive"):
        kept_before = getattr(before, name)[~mask]
        torch.testing.assert_close(getattr(after, name)[~mask], kept_before)
    assert not torch.equal(after.position[1], before.position[1])
    # Environment 1's episode depends on its own generator only: another simulator in another
    # state, reset with the same seed for environment 1, starts it identically.
    other = CrowdSimulator(scene, CrowdConfig(n_agents=6, on_goal="respawn"), n_envs=3)
    other.reset(seed=99)
    g2 = [torch.Generator().manual_seed(s) for s in (0, 11, 0)]
    again = other.reset_envs(mask, g2)
    for name in ("position", "velocity", "goal", "time_left"):
        torch.testing.assert_close(getattr(again, name)[1], getattr(after, name)[1])
    with pytest.raises(ValueError, match="env_mask"):
        sim.reset_envs(torch.tensor([True, False]))
    sim.step()  # the simulator steps on after a partial reset
    assert dataclasses.is_dataclass(sim.state)


def test_discomfort_penalty_crowdnav_values():
    cfg = RewardConfig.crowdnav()
    gap = torch.tensor([0.1, 0.25, 0.0, -0.05])
    colliding = torch.tensor([False, False, False, True])
    got = discomfort_penalty(gap, colliding, cfg, dt=0.4)
    # 0.5 (d - 0.2) per second, x 0.4 s; nothing beyond 0.2 m; a contact pays the collision
    # penalty instead.
    torch.testing.assert_close(got, torch.tensor([-0.02, 0.0, -0.04, 0.0]))
    assert discomfort_penalty(gap, colliding, RewardConfig(), 0.4).abs().sum() == 0
