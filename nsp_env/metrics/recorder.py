"""`EpisodeRecorder`: what the navigation metrics need, accumulated from simulator steps.

The env calls ``start`` after reset, ``record`` after every step and ``finish`` at the episode's
end, and gets the metrics of `nsp_env.metrics.episode.navigation_metrics` as plain floats (put in
``info["episode_metrics"]`` by CrowdNav-v0). It copies one [B, N] slice of the state per step
and keeps all B environments of the simulator batched.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from nsp_env.metrics.episode import MetricOptions, NavigationEpisodes, navigation_metrics
from nsp_env.physics.walls import WallConstraint


class EpisodeRecorder:
    """Records the trajectory of the agent in ``slot`` and of everyone else, in metres.

    Args:
        slot: the controlled agent's index in the simulator.
        options: metric thresholds (`MetricOptions`).
    """

    def __init__(self, slot: int = 0, options: MetricOptions | None = None):
        self.slot = int(slot)
        self.options = options or MetricOptions()
        self._walls: tuple[object, WallConstraint] | None = None  # (scene, its distance field)
        self._frames: list[tuple[Tensor, Tensor, Tensor, Tensor, Tensor]] = []
        self._sim = None

    def _obstacle_distance_px(self, sim, position: Tensor) -> Tensor:
        """Centre-to-obstacle distance, px (the simulator's signed distance field; built once
        per scene here when its walls are off)."""
        walls = sim.walls
        if walls is None:
            if self._walls is None or self._walls[0] is not sim.scene:
                self._walls = (sim.scene, WallConstraint(sim.scene.obstacle_mask, sim.device))
            walls = self._walls[1]
        return walls.lookup(position)[0]

    def _frame(self, sim, contact: Tensor) -> None:
        s = sim.state
        mpp = sim.metres_per_pixel
        obstacle = self._obstacle_distance_px(sim, s.position[:, self.slot]) * mpp
        self._frames.append(
            (
                s.position.detach().to(torch.float64) * mpp,
                s.velocity.detach().to(torch.float64) * mpp,
                s.alive.clone(),
                contact.clone(),
                obstacle.to(torch.float64),
            )
        )

    def start(self, sim) -> None:
        """Begin B episodes at the simulator's current (reset) state."""
        s = sim.state
        self._sim = sim
        self._frames = []
        self._goal = s.goal[:, self.slot].detach().to(torch.float64) * sim.metres_per_pixel
        self._running = torch.ones(sim.n_envs, dtype=torch.bool)
        self._valid: list[Tensor] = [self._running.clone()]
        self._frame(sim, torch.zeros(sim.n_envs, dtype=torch.bool))

    def record(self, sim, colliding: Tensor, done: Tensor | None = None) -> None:
        """Add the state after a step.

        Args:
            sim: the simulator, after its step.
            colliding: ``[B, N]`` bool, the step's contacts (``StepOutcome.colliding``).
            done: ``[B]`` bool, episodes that ended with this step (later frames are not theirs).
        """
        if self._sim is None:
            raise RuntimeError("EpisodeRecorder.record() before start(); call start(sim) first")
        self._frame(sim, colliding[:, self.slot])
        self._valid.append(self._running.clone())
        if done is not None:
            self._running &= ~done.to(torch.bool).cpu()

    def episodes(self, success: Tensor, truncated: Tensor) -> NavigationEpisodes:
        """The recorded frames as `NavigationEpisodes` (``success``, ``truncated``: ``[B]``)."""
        if self._sim is None:
            raise RuntimeError("EpisodeRecorder has no episode; call start(sim) first")
        sim, i = self._sim, self.slot
        position, velocity, alive, contact, obstacle = (
            torch.stack(parts, 1) for parts in zip(*self._frames, strict=True)
        )  # [B, T, N, ...]
        others = torch.ones(sim.n_agents, dtype=torch.bool)
        others[i] = False
        radii = sim.radii_px.detach().to(torch.float64).cpu() * sim.metres_per_pixel  # [B, N]
        return NavigationEpisodes(
            position=position[:, :, i],
            velocity=velocity[:, :, i],
            valid=torch.stack(self._valid, 1),
            goal=self._goal,
            human_position=position[:, :, others],
            human_velocity=velocity[:, :, others],
            human_present=alive[:, :, others],
            human_contact=contact,
            obstacle_distance=obstacle,
            radius=radii[:, i],
            contact_distance=radii[:, i, None] + radii[:, others],
            success=torch.as_tensor(success, dtype=torch.bool).reshape(-1),
            truncated=torch.as_tensor(truncated, dtype=torch.bool).reshape(-1),
            dt=float(sim.config.dt),
            goal_radius=float(sim.config.goal_radius_m),
        )

    def finish(self, success: Tensor, truncated: Tensor) -> list[dict[str, float]]:
        """One ``{metric: float}`` per environment (NaN: undefined, inf: unbounded)."""
        values = navigation_metrics(self.episodes(success, truncated), self.options)
        rows = [dict.fromkeys(values, math.nan) for _ in range(self._sim.n_envs)]
        for name, v in values.items():
            for b, x in enumerate(v.tolist()):
                rows[b][name] = float(x)
        return rows
