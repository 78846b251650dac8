"""NSP-SFM rolled out over dataset windows: 8 observed frames in, 12 predicted frames out.

The same force functions as the environment (`nsp_env.physics`) act here, so what is trained is
what the environment simulates. The LSTM timeline follows spec 2.1: frames 1..7 warm the LSTMs up
(frame 0 has no velocity), the rollout starts from frame 7, and each later step first feeds the
current predicted state. Neighbours (spec 2.2) are the window's candidate edges of that frame:
ground truth when teacher-forced (training) and at the first step, otherwise the predicted states
of same-window pedestrians plus the ground truth of context agents.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Protocol

import torch
from torch import Tensor

from nsp_env.datasets.windows import WindowBatch
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.physics.candidates import select_candidates
from nsp_env.physics.environment import ObstacleField
from nsp_env.physics.goal import desired_velocity, goal_attraction
from nsp_env.physics.integrator import semi_implicit_euler
from nsp_env.physics.pedestrian import pair_repulsion


@dataclasses.dataclass(frozen=True)
class Forces:
    """Which forces a rollout uses (progressive training switches them on stage by stage)."""

    collision: bool = True
    environment: bool = True


#: ``alpha_fn(step, history [A, 8, 2] absolute px, deterministic prediction [A, 2]) -> [A, 2]``
AlphaFn = Callable[[int, Tensor, Tensor], Tensor]


class WindowTheta(Protocol):
    """Gives theta = {tau, k_nj, k_env} along a window rollout (a parameter source for windows)."""

    k_env: Tensor | float

    def start(self, n_agents: int, like: Tensor, collision: bool) -> None:
        """Begin a rollout of ``n_agents`` agents (zero recurrent state)."""

    def feed(self, position: Tensor, velocity: Tensor) -> None:
        """Feed one frame of every agent's translated state (p~, v)."""

    def tau(self, destination: Tensor) -> Tensor:
        """``[A]`` tau, s, for translated destinations ``[A, 2]``."""

    def k(self, pair_agent: Tensor, neighbour_state: Tensor) -> Tensor:
        """``[P]`` k_nj for real pairs."""


class NetworkTheta:
    """theta from the NSP networks (Goal-Network, Collision-Network, learned k_env)."""

    def __init__(self, model: NSPModel):
        self.model = model
        self.k_env = model.k_env

    def start(self, n_agents: int, like: Tensor, collision: bool) -> None:
        self.goal_state = self.model.goal.encoder.initial_state(n_agents, like)
        self.col_state = (
            self.model.collision.encoder.initial_state(n_agents, like) if collision else None
        )

    def feed(self, position: Tensor, velocity: Tensor) -> None:
        self.goal_state = self.model.goal.encoder(position, velocity, self.goal_state)
        if self.col_state is not None:
            self.col_state = self.model.collision.encoder(position, velocity, self.col_state)

    def tau(self, destination: Tensor) -> Tensor:
        return self.model.goal.tau(self.goal_state, destination)

    def k(self, pair_agent: Tensor, neighbour_state: Tensor) -> Tensor:
        return self.model.collision.k(self.col_state, pair_agent, neighbour_state)


class FixedTheta:
    """Hand-tuned constant theta: the social force baseline (spec 9.5)."""

    def __init__(self, tau: float = 0.5, k_pair: float = 25.0, k_env: float = 65.0):
        self.tau_s, self.k_pair, self.k_env = tau, k_pair, k_env

    def start(self, n_agents: int, like: Tensor, collision: bool) -> None:
        self.like = like

    def feed(self, position: Tensor, velocity: Tensor) -> None:
        pass

    def tau(self, destination: Tensor) -> Tensor:
        return destination.new_full(destination.shape[:1], self.tau_s)

    def k(self, pair_agent: Tensor, neighbour_state: Tensor) -> Tensor:
        return neighbour_state.new_full(pair_agent.shape, self.k_pair)


def scene_repulsion(
    fields: Mapping[int, ObstacleField],
    scene_index: Tensor,
    position: Tensor,
    velocity: Tensor,
    k_env: Tensor,
    r_env: float,
    lambda_weak: float,
) -> Tensor:
    """F_env ``[A, 2]`` for agents spread over several scenes (one field per scene index)."""
    force = torch.zeros_like(position)
    for index in torch.unique(scene_index).tolist():
        rows = (scene_index == index).nonzero(as_tuple=True)[0]
        f = fields[index].repulsion(
            position[rows][None], velocity[rows][None], k_env, r_env, lambda_weak
        )[0]
        force = force.index_put((rows,), f)
    return force


