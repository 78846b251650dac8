"""The policy protocol: whatever drives pedestrians, batched over environments and agents.

A policy is reset for a set of agent slots and then, every step, returns accelerations for all
slots at once (``[B, N, 2]`` px/s^2; rows outside its slots are ignored). It reads the simulator
(state, scene, configuration) but never mutates it; per-agent memory (recurrent state, histories)
is kept in tensors indexed by slot, so it follows agents as they appear and leave. All randomness
comes from the generator handed to ``reset`` (the environment's own).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from nsp_env.env.simulator import CrowdSimulator
from nsp_env.physics.parameters import SOCIAL_FORCE_PRESETS, FixedParameters, ParameterSource
from nsp_env.physics.step import compute_forces


@runtime_checkable
class Policy(Protocol):
    """Batched driver of pedestrians."""

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        """(Re)start the slots in ``agents`` (``[B, N]`` bool) of ``sim``'s current state."""
        ...

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        """``[B, N, 2]`` accelerations, px/s^2, for the slots in ``agents``."""
        ...


class ForceModelPolicy:
    """Agents follow NSP-SFM forces whose theta comes from a `ParameterSource`.

    The simulator recognises this policy (``parameter_source``) and uses the source as its crowd
    model directly, so forces are computed once per step.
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
        p = SOCIAL_FORCE_PRESETS[name]
        return cls(p.tau, p.k_pair, p.k_env)
