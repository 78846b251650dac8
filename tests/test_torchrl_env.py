"""CrowdNavTorchRLEnv: the batched CrowdNav vector env as a TorchRL EnvBase of batch size [B]."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("torchrl", reason="extra 'torchrl' not installed")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from nsp_env.env import CrowdNavVectorEnv  # noqa: E402
from nsp_env.env.torchrl_env import CrowdNavTorchRLEnv  # noqa: E402

SMALL = {"scene": "corridor", "n_background": 6, "background_policy": "sf25", "max_steps": 8}


def test_check_env_specs_batch_of_three():
    env = CrowdNavTorchRLEnv(CrowdNavVectorEnv(3, **SMALL))
    assert env.batch_size == torch.Size([3])
    check_env_specs(env, seed=0)


def test_rollout_transitions_are_the_vector_envs():
    env = CrowdNavTorchRLEnv(CrowdNavVectorEnv(2, **SMALL))
    env.set_seed(3)
    policy_actions = torch.as_tensor(np.random.default_rng(0).uniform(-5, 5, (20, 2, 2)))
    step = iter(policy_actions.to(torch.float32))

    def policy(td):
        td["action"] = next(step)
        return td

    rollout = env.rollout(20, policy, break_when_any_done=False)
    assert rollout.batch_size == torch.Size([2, 20])
    reference = CrowdNavVectorEnv(2, **SMALL)
    obs, _ = reference.reset(seed=3)
    torch.testing.assert_close(rollout["observation"][:, 0], torch.as_tensor(obs))
    ends = 0
    for t, action in enumerate(policy_actions.numpy().astype(np.float32)):
        obs, reward, terminated, truncated, info = reference.step(action)
        done = terminated | truncated
        last = obs.copy()
        for i in np.flatnonzero(done):
            last[i] = info["final_obs"][i]
            ends += 1
        nxt = rollout["next"][:, t]
        torch.testing.assert_close(nxt["observation"], torch.as_tensor(last))
        torch.testing.assert_close(nxt["reward"][:, 0], torch.as_tensor(reward))
        assert nxt["done"][:, 0].tolist() == done.tolist()
        if t + 1 < 20:  # the next transition starts from the restarted episode
            torch.testing.assert_close(rollout["observation"][:, t + 1], torch.as_tensor(obs))
    assert ends >= 4  # truncation every 8 steps in both environments
