"""`CrowdNavTorchRLEnv`: `CrowdNavVectorEnv` as a TorchRL ``EnvBase`` of batch size [B]
(extra ``torchrl``).

TorchRL resets finished environments itself: after a step whose ``done`` is set it calls
``reset`` with a ``"_reset"`` mask. The vector env has already started those environments'
next episodes in that step (SAME_STEP autoreset), so here the step returns the *ended*
episode's last observation (``info["final_obs"]``) as ``("next", "observation")``, and the
masked reset returns the new episode's first observation, kept from the step. Nothing is
simulated twice, and a rollout's transitions are exactly the vector env's.

    from torchrl.envs.utils import check_env_specs
    env = CrowdNavTorchRLEnv(CrowdNavVectorEnv(64, scene="corridor", n_background=20))
    check_env_specs(env)
    rollout = env.rollout(100, break_when_any_done=False)   # [64, 100] transitions
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from nsp_env.env.vector_env import CrowdNavVectorEnv


class CrowdNavTorchRLEnv(EnvBase):
    """A batched TorchRL env over one `CrowdNavVectorEnv` (module docstring: the resets).

    Keys: ``observation`` ``[B, D]`` float32, ``action`` ``[B, 2]`` (m/s^2, in the
    observation's frame), ``reward`` ``[B, 1]``, ``done`` / ``terminated`` / ``truncated``
    ``[B, 1]`` bool; ``is_success`` (the episode ended at the goal) and ``collision`` (in
    contact after the step) ``[B, 1]`` bool, False after a reset.
    """

    def __init__(self, envs: CrowdNavVectorEnv):
        b = envs.num_envs
        super().__init__(batch_size=torch.Size([b]), device=envs.device)
        self.envs = envs
        space, action = envs.single_observation_space, envs.single_action_space
        low = torch.as_tensor(space.low).expand(b, -1)
        high = torch.as_tensor(space.high).expand(b, -1)
        flag = Categorical(2, shape=(b, 1), dtype=torch.bool)
        self.observation_spec = Composite(
            observation=Bounded(low, high, shape=(b, space.shape[0]), dtype=torch.float32),
            is_success=flag.clone(),
            collision=flag.clone(),
            shape=(b,),
        )
        self.action_spec = Bounded(
            torch.as_tensor(action.low).expand(b, -1),
            torch.as_tensor(action.high).expand(b, -1),
            shape=(b, 2),
            dtype=torch.float32,
        )
        self.reward_spec = Unbounded(shape=(b, 1), dtype=torch.float32)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(b,)
        )
        self._seed: int | None = None
        self._next_obs: np.ndarray | None = None  # first observations of restarted episodes

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the next full reset: environment b gets seed + b."""
        self._seed = seed

    def _flags(self, value: np.ndarray | None = None) -> torch.Tensor:
        b = self.envs.num_envs
        if value is None:
            return torch.zeros(b, 1, dtype=torch.bool, device=self.device)
        return torch.as_tensor(value, device=self.device).reshape(b, 1)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or self._next_obs is None:  # a full reset (a rollout's first)
            obs, _ = self.envs.reset(seed=self._seed)
            self._seed = None
        else:  # after done: the step already started these episodes (all of them, even)
            obs = self._next_obs
        self._next_obs = None
        false = self._flags()
        return TensorDict(
            {
                "observation": torch.as_tensor(obs, device=self.device),
                "is_success": false.clone(),
                "collision": false.clone(),
                "done": false,
                "terminated": false.clone(),
                "truncated": false.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy()
        obs, reward, terminated, truncated, info = self.envs.step(action)
        done = terminated | truncated
        self._next_obs = obs.copy()
        observed = obs.copy()
        for i in np.flatnonzero(done):  # the ended episode's last observation
            observed[i] = info["final_obs"][i]
        return TensorDict(
            {
                "observation": torch.as_tensor(observed, device=self.device),
                "reward": torch.as_tensor(reward, device=self.device).reshape(-1, 1),
                "done": self._flags(done),
                "terminated": self._flags(terminated),
                "truncated": self._flags(truncated),
                "is_success": self._flags(info["is_success"] & done),
                "collision": self._flags(info["collision"]),
            },
            batch_size=self.batch_size,
            device=self.device,
        )
