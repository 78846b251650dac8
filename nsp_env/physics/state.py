"""The crowd's physical state, batched over environments and agents."""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor


@dataclasses.dataclass(frozen=True)
class CrowdState:
    """State q = (p, v) of every agent plus what goal attraction needs (spec 1.1, 2.1).

    B is the number of environments, N the number of agent slots per environment. Slots whose
    ``alive`` flag is False are ignored by every force and are not moved.

    Attributes:
        position: ``[B, N, 2]`` p, px (x = column, y = row).
        velocity: ``[B, N, 2]`` v = dp/dt, px/s.
        goal: ``[B, N, 2]`` p_T, the destination, px.
        time_left: ``[B, N]`` (T - t) * dt, seconds until the arrival deadline (may go negative).
        alive: ``[B, N]`` bool, the slot holds an agent that is in the scene.
    """

    position: Tensor
    velocity: Tensor
    goal: Tensor
    time_left: Tensor
    alive: Tensor

    def __post_init__(self) -> None:
        b, n, two = self.position.shape
        if two != 2:
            raise ValueError(f"position must be [B, N, 2], got {list(self.position.shape)}")
        for name, shape in (
            ("velocity", (b, n, 2)),
            ("goal", (b, n, 2)),
            ("time_left", (b, n)),
            ("alive", (b, n)),
        ):
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"{name} must have shape {list(shape)}, got {list(got)}")
        if self.alive.dtype != torch.bool:
            raise ValueError(f"alive must be a bool tensor, got {self.alive.dtype}")

    @property
    def n_envs(self) -> int:
        """B."""
        return int(self.position.shape[0])

    @property
    def n_agents(self) -> int:
        """N, agent slots per environment."""
        return int(self.position.shape[1])

    def replace(self, **changes: Tensor) -> CrowdState:
        """A copy with some fields replaced."""
        return dataclasses.replace(self, **changes)

    def clone(self) -> CrowdState:
        """A deep copy (tensors cloned)."""
        return CrowdState(*(t.clone() for t in dataclasses.astuple(self)))
