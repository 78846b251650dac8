"""Run a `CrowdSimulator` for a number of steps and keep what experiments need."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from nsp_env.env.simulator import CrowdSimulator
from nsp_env.metrics import collision_rate, window_collision_pairs


@dataclasses.dataclass(frozen=True)
class Rollout:
    """Trajectories of one batched run.

    Attributes:
        positions: ``[T + 1, B, N, 2]`` px, frame 0 is the start.
        alive: ``[T + 1, B, N]`` bool.
        arrived_step: ``[B, N]`` int64, step at which each agent reached its goal (-1: never).
        pair_counts: ``[B]`` distinct colliding pairs over the whole run (pymunk ledger).
        dt: time step, s.
        frames: rendered RGB frames of environment 0 (empty unless asked for).
        stuck_events: ``[B]`` stuck-pedestrian detections over the run (`nsp_env.routes`).
    """

    positions: Tensor
    alive: Tensor
    arrived_step: Tensor
    pair_counts: Tensor
    dt: float
    frames: list[np.ndarray]
    stuck_events: Tensor | None = None

    @property
    def n_agents(self) -> int:
        return int(self.positions.shape[2])

    def episode_collision_rate(self) -> Tensor:
        """``[B]`` R_col over the whole run: pairs that ever touched / (N (N - 1) / 2)."""
        return collision_rate(self.pair_counts, self.n_agents)

    def window_collision_rates(self, threshold_px: float, window: int = 12) -> Tensor:
        """``[B, W]`` R_col per consecutive window of ``window`` frames (paper: 12 = 4.8 s),
        counting the agents present in each window."""
        t = self.positions.shape[0]
        rates = []
        for start in range(1, t - window + 1, window):
            sl = slice(start, start + window)
            per_env = []
            for b in range(self.positions.shape[1]):
                alive = self.alive[sl, b]
                m = window_collision_pairs(self.positions[sl, b], alive, threshold_px).sum()
                per_env.append(collision_rate(m, alive.any(0).sum()))
            rates.append(torch.stack(per_env))
        if not rates:
            return torch.zeros(self.positions.shape[1], 0, dtype=torch.float64)
        return torch.stack(rates, 1)

    def goal_success(self) -> Tensor:
        """``[B]`` fraction of agents that reached their goal."""
        return (self.arrived_step >= 0).to(torch.float64).mean(-1)

    def time_to_goal(self) -> Tensor:
        """``[B]`` mean time to goal of the agents that arrived, s (nan if none)."""
        arrived = self.arrived_step >= 0
        steps = torch.where(arrived, self.arrived_step, 0).to(torch.float64)
        count = arrived.sum(-1)
        return torch.where(count > 0, steps.sum(-1) * self.dt / count.clamp_min(1), float("nan"))


def run_rollout(
    sim: CrowdSimulator,
    steps: int,
    seed: int | None = None,
    render: Callable[[CrowdSimulator], np.ndarray] | None = None,
    progress: bool = False,
    alpha: Callable[[CrowdSimulator], Tensor | None] | None = None,
    reset_options: Mapping[str, Any] | None = None,
) -> Rollout:
    """Reset ``sim`` with ``seed`` (and ``reset_options``, the keyword arguments of
    `CrowdSimulator.reset`, e.g. ``histories_px``) and step it ``steps`` times under its crowd
    model.

    ``render`` (optional) turns the simulator into a frame after the reset and every step.
    """
    state = sim.reset(seed=seed, **dict(reset_options or {}))
    positions, alive = [state.position.clone()], [state.alive.clone()]
    arrived_step = torch.full(state.alive.shape, -1, dtype=torch.int64)
    frames = [render(sim)] if render else []
    for t in tqdm(range(steps), desc="simulating", unit="step", disable=not progress):
        outcome = sim.step(alpha=alpha(sim) if alpha else None)
        arrived_step = torch.where(outcome.arrived & (arrived_step < 0), t + 1, arrived_step)
        positions.append(sim.state.position.clone())
        alive.append(sim.state.alive.clone())
        if render:
            frames.append(render(sim))
        if not bool(sim.state.alive.any()):
            break
    return Rollout(
        positions=torch.stack(positions),
        alive=torch.stack(alive),
        arrived_step=arrived_step,
        pair_counts=sim.ledger.pair_counts.clone(),
        dt=sim.config.dt,
        frames=frames,
        stuck_events=sim.stuck_total.clone(),
    )
