"""A crowd started from dataset-like windows heads to goals drawn by a goal sampler."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env.env import CrowdConfig
from nsp_env.env.parallel_env import CrowdEnv
from nsp_env.goals import EndpointCVAE, GoalSampler
from nsp_env.goals.sampler import start_from_windows
from nsp_env.routes import RouteConfig
from nsp_env.scenes import load_scene


def test_env_starts_from_windows_with_sampled_goals() -> None:
    scene = load_scene("plaza")
    torch.manual_seed(0)
    sampler = GoalSampler(EndpointCVAE(), [scene])
    free = np.argwhere(~scene.obstacle_mask)[::997][:6]  # (row, col) of a few free pixels
    last = torch.tensor(free[:, ::-1].copy(), dtype=torch.float32)  # (x, y)
    history = last[:, None] - torch.tensor([6.0, 0.0]) * torch.arange(7, -1, -1)[None, :, None]
    scene_index = torch.zeros(len(last), dtype=torch.int64)
    options = start_from_windows(sampler, history, scene_index, torch.Generator().manual_seed(3))
    again = start_from_windows(sampler, history, scene_index, torch.Generator().manual_seed(3))
    assert torch.equal(options["goals_px"], again["goals_px"])
    # The paper's goals, taken as given (routes would move unreachable ones and set the
    # deadline from the route's length).
    config = CrowdConfig(n_agents=len(last), routes=RouteConfig(mode="straight"))
    env = CrowdEnv("plaza", config=config, crowd_model="sf25")
    obs, _ = env.reset(seed=0, options=options)
    assert len(obs) == len(last)
    state = env.sim.state
    assert torch.allclose(state.goal[0], options["goals_px"])
    assert torch.equal(options["histories_px"], history)
    assert torch.allclose(state.position[0], history[:, -1])
    # The observed velocity (6 px per 0.4 s frame along +x), and a deadline at that speed.
    torch.testing.assert_close(state.velocity[0], torch.tensor([[15.0, 0.0]]).expand(6, 2))
    distance = torch.linalg.vector_norm(options["goals_px"] - history[:, -1], dim=-1)
    slack = env.sim.config.spawn.deadline_slack
    torch.testing.assert_close(state.time_left[0], (slack * distance / 15.0).clamp_min(0.4))


def test_env_nsp_crowd_warms_up_on_the_observed_frames() -> None:
    """``histories_px``: the env's NSP crowd keeps the given frames as its LSTM history (the
    warm-up and the receding window use them), and refuses fewer frames than NSP observes."""
    env = CrowdEnv("plaza", n_agents=4, crowd_model="nsp")
    turn = torch.tensor([[0.0, 0.0], [1.0, 0.5], [2.0, 1.5], [3.0, 3.0]])
    steps = torch.tensor([8.0, 0.0]) + turn[:, None] * torch.linspace(-1, 1, 8)[None, :, None]
    history = torch.tensor([900.0, 700.0]) + steps.cumsum(1)
    env.reset(seed=0, options={"histories_px": history})
    crowd = env.sim.crowd_model
    torch.testing.assert_close(crowd._history, history)
    torch.testing.assert_close(env.sim.state.position[0], history[:, -1])
    h, _ = crowd.goal_state
    straight = CrowdEnv("plaza", n_agents=4, crowd_model="nsp")
    straight.reset(
        seed=0,
        options={"positions_px": history[:, -1], "velocities_px": env.sim.state.velocity[0]},
    )
    assert not torch.allclose(h, straight.sim.crowd_model.goal_state[0])
    with pytest.raises(ValueError, match="NSP warms its LSTMs up on 8 observed frames"):
        env.reset(seed=0, options={"histories_px": history[:, -3:]})
