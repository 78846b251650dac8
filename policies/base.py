"""The policy protocol: whatever drives pedestrians, batched over environments and agents.

The protocol (`Policy`: ``reset`` and ``act`` over agent slots) and its optional extras
(`ForceModel`, `SupportsAlpha`, `SupportsWarmStart`) live beside the simulator that consumes them,
in `nsp_env.env.driver`, which states the contract; they are re-exported here.

This module holds the force-model policies (`ForceModelPolicy`, `SocialForcePolicy`),
`ConstantVelocityPolicy`, `MixedPolicy` and the shared helpers; the other policies live in
`policies.nsp`, `policies.orca`, `policies.replay` and `policies.predictor`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from nsp_env.env.driver import ForceModel as ForceModel  # re-exported: the protocols' old home
from nsp_env.env.driver import Policy as Policy
from nsp_env.env.driver import SupportsAlpha, SupportsWarmStart
from nsp_env.env.driver import WarmStartSource as WarmStartSource
from nsp_env.env.simulator import CrowdSimulator, expand_histories
from nsp_env.errors import ConfigError
from nsp_env.models.crowd_model import straight_history
from nsp_env.physics.parameters import SOCIAL_FORCE_PRESETS, FixedParameters, ParameterSource
from nsp_env.physics.step import compute_forces


class ForceModelPolicy:
    """Agents follow NSP-SFM forces whose theta comes from a `ParameterSource`.

    The simulator recognises this policy (``parameter_source``) and uses the source as its crowd
    model directly, so forces are computed once per step. Called directly (or inside a
    `MixedPolicy`), ``act`` computes the forces of the whole crowd, every agent a neighbour; call
    it once per step, since a recurrent source (NSP) advances its LSTMs on every call.
    """

    def __init__(self, parameter_source: ParameterSource):
        self.parameter_source = parameter_source

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        self.parameter_source.reset(sim.state)

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        forces, _, _ = compute_forces(sim.state, sim.field, self.parameter_source, sim.force_config)
        return forces.total


class SocialForcePolicy(ForceModelPolicy):
    """The hand-tuned social force model: tau 0.5 s, k_nj 25 (or 50), k_env 65 (spec 9.5)."""

    def __init__(self, tau: float = 0.5, k_pair: float = 25.0, k_env: float = 65.0):
        super().__init__(FixedParameters(tau=tau, k_pair=k_pair, k_env=k_env))

    @classmethod
    def preset(cls, name: str) -> SocialForcePolicy:
        """``"sf25"`` or ``"sf50"``, the paper's two hand-tuned settings."""
        try:
            p = SOCIAL_FORCE_PRESETS[name]
        except KeyError:
            raise ConfigError(
                f"unknown social force preset {name!r}; choose {', '.join(SOCIAL_FORCE_PRESETS)}"
            ) from None
        return cls(p.tau, p.k_pair, p.k_env)


class ConstantVelocityPolicy:
    """Zero acceleration: every agent keeps its current velocity (the classic CV baseline).

    Whatever changes the velocity outside the policy (solid walls, resolved contacts) is kept,
    so in a closed loop an agent slides along a wall and walks on in the new direction.
    """

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        """Nothing to remember."""

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        return torch.zeros_like(sim.state.velocity)


# -- helpers shared by the policies ----------------------------------------------------------
def reach_acceleration(position: Tensor, velocity: Tensor, target: Tensor, dt: float) -> Tensor:
    """The acceleration that takes semi-implicit Euler from (p, v) to ``target`` in one step.

    v' = v + dt a and p' = p + dt v', so p' = target for a = ((target - p) / dt - v) / dt.
    """
    return ((target - position) / dt - velocity) / dt


def clip_norm(vectors: Tensor, max_norm: float | None) -> Tensor:
    """Scale rows ``[..., 2]`` down to at most ``max_norm`` (no-op for None / inf)."""
    if max_norm is None or not np.isfinite(max_norm):
        return vectors
    norm = torch.linalg.vector_norm(vectors, dim=-1, keepdim=True)
    return vectors * (max_norm / norm.clamp_min(max_norm))