def rollout_windows(
    model: NSPModel | WindowTheta,
    batch: WindowBatch,
    goals: Tensor | None = None,
    forces: Forces = Forces(),
    fields: Mapping[int, ObstacleField] | None = None,
    teacher_forced: bool = False,
    alpha_fn: AlphaFn | None = None,
    config: NSPConfig | None = None,
    one_step: bool = False,
) -> Tensor:
    """Predict frames 8..19 of every window. Returns ``[A, 12, 2]`` absolute positions, px.

    Args:
        model: the networks and k_env (or any `WindowTheta`, e.g. `FixedTheta`).
        batch: the windows (absolute pixels), with candidate neighbour edges.
        goals: ``[A, 2]`` absolute destinations p_T; the ground-truth endpoint when None.
        forces: which of F_col and F_env act (F_goal always does).
        fields: obstacle tables per ``batch.scene_index`` value (needed for F_env).
        teacher_forced: neighbours take their ground-truth states at every step (training).
        alpha_fn: optional stochastic term added to each predicted position (the CVAE).
        config: hyperparameters (r_col, omega, r_env, dt, ...); the model's own by default.
        one_step: every step starts again from the ground-truth state (and feeds it to the
            LSTMs), so each output is a one-step prediction p-bar (CVAE training, spec 4).
    """
    if config is None:
        if not isinstance(model, NSPModel):
            raise ValueError("pass config=NSPConfig(...) with a WindowTheta that is not a model")
        config = model.config
    theta = NetworkTheta(model) if isinstance(model, NSPModel) else model
    cfg = config
    dt = cfg.dt
    obs, total = cfg.obs_len, cfg.obs_len + cfg.pred_len
    positions = batch.positions
    velocities = batch.velocities
    origin = positions[:, 0]
    local = positions - origin[:, None]  # p~ = p - p_0 (spec 1.5)
    goal = (batch.goals_oracle if goals is None else goals) - origin
    n_agents = positions.shape[0]
    use_col = forces.collision and batch.num_edges > 0
    use_env = forces.environment
    if use_env and fields is None:
        raise ValueError("F_env needs the obstacle fields of the batch's scenes (fields=...)")

    theta.start(n_agents, positions, use_col)
    for m in range(1, obs):
        theta.feed(local[:, m], velocities[:, m])
    if use_col:
        edge_frame = batch.neighbour_frame
        edges_at = {
            t: (edge_frame == t).nonzero(as_tuple=True)[0] for t in range(obs - 1, total - 1)
        }

    p, v = local[:, obs - 1], velocities[:, obs - 1]
    history = positions[:, :obs]  # absolute, for the CVAE's 8-frame window
    predicted = []
    for t in range(obs - 1, total - 1):
        if t > obs - 1:
            theta.feed(p, v)
        tau = theta.tau(goal)
        time_left = torch.full_like(tau, (total - 1 - t) * dt)
        accel = goal_attraction(v, desired_velocity(p, goal, time_left, dt), tau)
        absolute = p + origin
        if use_col:
            e = edges_at[t]
            agent = batch.neighbour_agent[e]
            nb_pos, nb_vel = batch.neighbour_positions[e], batch.neighbour_velocities[e]
            if not teacher_forced and t > obs - 1:
                pred = batch.neighbour_is_predicted[e]
                j = batch.neighbour_index[e].clamp_min(0)
                nb_pos = torch.where(pred[:, None], absolute[j], nb_pos)
                nb_vel = torch.where(pred[:, None], v[j], nb_vel)
            offset = absolute[agent] - nb_pos  # r_nj = p_n - p_j
            keep, distance = select_candidates(
                offset.detach(),
                v[agent].detach(),
                agent,
                n_agents,
                cfg.r_col,
                cfg.omega,
                cfg.max_neighbours,
            )
            agent, offset, distance = agent[keep], offset[keep], distance[keep]
            neighbour_state = torch.cat([nb_pos[keep] - origin[agent], nb_vel[keep]], -1)
            k = theta.k(agent, neighbour_state)
            tie = torch.ones_like(k)  # dataset neighbours never coincide with a twin pair
            per_pair = pair_repulsion(offset, distance, k, cfg.r_col, tie)
            accel = accel.index_add(0, agent, per_pair)
        if use_env:
            accel = accel + scene_repulsion(
                fields, batch.scene_index, absolute, v, theta.k_env, cfg.r_env, cfg.lambda_weak
            )
        p_next, v_next = semi_implicit_euler(p, v, accel, dt)
        p_bar = p_next
        if alpha_fn is not None:
            alpha = alpha_fn(t - obs + 1, history, p_next + origin)
            p_new = p_next + alpha
            v_next = (p_new - p) / dt  # spec 3: velocity by finite difference after alpha
            p_next = p_new
        if one_step:
            p_next, v_next = local[:, t + 1], velocities[:, t + 1]
            predicted.append(p_bar + origin)
        else:
            predicted.append(p_next + origin)
        p, v = p_next, v_next
        history = torch.cat([history[:, 1:], (p + origin)[:, None]], 1)
    return torch.stack(predicted, 1)
