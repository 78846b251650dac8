"""`CrowdTensorEnv`: B crowds x k learned agents as tensors, a fixed pool of slots.

Multi-agent RL code with a fixed agent count (TorchRL's multi-agent PPO, MAPPO-style code)
wants every slot filled every step. Here slots 0..k-1 of each of the B crowds are learned, the
rest are the background crowd, and the task is *continuing*: a learned agent that reaches its
goal gets a new one and walks on (its slot's ``terminated`` flag marks the end of that
sub-episode for the return), so no slot is ever empty and no zero "black death" steps enter
the batch. At ``max_steps`` the whole crowd is truncated and restarts in the same step.

    env = CrowdTensorEnv(num_envs=32, n_learned=4, scene="plaza", n_background=20)
    obs, info = env.reset(seed=0)                       # [32, 4, D] float32
    obs, reward, terminated, truncated, info = env.step(torch.zeros(32, 4, 2))

Observations are the CrowdNav vector env's for every learned slot (egocentric goal frame in
[-1, 1] by default, actions in the same frame), built batched over B x k by viewing each
learned slot as slot 0 of a permuted copy of its crowd. The PettingZoo `CrowdEnv` keeps its own
semantics (agents leave on arrival by default).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from nsp_env.env.checks import check_count
from nsp_env.env.config import CrowdConfig
from nsp_env.env.crowdnav import crowdnav_setup
from nsp_env.env.observation import controlled_observations, distances_from, from_frame
from nsp_env.env.parallel_env import ActionError
from nsp_env.env.simulator import limit_speed
from nsp_env.env.vector_env import _seeds, default_vector_config
from nsp_env.errors import ConfigError
from nsp_env.physics.state import CrowdState
from nsp_env.scenes import Scene
from nsp_env.task import discomfort_penalty, truncated_at


def view_order(k: int, n: int, device: torch.device | str = "cpu") -> Tensor:
    """``[k, N]`` slot order of the views: row i is [i, 0, 1, ..., i - 1, i + 1, ..., N - 1]."""
    learned = torch.arange(k, device=device)[:, None]
    rest = torch.arange(n, device=device)[None, :].expand(k, n)
    return torch.cat([learned, rest[rest != learned].reshape(k, n - 1)], 1)


def learned_views(state: CrowdState, k: int) -> CrowdState:
    """``B k`` environments: view (b, i) is crowd b with learned slot i moved to slot 0 (the
    others keep their order), so single-slot builders observe all B x k learned agents at once."""
    b, n = state.n_envs, state.n_agents
    order = view_order(k, n, state.position.device)

    def view(t: Tensor) -> Tensor:
        return t[:, order].reshape(b * k, n, *t.shape[2:])

    fields = (state.position, state.velocity, state.goal, state.time_left, state.alive)
    return CrowdState(*(view(t) for t in fields))


class CrowdTensorEnv:
    """B crowds x k learned agents, stepped and observed as tensors (module docstring).

    Args:
        num_envs: B.
        n_learned: k learned slots per crowd (slots 0..k-1).
        n_background: background pedestrians per crowd (N = k + n_background).
        config: default `default_vector_config` (egocentric, `RewardConfig.crowdnav`,
            ``on_goal="respawn"``, which the continuing task needs).
        Others: as `CrowdNavVectorEnv` (scene, background_policy, max_steps, max_speed_mps,
            max_acceleration_mps2, data_root, device).
    """

    def __init__(
        self,
        num_envs: int = 8,
        n_learned: int = 4,
        scene: str | Scene = "plaza",
        n_background: int = 20,
        background_policy: Any = None,
        config: CrowdConfig | None = None,
        max_steps: int | None = None,
        max_speed_mps: float | None = None,
        max_acceleration_mps2: float | None = None,
        data_root: str | None = None,
        device: str | torch.device = "cpu",
    ):
        num_envs, n_learned = check_count(num_envs, "num_envs"), check_count(n_learned, "n_learned")
        config = default_vector_config() if config is None else config
        if config.on_goal != "respawn":
            raise ConfigError(
                "CrowdTensorEnv is continuing (an arrived learned agent gets a new goal); use "
                "CrowdConfig(on_goal='respawn'), or the PettingZoo CrowdEnv for agents that leave"
            )
        setup = crowdnav_setup(
            scene,
            n_background=int(n_learned) + int(n_background) - 1,
            background_policy=background_policy,
            config=config,
            max_steps=max_steps,
            max_speed_mps=max_speed_mps,
            max_acceleration_mps2=max_acceleration_mps2,
            data_root=data_root,
        )
        self.scene, self.config = setup.scene, setup.config
        self.max_speed_mps = setup.max_speed_mps
        self.num_envs, self.n_learned = int(num_envs), int(n_learned)
        self.sim = setup.simulator(self.num_envs, device)
        self.device = self.sim.device
        b, n, k = self.num_envs, self.config.n_agents, self.n_learned
        self._learned = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self._learned[:, :k] = True
        self._generators = [torch.Generator(self.device) for _ in range(b)]
        self._steps = torch.zeros(b, dtype=torch.int64, device=self.device)
        self._started = False

    @property
    def observation_size(self) -> int:
        """D, the length of one learned agent's observation."""
        from nsp_env.env.observation import observation_size

        return observation_size(self.config.observation)

    # -- helpers ---------------------------------------------------------------------------
    def _observe(self, state: CrowdState) -> tuple[Tensor, Tensor]:
        """``[B, k, D]`` observations and ``[B k, N]`` distances (px) of the learned agents."""
        b, k = self.num_envs, self.n_learned
        views = learned_views(state, k)
        d = distances_from(views, 0)
        left = (1.0 - self._steps.to(torch.float32) / self.config.max_steps).repeat_interleave(k)
        obs = controlled_observations(
            views, 0, self.sim.rays, self.scene.metres_per_pixel, self.config.observation, left, d
        )
        return obs.reshape(b, k, -1), d

    def _frames(self, state: CrowdState) -> Tensor:
        """``[B, k, 2]`` goal-frame x axes of the learned agents."""
        to_goal = state.goal[:, : self.n_learned] - state.position[:, : self.n_learned]
        length = torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True)
        x_axis = torch.zeros_like(to_goal)
        x_axis[..., 0] = 1.0
        return torch.where(length > 0, to_goal / length.clamp_min(1e-12), x_axis)

    def _actions(self, actions: Any) -> Tensor:
        b, k = self.num_envs, self.n_learned
        value = torch.as_tensor(actions, dtype=torch.float32, device=self.device)
        if value.shape != (b, k, 2):
            raise ActionError(
                f"actions have shape {list(value.shape)}; expected [B, k, 2] = [{b}, {k}, 2] "
                "(one acceleration in m/s^2 per learned agent)"
            )
        if not bool(torch.isfinite(value).all()):
            raise ActionError("NaN or infinite actions; actions must be finite")
        a_max = self.config.max_acceleration_mps2
        if self.config.action_out_of_bounds == "error" and bool((value.abs() > a_max).any()):
            raise ActionError(f"actions outside [-{a_max}, {a_max}] m/s^2")
        return value.clamp(-a_max, a_max)

    # -- API -------------------------------------------------------------------------------
    def reset(self, seed: int | list[int] | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """Start all B crowds: crowd b's starts from seed + b (as `CrowdNavVectorEnv`)."""
        seeds = _seeds(seed, self.num_envs)
        for generator, s in zip(self._generators, seeds, strict=True):
            generator.manual_seed(s)
        self.sim.reset(seed=seeds[0])
        self.sim.reset_envs(torch.ones(self.num_envs, dtype=torch.bool), self._generators)
        self._steps.zero_()
        self._started = True
        obs, _ = self._observe(self.sim.state)
        return obs, {}

    def step(self, actions: Any) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Tensor]]:
        """One step of all crowds. Returns ``[B, k, D]`` observations, ``[B, k]`` rewards,
        terminated (arrived: the sub-episode ends, the slot walks on to a new goal) and
        truncated (the crowd hit ``max_steps`` and restarts), and an info dict of tensors
        (``final_obs`` ``[B, k, D]`` where ``_final`` ``[B, k]`` is set)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        b, k, mpp = self.num_envs, self.n_learned, self.scene.metres_per_pixel
        value = self._actions(actions)
        if self.config.observation.frame == "egocentric":
            frames = self._frames(self.sim.state).reshape(b * k, 2)
            value = from_frame(value.reshape(b * k, 2), frames).reshape(b, k, 2)
        control = torch.zeros(b, self.config.n_agents, 2, device=self.device)
        control[:, :k] = value / mpp
        if self.max_speed_mps is not None:
            control, _ = limit_speed(
                self.sim.state.velocity, control, self.config.dt, self.max_speed_mps / mpp,
                self._learned,
            )  # fmt: skip
        before = self.sim.state
        outcome = self.sim.step(control=control, controlled=self._learned)
        self._steps += 1
        arrived = outcome.arrived[:, :k]
        collision = outcome.colliding[:, :k]
        truncated = truncated_at(self._steps, self.config.max_steps)[:, None].expand(b, k)
        # The finished sub-episodes' last observations: the reached goals, not the new ones.
        s = self.sim.state
        goal = s.goal.clone()
        goal[:, :k] = torch.where(arrived[..., None], before.goal[:, :k], goal[:, :k])
        final_obs, d = self._observe(s.replace(goal=goal))
        radii = self.sim.radii_px[:, view_order(k, self.config.n_agents, self.device)]
        gap_px = d - radii[..., :1].reshape(b * k, 1) - radii.reshape(b * k, -1)
        gap_m = gap_px.min(-1).values.reshape(b, k) * mpp
        reward = outcome.reward[:, :k] + discomfort_penalty(
            gap_m, collision, self.config.reward, self.config.dt
        )
        done_env = truncated[:, 0]
        if bool(done_env.any()):
            self.sim.reset_envs(done_env, self._generators)
            self._steps[done_env] = 0
        obs = final_obs
        if bool(arrived.any()) or bool(done_env.any()):
            obs, _ = self._observe(self.sim.state)
        info = {
            "collision": collision,
            "arrived": arrived,
            "min_distance": (d.min(-1).values * mpp).reshape(b, k),
            "final_obs": final_obs,
            "_final": arrived | truncated,
        }
        return obs, reward, arrived, truncated & ~arrived, info
