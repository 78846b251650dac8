"""`ReplayPolicy`: agents follow recorded trajectories (real pedestrians in a simulated crowd).

Each driven slot has a track ``[T, 2]`` of positions, px, one frame per ``dt``. After its reset at
frame ``start_frame``, step k steers the agent to frame ``start_frame + k + 1`` exactly (the
acceleration that makes the semi-implicit Euler step land on it), so with soft walls and sensed
contacts the agent reproduces the recording; solid walls or resolved contacts may push it off,
and it steers back the next step. After the last frame it stops (``after_end="stop"``: a = -v/dt)
or walks on at constant velocity (``"continue"``). Slots whose track is NaN are not driven.

Recorded pedestrians do not react to simulated ones, but simulated ones see them as ordinary
neighbours (forces, observations, collisions). Typical use, half real and half NSP::

    replay = ReplayPolicy.from_windows(batch.select(rows), n_agents=30, start_frame=7)
    sim = CrowdSimulator(load_scene("sdd/coupa_0"), CrowdConfig(n_agents=30), background_policy=
        MixedPolicy([(replay.driven, replay)], default=NSPPolicy.from_checkpoint("sdd")))
    sim.reset(seed=0)                                 # spawns everyone ...
    sim.reset(seed=0, positions_px=replay.place(sim.state.position),  # ... then puts the
              goals_px=replay.place(sim.state.goal, frame=-1))        # recorded ones on track
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from nsp_env.datasets.windows import WindowBatch
from nsp_env.env.simulator import CrowdSimulator
from nsp_env.errors import ConfigError
from policies.base import reach_acceleration


class ReplayPolicy:
    """Follow recorded tracks.

    Args:
        tracks: ``[N, T, 2]`` (shared by all environments) or ``[B, N, T, 2]`` positions, px;
            NaN rows for slots without a track.
        start_frame: the track frame an agent is at when it is reset.
        after_end: "stop" or "continue" once the track is over.
    """

    def __init__(self, tracks: Tensor | np.ndarray, start_frame: int = 0, after_end: str = "stop"):
        t = torch.as_tensor(np.asarray(tracks), dtype=torch.float32)
        if t.ndim == 3:
            t = t[None]
        if t.ndim != 4 or t.shape[-1] != 2 or t.shape[2] < 1:
            raise ConfigError(f"tracks must be [N, T, 2] or [B, N, T, 2], got {list(t.shape)}")
        if not 0 <= start_frame < t.shape[2]:
            raise ConfigError(f"start_frame={start_frame} outside the {t.shape[2]} track frames")
        if after_end not in ("stop", "continue"):
            raise ConfigError(f"after_end must be 'stop' or 'continue', got {after_end!r}")
        self.tracks = t
        self.start_frame = int(start_frame)
        self.after_end = after_end
        self._reset_step: Tensor | None = None  #: [B, N] simulator step at each slot's reset

    @classmethod
    def from_windows(
        cls,
        batch: WindowBatch,
        n_agents: int | None = None,
        first_slot: int = 0,
        start_frame: int = 0,
        after_end: str = "stop",
    ) -> ReplayPolicy:
        """Replay a dataset batch's agents (``[A, 20, 2]`` px) in slots ``first_slot`` onwards."""
        if batch.units != "px":
            raise ConfigError("replayed windows must be in pixels (the scene's units)")
        a = batch.num_agents
        n = a + first_slot if n_agents is None else int(n_agents)
        if first_slot + a > n:
            raise ConfigError(f"{a} tracks from slot {first_slot} do not fit in {n} slots")
        tracks = torch.full((n, batch.num_frames, 2), float("nan"))
        tracks[first_slot : first_slot + a] = batch.positions
        return cls(tracks, start_frame=start_frame, after_end=after_end)

    @property
    def driven(self) -> Tensor:
        """``[N]`` (or ``[B, N]``) bool: slots that have a track."""
        mask = torch.isfinite(self.tracks).all(-1).all(-1)
        return mask[0] if mask.shape[0] == 1 else mask

    def place(self, values: Tensor, frame: int | None = None) -> Tensor:
        """``values`` ``[B, N, 2]`` (e.g. spawned positions or goals) with the driven slots set to
        their track's frame (``start_frame`` by default; -1 = the last frame, a natural goal)."""
        frame = self.start_frame if frame is None else frame
        b = values.shape[0]
        point = self.tracks[:, :, frame].expand(b, -1, -1).to(values)
        return torch.where(torch.isfinite(point), point, values)

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        shape = (sim.n_envs, sim.n_agents)
        if self.tracks.shape[1] != sim.n_agents or self.tracks.shape[0] not in (1, sim.n_envs):
            raise ConfigError(
                f"tracks are for {list(self.tracks.shape[:2])} (B, N) slots; the simulator has "
                f"{list(shape)}"
            )
        if self._reset_step is None or self._reset_step.shape != shape or sim.step_count == 0:
            self._reset_step = torch.full(shape, sim.step_count, dtype=torch.int64)
        self._reset_step = torch.where(agents.cpu(), sim.step_count, self._reset_step)
        self._tracks = self.tracks.expand(sim.n_envs, -1, -1, -1).to(sim.device)

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        if self._reset_step is None:
            raise RuntimeError("reset the policy (sim.reset or policy.reset) before acting")
        state, dt = sim.state, sim.config.dt
        frames = self._tracks.shape[2]
        nxt = self.start_frame + (sim.step_count - self._reset_step.to(sim.device)) + 1
        index = nxt.clamp(0, frames - 1)
        target = torch.gather(self._tracks, 2, index[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
        on_track = (nxt < frames) & torch.isfinite(target).all(-1)
        follow = reach_acceleration(state.position, state.velocity, target, dt)
        after = -state.velocity / dt if self.after_end == "stop" else torch.zeros_like(follow)
        accel = torch.where(on_track[..., None], follow, after)
        driven = agents & torch.isfinite(self._tracks).all(-1).all(-1)
        return torch.where(driven[..., None], accel, 0.0)
