"""Crossing crowds built from real tracks: the signal that teaches the Collision-Network to avoid.

With ground-truth goals and arrival times, the SDD windows reward no repulsion at all: stage 2 of
the paper's objective drives k_nj and k_env to 0 (docs/nsp.md, `nsp_env.experiments.k_probe`),
and the resulting crowd walks through itself at the densities the environment is used for. The
data cannot say what a pedestrian does on a collision course, because such courses are rare in
it. This module makes them common without inventing motion:

* a **crossing window** takes M real 20-frame training tracks (moving pedestrians), rotates each
  by a random angle about its position at a common meeting frame t*, and moves that position
  to within ``jitter_px`` of one meeting point. Left to goal attraction alone, the M
  pedestrians arrive at the same place at the same time;
* their goals and arrival times stay those of the real tracks (rotated), and every other
  pedestrian of the window is a *predicted* neighbour at every frame, so a rollout responds to
  the others' predicted states (the test-time neighbour rule of spec 2.2);
* `overlap_loss` penalises predicted discs that overlap, relu(2r - d)^2, with no target
  trajectory: the windows only say "do not walk into each other", and l_traj on the real
  windows keeps the model faithful to the data elsewhere.

F_env is off in these windows (they lie in free space).
"""

from __future__ import annotations

import math

import torch

from nsp_env.datasets.windows import OBS_LEN, PEDESTRIAN, WindowBatch, finite_difference_velocity
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import Forces, rollout_windows
from nsp_env.training.data import scene_distances

#: Forces in a crossing window: free space, so no F_env.
CROSSING_FORCES = Forces(collision=True, environment=False)

#: Seed of the fixed validation crossing windows.
VALIDATION_SEED = 7919

#: Meeting frames t* (inclusive range) of a crossing window: inside the 12 predicted frames,
#: late enough that the networks see the approach.
MEET_FRAMES = (10, 16)


def moving_agents(batch: WindowBatch, min_speed: float) -> torch.Tensor:
    """Rows of ``batch`` whose mean speed over the window is at least ``min_speed`` (units/s)."""
    steps = torch.linalg.vector_norm(torch.diff(batch.positions, dim=1), dim=-1)
    return (steps.mean(1) / batch.dt >= min_speed).nonzero(as_tuple=True)[0]


def crossing_windows(
    source: WindowBatch,
    n_windows: int,
    agents_per_window: int,
    generator: torch.Generator,
    jitter: float,
    min_speed: float,
) -> WindowBatch:
    """``n_windows`` crossing windows of ``agents_per_window`` rotated real tracks each.

    Args:
        source: real training windows (absolute, ``source.units``).
        n_windows, agents_per_window: W and M; the batch holds W * M agents.
        generator: draws the tracks, angles, meeting frames and offsets (deterministic).
        jitter: the tracks pass within this distance of the meeting point at t*, units.
        min_speed: only tracks at least this fast (mean, units/s) are used.
    """
    w, m = int(n_windows), int(agents_per_window)
    if m < 2:
        raise ValueError(f"a crossing window needs at least 2 agents, got {m}")
    pool = moving_agents(source, min_speed)
    if pool.numel() < m:
        raise ValueError(
            f"only {pool.numel()} tracks move at >= {min_speed} {source.units}/s; need {m}"
        )
    pick = pool[torch.randint(pool.numel(), (w, m), generator=generator)]  # [W, M]
    track = source.positions[pick]  # [W, M, T, 2]
    t = track.shape[2]
    meet = torch.randint(MEET_FRAMES[0], MEET_FRAMES[1] + 1, (w,), generator=generator)
    anchor = track[torch.arange(w)[:, None], torch.arange(m)[None], meet[:, None]]  # [W, M, 2]
    angle = torch.rand(w, m, generator=generator) * (2 * math.pi)
    cos, sin = angle.cos(), angle.sin()
    rotation = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)
    relative = track - anchor[:, :, None]
    rotated = torch.einsum("wmij,wmtj->wmti", rotation, relative)
    radius = jitter * torch.rand(w, m, generator=generator).sqrt()
    phase = torch.rand(w, m, generator=generator) * (2 * math.pi)
    offset = torch.stack([radius * phase.cos(), radius * phase.sin()], -1)
    positions = (rotated + offset[:, :, None]).reshape(w * m, t, 2)

    # Every other agent of the window is a predicted neighbour at every frame, edges ordered by
    # (agent, frame) as WindowBatch expects.
    others = torch.tensor([[j for j in range(m) if j != i] for i in range(m)])  # [M, M-1]
    agent = torch.arange(w * m)
    window = agent // m
    neighbour = (window[:, None] * m + others[agent % m])[:, None, :].expand(-1, t, -1)
    frame = torch.arange(t)[None, :, None].expand(w * m, -1, m - 1)
    edge_agent = agent[:, None, None].expand(-1, t, m - 1).reshape(-1)
    edge_frame, edge_index = frame.reshape(-1), neighbour.reshape(-1)
    velocities = finite_difference_velocity(positions, source.dt)
    return WindowBatch(
        positions=positions,
        valid=torch.ones(w * m, t, dtype=torch.bool),
        units=source.units,
        scene_names=source.scene_names,
        scene_index=source.scene_index[pick].reshape(-1),
        window_id=window,
        start_frame=torch.full((w * m,), -1, dtype=torch.int64),
        track_id=source.track_id[pick].reshape(-1),
        has_neighbours=torch.ones(w * m, dtype=torch.bool),
        neighbour_positions=positions[edge_index, edge_frame],
        neighbour_velocities=velocities[edge_index, edge_frame],
        neighbour_agent=edge_agent,
        neighbour_frame=edge_frame,
        neighbour_is_predicted=torch.ones_like(edge_agent, dtype=torch.bool),
        neighbour_index=edge_index,
        neighbour_class=torch.full_like(edge_agent, PEDESTRIAN),
        frame_step=source.frame_step,
        dt=source.dt,
    )


