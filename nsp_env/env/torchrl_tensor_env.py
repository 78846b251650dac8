"""`CrowdTensorTorchRLEnv`: `CrowdTensorEnv` as a multi-agent TorchRL ``EnvBase`` (extra
``torchrl``).

Its job: give TorchRL's multi-agent recipes (MAPPO / IPPO: ``MultiAgentMLP``, ``ClipPPOLoss``
with ``("agents", ...)`` keys, GAE, a ``Collector``) the B crowds x k learned agents of
`CrowdTensorEnv` as one env of batch size [B] with one group, ``"agents"``, of k agents.

Keys (shapes with the batch [B] first)
    ``("agents", "observation")`` ``[B, k, D]`` float32 in [-1, 1] (egocentric task);
    ``("agents", "action")`` ``[B, k, 2]`` m/s^2 in the goal frame; ``("agents", "reward")``,
    ``("agents", "done" | "terminated" | "truncated")`` ``[B, k, 1]``; ``("agents",
    "collision")`` and ``("agents", "is_success")`` ``[B, k, 1]`` bool (in contact after the
    step; the step reached the goal); root ``done`` / ``terminated`` / ``truncated`` ``[B, 1]``
    (the crowd hit ``max_steps``).
Continuing slots
    An agent that arrives is ``terminated`` (its sub-episode's return ends there, GAE does not
    bootstrap across it) but keeps its slot and walks on to a new goal, so the group always has
    k live agents and no padding or mask enters the loss. TorchRL answers any done flag with a
    masked ``reset``; `CrowdTensorEnv` has already started the new sub-episodes (and restarted
    truncated crowds) inside the step, so the step returns the *finished* sub-episodes' last
    observations as ``("next", "agents", "observation")`` and the masked reset returns the
    observations of the state the step left, kept from the step. Nothing is simulated twice.

    from torchrl.envs.utils import check_env_specs
    env = CrowdTensorTorchRLEnv(CrowdTensorEnv(32, 4, scene="plaza", n_background=20))
    check_env_specs(env)
    rollout = env.rollout(100, break_when_any_done=False)   # [32, 100], agents [.., 4, ...]
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from nsp_env.env.tensor_env import CrowdTensorEnv

GROUP = "agents"


class CrowdTensorTorchRLEnv(EnvBase):
    """A multi-agent TorchRL env over one `CrowdTensorEnv` (module docstring: keys, resets)."""

    def __init__(self, envs: CrowdTensorEnv):
        b, k, d = envs.num_envs, envs.n_learned, envs.observation_size
        super().__init__(batch_size=torch.Size([b]), device=envs.device)
        self.envs = envs
        self.n_agents = k
        a = envs.config.max_acceleration_mps2

        def flag(*shape: int) -> Categorical:
            return Categorical(2, shape=shape, dtype=torch.bool)

        # Egocentric observations lie in [-1, 1] (distances and presence in [0, 1]).
        obs = Bounded(-1.0, 1.0, shape=(b, k, d), dtype=torch.float32)
        self.observation_spec = Composite(
            {
                GROUP: Composite(
                    observation=obs,
                    collision=flag(b, k, 1),
                    is_success=flag(b, k, 1),
                    shape=(b, k),
                )
            },
            shape=(b,),
        )
        self.action_spec = Composite(
            {GROUP: Composite(action=Bounded(-a, a, shape=(b, k, 2)), shape=(b, k))},
            shape=(b,),
        )
        self.reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(b, k, 1)), shape=(b, k))}, shape=(b,)
        )
        self.done_spec = Composite(
            {
                "done": flag(b, 1),
                "terminated": flag(b, 1),
                "truncated": flag(b, 1),
                GROUP: Composite(
                    done=flag(b, k, 1),
                    terminated=flag(b, k, 1),
                    truncated=flag(b, k, 1),
                    shape=(b, k),
                ),
            },
            shape=(b,),
        )
        self._seed: int | None = None
        self._next_obs: torch.Tensor | None = None  # observations of the state a step left

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the next full reset: crowd b gets seed + b."""
        self._seed = seed

    def _td(self, entries: dict, agents: dict) -> TensorDict:
        b, k = self.envs.num_envs, self.n_agents
        group = TensorDict(agents, batch_size=(b, k), device=self.device)
        return TensorDict({**entries, GROUP: group}, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        b, k = self.envs.num_envs, self.n_agents
        if tensordict is None or self._next_obs is None:  # a full reset (a rollout's first)
            obs, _ = self.envs.reset(seed=self._seed)
            self._seed = None
        else:  # after a done flag: the step already started the new (sub-)episodes
            obs = self._next_obs
        self._next_obs = None
        false = torch.zeros(b, 1, dtype=torch.bool, device=self.device)
        agent_false = torch.zeros(b, k, 1, dtype=torch.bool, device=self.device)
        return self._td(
            {"done": false, "terminated": false.clone(), "truncated": false.clone()},
            {
                "observation": obs.to(self.device),
                "collision": agent_false.clone(),
                "is_success": agent_false.clone(),
                "done": agent_false.clone(),
                "terminated": agent_false.clone(),
                "truncated": agent_false.clone(),
            },
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action")).detach()
        obs, reward, terminated, truncated, info = self.envs.step(action)
        self._next_obs = obs
        finished = info["_final"]
        # A finished sub-episode's transition ends at its last observation (the reached goal).
        observed = torch.where(finished[..., None], info["final_obs"], obs)
        crowd_truncated = truncated.any(-1, keepdim=True)
        return self._td(
            {
                "done": crowd_truncated,
                "terminated": torch.zeros_like(crowd_truncated),
                "truncated": crowd_truncated.clone(),
            },
            {
                "observation": observed,
                "reward": reward[..., None],
                "done": finished[..., None],
                "terminated": terminated[..., None],
                "truncated": truncated[..., None],
                "collision": info["collision"][..., None],
                "is_success": info["arrived"][..., None],
            },
        )
