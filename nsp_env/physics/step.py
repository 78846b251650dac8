"""One NSP-SFM step for every agent of every environment (paper eqs. 3-6, spec 2-3).

a = F_goal + F_col + F_env,    v' = v + dt a,    p' = p + dt v'    (+ alpha, then v' by FD)
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from nsp_env.physics.config import ForceConfig
from nsp_env.physics.environment import ObstacleField
from nsp_env.physics.goal import desired_velocity, goal_attraction
from nsp_env.physics.integrator import Integrator, apply_position_noise, semi_implicit_euler
from nsp_env.physics.neighbours import NeighbourPairs, find_neighbours
from nsp_env.physics.parameters import ForceParameters, ParameterSource
from nsp_env.physics.pedestrian import pedestrian_repulsion
from nsp_env.physics.state import CrowdState


@dataclasses.dataclass(frozen=True)
class Forces:
    """Each agent's three forces (accelerations), ``[B, N, 2]`` px/s^2; zero for dead slots."""

    goal: Tensor
    pedestrian: Tensor
    environment: Tensor

    @property
    def total(self) -> Tensor:
        """F_goal + F_col + F_env, the model's acceleration p-double-dot (paper eq. 4)."""
        return self.goal + self.pedestrian + self.environment


@dataclasses.dataclass(frozen=True)
class StepResult:
    """What one step produced: the new state and, for inspection, what acted on the old one."""

    state: CrowdState
    forces: Forces
    pairs: NeighbourPairs
    parameters: ForceParameters
    acceleration: Tensor  #: ``[B, N, 2]`` px/s^2 actually applied


def compute_forces(
    state: CrowdState,
    field: ObstacleField,
    source: ParameterSource,
    config: ForceConfig,
    visible: Tensor | None = None,
) -> tuple[Forces, NeighbourPairs, ForceParameters]:
    """F_goal, F_col and F_env of the current state, with theta from ``source``.

    ``visible``: optional ``[B, N]`` bool; agents not visible are nobody's neighbour (the crowd
    ignores them: an invisible robot, as in CrowdNav) and have no neighbours themselves.
    """
    pairs = find_neighbours(
        state.position,
        state.velocity,
        state.alive if visible is None else state.alive & visible,
        config.r_col,
        config.omega,
        config.max_neighbours,
    )
    theta = source.parameters(state, pairs)
    v_des = desired_velocity(
        state.position, state.goal, state.time_left, config.dt, config.max_desired_speed
    )
    alive = state.alive.unsqueeze(-1)
    f_goal = goal_attraction(state.velocity, v_des, theta.tau)
    f_col = pedestrian_repulsion(pairs, theta.k_pair, config.r_col, state.n_envs, state.n_agents)
    f_env = field.repulsion(
        state.position,
        state.velocity,
        theta.k_env,
        config.r_env,
        config.lambda_weak,
        config.min_env_distance,
    )
    if bool(state.alive.all()):
        # Common case: nothing to mask (saves three full-size selects per step).
        forces = Forces(goal=f_goal, pedestrian=f_col, environment=f_env)
    else:
        zero = torch.zeros((), dtype=f_goal.dtype, device=f_goal.device)
        forces = Forces(
            goal=torch.where(alive, f_goal, zero),
            pedestrian=torch.where(alive, f_col, zero),
            environment=torch.where(alive, f_env, zero),
        )
    return forces, pairs, theta


def step(
    state: CrowdState,
    field: ObstacleField,
    source: ParameterSource,
    config: ForceConfig,
    *,
    control: Tensor | None = None,
    controlled: Tensor | None = None,
    alpha: Tensor | None = None,
    integrator: Integrator = semi_implicit_euler,
    visible: Tensor | None = None,
) -> StepResult:
    """Advance the crowd by ``config.dt``.

    Args:
        state: the current state.
        field: the scene's obstacle tables (F_env).
        source: gives tau, k_nj and k_env (fixed, or the NSP networks).
        config: hyperparameters (r_col, omega, r_env, lambda_weak, dt).
        control: optional ``[B, N, 2]`` accelerations (px/s^2) that replace the model's forces
            for the agents in ``controlled`` (learned agents).
        controlled: ``[B, N]`` bool, which agents follow ``control``; all of them when None.
        alpha: optional ``[B, N, 2]`` stochastic position term (px), e.g. the CVAE's sample.
        integrator: the update rule (semi-implicit Euler by default).
        visible: optional ``[B, N]`` bool, agents the others see (`compute_forces`).
    """
    # Forces are computed for everyone, controlled or not, so they can be inspected and drawn.
    forces, pairs, theta = compute_forces(state, field, source, config, visible)
    acceleration = forces.total
    if control is not None:
        mask = state.alive if controlled is None else controlled & state.alive
        acceleration = torch.where(mask.unsqueeze(-1), control, acceleration)
    position, velocity = integrator(state.position, state.velocity, acceleration, config.dt)
    if alpha is not None:
        position, velocity = apply_position_noise(state.position, position, alpha, config.dt)
    # Dead slots keep their last state; they neither move nor act on anyone.
    if not bool(state.alive.all()):
        alive = state.alive.unsqueeze(-1)
        position = torch.where(alive, position, state.position)
        velocity = torch.where(alive, velocity, torch.zeros_like(velocity))
    new_state = state.replace(
        position=position, velocity=velocity, time_left=state.time_left - config.dt
    )
    return StepResult(new_state, forces, pairs, theta, acceleration)