def agent_mask(spec: Any, n_envs: int, n_agents: int, device: torch.device | None = None) -> Tensor:
    """``[B, N]`` bool from a group spec: ``[N]`` / ``[B, N]`` bool, indices, a range or a slice."""
    if isinstance(spec, slice):
        mask = torch.zeros(n_agents, dtype=torch.bool)
        mask[spec] = True
    elif isinstance(spec, Tensor | np.ndarray) and spec.dtype in (torch.bool, np.bool_):
        mask = torch.as_tensor(spec)
    else:
        if isinstance(spec, Tensor | np.ndarray):
            index = torch.as_tensor(spec)
        else:
            index = torch.as_tensor(list(spec) if isinstance(spec, Iterable) else [spec])
        index = index.to(torch.int64).reshape(-1)
        if index.numel() and (index.min() < 0 or index.max() >= n_agents):
            raise ConfigError(f"agent indices must lie in [0, {n_agents}), got {index.tolist()}")
        mask = torch.zeros(n_agents, dtype=torch.bool)
        mask[index] = True
    if mask.shape == (n_agents,):
        mask = mask.expand(n_envs, n_agents)
    if mask.shape != (n_envs, n_agents):
        raise ConfigError(
            f"an agent mask must be [N] = [{n_agents}] or [B, N] = [{n_envs}, {n_agents}], "
            f"got {list(mask.shape)}"
        )
    return mask.to(device).clone()


class HistoryBuffer:
    """The last ``length`` positions of every slot, ``[B, N, length, 2]`` px, kept in step.

    `sync` appends the current positions once per simulator step (by ``sim.step_count``), so it
    may be called any number of times per step. Agents that are reset get the straight-line
    history of `straight_history` at their current velocity, ending at their current position.
    """

    def __init__(self, length: int = 8):
        self.length = int(length)
        self.positions: Tensor | None = None
        self.step = -1

    def reset(self, sim: CrowdSimulator, agents: Tensor) -> None:
        state = sim.state
        fresh = straight_history(state.position, state.velocity, self.length, sim.config.dt)
        compatible = (
            sim.step_count > 0  # at step 0 a new episode starts for every slot
            and self.positions is not None
            and self.positions.shape == fresh.shape
            and 0 <= self.step <= sim.step_count
        )
        if not compatible:
            self.positions, self.step = fresh, sim.step_count
            return
        self.sync(sim)
        self.positions = torch.where(agents[..., None, None], fresh, self.positions)

    def sync(self, sim: CrowdSimulator) -> Tensor:
        """Bring the buffer up to the simulator's current step; returns it."""
        if self.positions is None:
            raise RuntimeError("reset the policy (sim.reset or policy.reset) before acting")
        if self.step != sim.step_count:
            current = sim.state.position.unsqueeze(-2)
            self.positions = torch.cat([self.positions[..., 1:, :], current], -2)
            self.step = sim.step_count
        return self.positions

    def warm_start(self, sim: CrowdSimulator, histories: Tensor) -> None:
        """Replace the buffer with real histories ``[B, N, L >= length, 2]`` ending now."""
        h = expand_histories(histories, sim.n_envs, sim.n_agents)
        if h.shape[-2] < self.length:
            raise ConfigError(f"need at least {self.length} frames per history, got {h.shape[-2]}")
        self.positions = h[..., -self.length :, :].clone()
        self.step = sim.step_count


