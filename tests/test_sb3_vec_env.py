"""CrowdNavSB3VecEnv: the batched CrowdNav vector env as a Stable-Baselines3 VecEnv."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="extra 'rl' (stable-baselines3) not installed")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor  # noqa: E402

from nsp_env.env import CrowdNavVectorEnv  # noqa: E402
from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv  # noqa: E402

SMALL = {"scene": "corridor", "n_background": 6, "background_policy": "sf25", "max_steps": 10}


def test_terminal_observations_and_time_limits_as_sb3_expects():
    venv = CrowdNavSB3VecEnv(CrowdNavVectorEnv(3, **SMALL))
    venv.seed(5)
    obs = venv.reset()
    assert obs.shape == (3, venv.observation_space.shape[0])
    reference = CrowdNavVectorEnv(3, **SMALL)
    np.testing.assert_array_equal(reference.reset(seed=5)[0], obs)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(12):
        actions = rng.uniform(-5, 5, (3, 2)).astype(np.float32)
        venv.step_async(actions)
        obs, reward, done, infos = venv.step_wait()
        ref_obs, ref_reward, ref_te, ref_tr, ref_info = reference.step(actions)
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(reward, ref_reward)
        assert len(infos) == 3
        for i in np.flatnonzero(done):
            ends += 1
            np.testing.assert_array_equal(
                infos[i]["terminal_observation"], ref_info["final_obs"][i]
            )
            assert infos[i]["TimeLimit.truncated"] == bool(ref_tr[i])
        assert all("terminal_observation" not in infos[i] for i in np.flatnonzero(~done))
    assert ends >= 3  # every environment is truncated at 10 steps
    assert venv.get_attr("num_envs") == [3, 3, 3]
    assert venv.env_is_wrapped(VecMonitor) == [False] * 3


def test_ppo_learns_through_vec_check_nan_and_monitor():
    venv = VecCheckNan(VecMonitor(CrowdNavSB3VecEnv(CrowdNavVectorEnv(4, **SMALL))), True, True)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    assert model.num_timesteps >= 128
    assert len(model.ep_info_buffer) > 0  # VecMonitor saw whole episodes (truncated at 10)
