"""Integrators: (p, v, a, dt) -> (p', v'). Swappable callables."""

from __future__ import annotations

from typing import Protocol

from torch import Tensor


class Integrator(Protocol):
    """Advances positions and velocities by one step under an acceleration."""

    def __call__(
        self, position: Tensor, velocity: Tensor, acceleration: Tensor, dt: float
    ) -> tuple[Tensor, Tensor]: ...


def semi_implicit_euler(
    position: Tensor, velocity: Tensor, acceleration: Tensor, dt: float
) -> tuple[Tensor, Tensor]:
    """v' = v + dt a, then p' = p + dt v' (paper 3.2, spec 3): stable for stiff repulsion."""
    velocity = velocity + dt * acceleration
    return position + dt * velocity, velocity


def apply_position_noise(
    position_before: Tensor, position_after: Tensor, alpha: Tensor, dt: float
) -> tuple[Tensor, Tensor]:
    """Add the CVAE's stochastic term alpha (px) to the new positions (spec 3-4).

    As in the NSP code, the velocity is then recomputed by finite difference,
    v' = (p' + alpha - p) / dt, so alpha acts on dp/dt only (paper eq. 3).
    """
    position = position_after + alpha
    return position, (position - position_before) / dt
