"""CrowdTensorEnv: B crowds x k learned agents as tensors, continuing (no empty slots)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env.env import CrowdConfig, CrowdNavVectorEnv
from nsp_env.env.observation import agent_observations
from nsp_env.env.tensor_env import CrowdTensorEnv, learned_views

SMALL = {"scene": "plaza", "n_background": 6, "background_policy": "sf25"}


def test_one_learned_agent_is_the_vector_env():
    tensor = CrowdTensorEnv(3, 1, **SMALL, max_steps=30)
    vector = CrowdNavVectorEnv(3, **SMALL, max_steps=30)
    obs_t, _ = tensor.reset(seed=5)
    obs_v, _ = vector.reset(seed=5)
    torch.testing.assert_close(obs_t[:, 0], torch.as_tensor(obs_v))
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = rng.uniform(-5, 5, (3, 2)).astype(np.float32)
        obs_t, r_t, te_t, tr_t, _ = tensor.step(torch.as_tensor(action)[:, None])
        obs_v, r_v, te_v, tr_v, _ = vector.step(action)
        torch.testing.assert_close(r_t[:, 0], torch.as_tensor(r_v), atol=1e-5, rtol=1e-5)
        if (te_v | tr_v).any():
            break
        torch.testing.assert_close(obs_t[:, 0], torch.as_tensor(obs_v), atol=1e-5, rtol=1e-5)


def test_views_observe_every_learned_slot():
    cfg = CrowdConfig(on_goal="respawn")  # world axes: compare with the single-slot builder
    env = CrowdTensorEnv(2, 3, **SMALL, config=cfg)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (2, 3, env.observation_size)
    state, mpp = env.sim.state, env.scene.metres_per_pixel
    for i in range(3):
        ref = agent_observations(state, i, env.sim.rays, mpp, cfg.observation)
        torch.testing.assert_close(obs[:, i], ref)
    views = learned_views(state, 3)
    assert views.n_envs == 6
    torch.testing.assert_close(views.position[4, 0], state.position[1, 1])


def test_continuing_slots_never_empty_and_bounded():
    env = CrowdTensorEnv(2, 4, scene="plaza", n_background=4, background_policy="sf25",
                         max_steps=400)  # fmt: skip
    obs, _ = env.reset(seed=0)
    arrivals = 0
    for _ in range(120):
        goals = env.sim.state.goal[:, :4].clone()
        # Goal frame: +x is towards the goal; relax to 1.5 m/s along it.
        v_x = obs[..., 1] * env.config.observation.velocity_scale_mps
        action = torch.stack([(1.5 - v_x) / 0.5, torch.zeros_like(v_x)], -1).clamp(-5, 5)
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs.shape == (2, 4, env.observation_size) and reward.shape == (2, 4)
        assert ((obs >= -1) & (obs <= 1)).all()
        assert env.sim.state.alive.all()  # no slot leaves: no black-death padding
        if terminated.any():
            arrivals += int(terminated.sum())
            new_goals = env.sim.state.goal[:, :4]
            assert not torch.equal(new_goals[terminated], goals[terminated])
            assert (reward[terminated] > 0.5).all()  # the success bonus (+1)
            assert info["_final"][terminated].all()
    assert arrivals >= 2
    with pytest.raises(ValueError, match="continuing"):
        CrowdTensorEnv(1, 1, **SMALL, config=CrowdConfig(on_goal="leave"))
