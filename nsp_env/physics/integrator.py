"""Integrators: (p, v, a, dt) -> (p', v'). Swappable callables."""

from __future__ import annotations

from typing import Protocol

from torch import Tensor

from nsp_env.errors import ConfigError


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


def check_stable_time_step(dt: float, source: object) -> None:
    """Refuse a dt at which semi-implicit Euler of F_goal = (v_des - v) / tau diverges.

    Away from the deadline each step multiplies the velocity error by (1 - dt / tau): stable
    for dt < 2 tau. At the deadline v_des = (p_T - p) / dt (the remaining time is floored at
    dt), the position error joins the loop and the step matrix has the eigenvalue
    (1 - r) - sqrt(r (r - 1)), r = dt / tau, inside the unit circle only for r < 4/3. Checked
    for sources with one known tau (the hand-tuned social force); the NSP networks' tau varies
    per agent (tau >= tau_b, which is 0.4 s = dt for SDD).
    """
    tau = getattr(source, "tau", None)
    if isinstance(tau, (int, float)) and not dt < 4 * tau / 3:
        raise ConfigError(
            f"dt = {dt} s is at least 4/3 tau = {4 * tau / 3:.4g} s: semi-implicit Euler of the "
            "goal force F_goal = (v_des - v) / tau diverges there (positions overflow to inf "
            "near the arrival deadline); use dt < 4/3 tau (the paper: dt = 0.4 s, "
            "tau = 0.5 s) or a larger tau"
        )
