"""Parameter sources: where tau, k_nj and k_env come from each step.

The physics core asks a `ParameterSource` for the interpretable parameters theta = {tau, k_nj,
k_env} of the current state. `FixedParameters` is the hand-tuned social force model (paper
section 9.5: tau 0.5 s, k_nj 25 or 50, k_env 65); the NSP networks implement the same protocol,
so both run through one code path.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from nsp_env.physics.neighbours import NeighbourPairs
from nsp_env.physics.state import CrowdState


@dataclasses.dataclass(frozen=True)
class ForceParameters:
    """theta for one step.

    Attributes:
        tau: ``[B, N]`` relaxation time tau, s.
        k_pair: ``[P]`` repulsion strength k_nj for each packed neighbour pair, px/s^2.
        k_env: scalar or ``[B, N]`` environment strength k_env, px^2/s^2.
    """

    tau: Tensor
    k_pair: Tensor
    k_env: Tensor


@runtime_checkable
class ParameterSource(Protocol):
    """Anything that maps the crowd state (and its neighbour pairs) to `ForceParameters`.

    Stateful sources (recurrent networks) are told about episode starts through ``reset``.
    """

    def reset(self, state: CrowdState, env_mask: Tensor | None = None) -> None:
        """Start new episodes for the environments in ``env_mask`` (all when None)."""
        ...

    def parameters(self, state: CrowdState, pairs: NeighbourPairs) -> ForceParameters:
        """theta for the current step."""
        ...


@dataclasses.dataclass(frozen=True)
class FixedParameters:
    """Constant theta: the social force model with hand-tuned parameters.

    Attributes:
        tau: relaxation time, s.
        k_pair: inter-agent repulsion strength k_nj, px/s^2.
        k_env: environment repulsion strength, px^2/s^2.
    """

    tau: float = 0.5
    k_pair: float = 25.0
    k_env: float = 65.0

    def reset(self, state: CrowdState, env_mask: Tensor | None = None) -> None:
        """Nothing to reset: the parameters do not depend on history."""

    def parameters(self, state: CrowdState, pairs: NeighbourPairs) -> ForceParameters:
        """The same theta for every agent and pair."""
        dtype, device = state.position.dtype, state.position.device
        return ForceParameters(
            tau=torch.full(state.alive.shape, self.tau, dtype=dtype, device=device),
            k_pair=torch.full((len(pairs),), self.k_pair, dtype=dtype, device=device),
            k_env=torch.tensor(self.k_env, dtype=dtype, device=device),
        )


#: The paper's hand-tuned social force baselines (spec 9.5).
SOCIAL_FORCE_PRESETS: dict[str, FixedParameters] = {
    "sf25": FixedParameters(tau=0.5, k_pair=25.0, k_env=65.0),
    "sf50": FixedParameters(tau=0.5, k_pair=50.0, k_env=65.0),
}
