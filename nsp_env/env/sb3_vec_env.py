"""`CrowdNavSB3VecEnv`: `CrowdNavVectorEnv` as a Stable-Baselines3 ``VecEnv`` (extra ``rl``).

SB3 steps B environments through ``step_async`` / ``step_wait`` and expects them to reset
themselves when an episode ends, with the last observation in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` set on a time
limit: exactly the vector env's SAME_STEP autoreset, so this adapter only re-labels.

    from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv
    venv = CrowdNavSB3VecEnv(CrowdNavVectorEnv(64, scene="corridor", n_background=20))
    model = stable_baselines3.PPO("MlpPolicy", venv)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from nsp_env.env.vector_env import CrowdNavVectorEnv

#: per-environment info entries copied into SB3's list of dicts
INFO_KEYS = ("collision", "collision_count", "min_distance", "arrived", "elapsed")


class CrowdNavSB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over one `CrowdNavVectorEnv` (all B environments in one tensor step).

    ``seed(s)`` takes effect at the next ``reset()`` (SB3's convention): environment i gets
    s + i. ``get_attr`` / ``env_method`` reach the vector env's attributes (one value per
    environment, the same object for all: there is one simulator).
    """

    def __init__(self, envs: CrowdNavVectorEnv):
        self.envs = envs
        super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)
        self._actions: np.ndarray | None = None
        self._pending_seed: int | None = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next ``reset()``: s + i for environment i."""
        seeds = super().seed(seed)
        self._pending_seed = int(seeds[0])
        return seeds

    def reset(self) -> np.ndarray:
        obs, _ = self.envs.reset(seed=self._pending_seed)
        self._pending_seed = None
        self._reset_seeds()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        if self._actions is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        obs, reward, terminated, truncated, info = self.envs.step(self._actions)
        self._actions = None
        done = terminated | truncated
        infos: list[dict[str, Any]] = [
            {key: info[key][i].item() for key in INFO_KEYS} for i in range(self.num_envs)
        ]
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i])
            infos[i]["is_success"] = bool(info["is_success"][i])
        return obs, reward, done, infos

    def close(self) -> None:
        self.envs.close()

    def render(self, mode: str | None = None) -> np.ndarray | None:
        return self.envs.render()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.envs.render()] + [None] * (self.num_envs - 1)

    def _indices(self, indices: None | int | Iterable[int]) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: None | int | Iterable[int] = None) -> list[Any]:
        value = getattr(self.envs, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: None | int | Iterable[int] = None
    ) -> None:
        setattr(self.envs, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: None | int | Iterable[int] = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        result = getattr(self.envs, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type, indices: None | int | Iterable[int] = None
    ) -> list[bool]:
        return [False for _ in self._indices(indices)]
