"""What drives pedestrians: the `Policy` protocol the simulator consumes, and its optional extras.

A policy is reset for a set of agent slots and then, every step, returns accelerations for all
slots at once (``[B, N, 2]`` px/s^2; rows outside its slots are ignored). A reset at step 0 (from
``sim.reset``) starts a new episode and clears the policy's memory of every slot; a reset later in
an episode restarts only the given slots (agents that appear), the others keep their memory. It
reads the simulator (state, scene, configuration) but never mutates it; per-agent memory
(recurrent state, histories) is kept in tensors indexed by slot, so it follows agents as they
appear and leave. All randomness comes from the generator handed to ``reset`` (the environment's
own).

A policy may have any of three extras, each a small protocol checked with ``isinstance``:

* `ForceModel` (``parameter_source``): its forces are NSP-SFM's with theta from a
  `ParameterSource`; as a background policy the source becomes the simulator's crowd model and the
  forces are computed once per step (`policies.ForceModelPolicy`).
* `SupportsAlpha` (``alpha(sim) -> [B, N, 2] | None``): a stochastic position term (px) the
  simulator adds to the policy's agents after integration (NSP's CVAE).
* `SupportsWarmStart` (``warm_start(sim, histories [B, N, L, 2])``): start per-agent memory from
  real observed frames instead of the synthetic straight-line history used at ``reset``.

A crowd model (a `ParameterSource`) may itself be `WarmStartSource`. The implementations live in
the top-level ``policies`` package, which builds on this module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import torch
from torch import Tensor

from nsp_env.physics.parameters import ParameterSource
from nsp_env.physics.state import CrowdState

if TYPE_CHECKING:  # annotations only: the simulator imports this module
    from nsp_env.env.simulator import CrowdSimulator


@runtime_checkable
class Policy(Protocol):
    """Batched driver of pedestrians."""

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        """(Re)start the slots in ``agents`` (``[B, N]`` bool) of ``sim``'s current state."""
        ...

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        """``[B, N, 2]`` accelerations, px/s^2, for the slots in ``agents``."""
        ...


@runtime_checkable
class ForceModel(Protocol):
    """A policy whose forces are NSP-SFM's with theta from ``parameter_source``."""

    parameter_source: ParameterSource


@runtime_checkable
class SupportsAlpha(Protocol):
    """A policy with a stochastic position term added after integration."""

    def alpha(self, sim: CrowdSimulator) -> Tensor | None:
        """``[B, N, 2]`` px for the policy's agents, or None for none this step."""
        ...


@runtime_checkable
class SupportsWarmStart(Protocol):
    """A policy whose per-agent memory can start from real observed positions."""

    def warm_start(self, sim: CrowdSimulator, histories: Tensor) -> None:
        """Replace the memory of every slot with ``histories`` ``[B, N, L, 2]`` px ending now."""
        ...


@runtime_checkable
class WarmStartSource(Protocol):
    """A crowd model (`ParameterSource`) whose recurrent state can start from observed frames."""

    def warm_start(self, histories: Tensor, state: CrowdState) -> None:
        """Start from ``histories`` ``[B * N, L, 2]`` px ending at ``state``."""
        ...


def force_model_source(policy: object) -> ParameterSource | None:
    """The parameter source of a `ForceModel` policy, else None."""
    return policy.parameter_source if isinstance(policy, ForceModel) else None