def _predicted_pairs(
    pred: torch.Tensor,
    batch: WindowBatch,
    collision_distance: torch.Tensor,
    obs_len: int,
    one_side: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(agent, other, predicted frame index, 2r) of every predicted-neighbour edge inside the
    predicted frames; ``one_side`` keeps each unordered pair once (agent < other). A pair's 2r
    is the mean of its two agents' values."""
    frame = batch.neighbour_frame
    keep = (frame >= obs_len) & (frame < obs_len + pred.shape[1]) & batch.neighbour_is_predicted
    if one_side:
        keep &= batch.neighbour_agent < batch.neighbour_index
    e = keep.nonzero(as_tuple=True)[0]
    agent, other = batch.neighbour_agent[e], batch.neighbour_index[e]
    per_agent = collision_distance[batch.scene_index]
    return agent, other, frame[e] - obs_len, 0.5 * (per_agent[agent] + per_agent[other])


def overlap_depths(
    pred: torch.Tensor, batch: WindowBatch, collision_distance: torch.Tensor, obs_len: int = OBS_LEN
) -> torch.Tensor:
    """relu(2r - d) per (agent, predicted frame, predicted neighbour) edge, units.

    ``pred`` ``[A, F, 2]`` holds the predicted frames obs_len.. of ``batch``;
    ``collision_distance`` 2r per ``batch.scene_names`` entry (a pair uses the mean of its two
    agents' values). Each unordered pair appears twice, once from each side.
    """
    agent, other, frame, threshold = _predicted_pairs(pred, batch, collision_distance, obs_len)
    # +1e-6 units^2 keeps the gradient of the distance finite for coincident points.
    d = ((pred[agent, frame] - pred[other, frame]).square().sum(-1) + 1e-6).sqrt()
    return torch.relu(threshold - d)


def overlap_loss(
    pred: torch.Tensor, batch: WindowBatch, collision_distance: torch.Tensor, obs_len: int = OBS_LEN
) -> torch.Tensor:
    """l_overlap, units^2: summed relu(2r - d)^2 of the predicted pairs over the number of
    predicted coordinates (the normalisation of l_traj, so the two add up in the same units)."""
    return overlap_depths(pred, batch, collision_distance, obs_len).square().sum() / pred.numel()


def pair_collision_rate(
    pred: torch.Tensor, batch: WindowBatch, collision_distance: torch.Tensor, obs_len: int = OBS_LEN
) -> float:
    """Fraction of same-window pairs whose discs overlap in some predicted frame (R_col of the
    crossing windows)."""
    agent, other, frame, threshold = _predicted_pairs(
        pred, batch, collision_distance, obs_len, one_side=True
    )
    if agent.numel() == 0:
        return 0.0
    hit = torch.linalg.vector_norm(pred[agent, frame] - pred[other, frame], dim=-1) < threshold
    _, pair = torch.unique(agent * batch.num_agents + other, return_inverse=True)
    any_hit = torch.zeros(int(pair.max()) + 1).scatter_reduce_(0, pair, hit.float(), "amax")
    return float(any_hit.mean())


class CrossingObjective:
    """Stage 2's crossing term: fresh training crossings every epoch, fixed validation ones.

    Scales follow the collision distance 2r of the data (30 px on SDD): tracks pass within
    2 x 2r of the meeting point, and only tracks moving at least 2r per 3 s are used.
    """

    def __init__(
        self,
        train: WindowBatch,
        val: WindowBatch,
        collision_distance: dict[str, float],
        agents_per_window: int,
        windows_per_batch: int,
        seed: int,
    ):
        self.train, self.distances = train, collision_distance
        self.agents, self.windows, self.seed = int(agents_per_window), int(windows_per_batch), seed
        two_r = sum(collision_distance.values()) / len(collision_distance)
        self.jitter, self.min_speed = 2.0 * two_r, two_r / 3.0
        generator = torch.Generator().manual_seed(VALIDATION_SEED)
        self.val = self._windows(val, 8 * self.windows, generator)

    def _windows(self, source: WindowBatch, n: int, generator: torch.Generator) -> WindowBatch:
        return crossing_windows(source, n, self.agents, generator, self.jitter, self.min_speed)

    def distance(self, batch: WindowBatch) -> torch.Tensor:
        """2r per scene of ``batch``, units."""
        return scene_distances(self.distances, batch)

    def epoch_batches(self, epoch: int, n_batches: int) -> list[WindowBatch]:
        """``n_batches`` batches of crossing windows for one epoch (seeded by the epoch)."""
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        return [self._windows(self.train, self.windows, generator) for _ in range(n_batches)]

    def loss(self, model: NSPModel, batch: WindowBatch) -> torch.Tensor:
        """`overlap_loss` of a rollout with test-time neighbours (the others' predictions)."""
        pred = rollout_windows(model, batch, forces=CROSSING_FORCES)
        return overlap_loss(pred, batch, self.distance(batch), model.config.obs_len)

    @torch.no_grad()
    def validate(self, model: NSPModel) -> tuple[float, float]:
        """(mean overlap depth per predicted agent-frame, units; pair collision rate) on the
        validation crossings."""
        pred = rollout_windows(model, self.val, forces=CROSSING_FORCES)
        distance = self.distance(self.val)
        depth = overlap_depths(pred, self.val, distance, model.config.obs_len)
        mean_depth = float(depth.sum()) / pred[..., 0].numel()
        return mean_depth, pair_collision_rate(pred, self.val, distance, model.config.obs_len)