def reset_from_histories(
    sim: CrowdSimulator,
    histories: Tensor | np.ndarray,
    goals_px: Tensor | np.ndarray | None = None,
    time_left: float | Tensor | None = None,
    seed: int | None = None,
    policies: Sequence[Any] = (),
):
    """Start an episode from real observed frames instead of synthetic warm-ups.

    `CrowdSimulator.reset` with ``histories_px`` (``[B, N, L, 2]`` or ``[N, L, 2]``, px,
    L >= 2): every agent at the last frame of its history with the last finite difference as
    velocity, the crowd model and the background policy warmed up on the frames; plus the
    deadline ``time_left`` (s; e.g. 12 x 0.4 s for an NSP window; default: the distance to the
    goal at that speed) and a warm start of ``policies`` that drive agents outside the
    simulator (those without ``warm_start`` are reset again). Returns the new state.
    """
    h = expand_histories(histories, sim.n_envs, sim.n_agents, sim.device)
    state = sim.reset(seed=seed, goals_px=goals_px, histories_px=h)
    if time_left is not None:
        left = torch.as_tensor(time_left, dtype=state.time_left.dtype, device=sim.device)
        sim.state = state.replace(time_left=left.expand_as(state.time_left).clone())
    for policy in policies:
        if policy is sim.background_policy:
            continue
        if isinstance(policy, SupportsWarmStart):
            policy.warm_start(sim, h)
        else:
            policy.reset(sim, sim.state.alive.clone(), sim.generator)
    return sim.state


class MixedPolicy:
    """Groups of agents driven by different policies, stepping together.

    ``MixedPolicy([(range(0, 50), NSPPolicy(...)), (range(50, 60), ORCAPolicy())])``. A group is
    an ``[N]`` or ``[B, N]`` bool mask, a list / range of slot indices or a slice; groups must not
    overlap. Slots in no group follow ``default`` (zero acceleration, i.e. constant velocity, when
    None). Every member sees the whole crowd: its agents' neighbours include everyone else's.

    Use it as a simulator / env ``background_policy``, or call ``act`` yourself when every agent
    is exposed. Members are asked to ``act`` once per step, in group order, even when none of
    their agents is alive, so recurrent members stay in step; their ``alpha`` terms (if any) are
    combined on their own groups.
    """

    def __init__(self, groups: Sequence[tuple[Any, Any]], default: Any = None):
        if not groups:
            raise ConfigError("MixedPolicy needs at least one (agents, policy) group")
        self.groups = [(spec, policy) for spec, policy in groups]
        self.default = default
        self._masks: list[Tensor] | None = None
        self._shape: tuple[int, int] | None = None

    def _group_masks(self, sim: CrowdSimulator) -> list[Tensor]:
        shape = (sim.n_envs, sim.n_agents)
        if self._masks is None or self._shape != shape:
            masks = [agent_mask(spec, *shape, device=sim.device) for spec, _ in self.groups]
            total = torch.stack(masks).sum(0)
            if bool((total > 1).any()):
                raise ConfigError("MixedPolicy groups overlap: every slot belongs to one group")
            self._rest = total == 0
            self._masks, self._shape = masks, shape
        return self._masks

    @property
    def policies(self) -> list[Any]:
        return [p for _, p in self.groups] + ([self.default] if self.default is not None else [])

    def _members(self, sim: CrowdSimulator) -> list[tuple[Tensor, Any]]:
        masks = self._group_masks(sim)
        members = [(m, p) for m, (_, p) in zip(masks, self.groups, strict=True)]
        if self.default is not None:
            members.append((self._rest, self.default))
        return members

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        for mask, policy in self._members(sim):
            policy.reset(sim, agents & mask, generator)

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        out = torch.zeros_like(sim.state.velocity)
        for mask, policy in self._members(sim):
            actions = policy.act(sim, agents & mask)
            out = torch.where(mask[..., None], actions, out)
        return out

    def alpha(self, sim: CrowdSimulator) -> Tensor | None:
        total = None
        for mask, policy in self._members(sim):
            value = policy.alpha(sim) if isinstance(policy, SupportsAlpha) else None
            if value is not None:
                value = torch.where(mask[..., None], value, 0.0)
                total = value if total is None else total + value
        return total

    def warm_start(self, sim: CrowdSimulator, histories: Tensor) -> None:
        for mask, policy in self._members(sim):
            if isinstance(policy, SupportsWarmStart):
                policy.warm_start(sim, histories)
            else:
                policy.reset(sim, sim.state.alive & mask, sim.generator)
