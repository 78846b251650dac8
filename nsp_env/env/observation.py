"""Per-agent observations, built for all agents at once.

Layout of one agent's flat float32 vector (world-fixed axes; metres, seconds):

    [0:2]            own velocity v, m/s
    [2:4]            vector to the goal p_T - p, m
    [4]              time to the arrival deadline (T - t) dt, s (negative once missed)
    [5 : 5 + 5K]     K nearest neighbours within the observation radius, nearest first, each
                     (dx, dy, dvx, dvy, present): position and velocity relative to the agent
                     (m, m/s) and 1.0 for a real neighbour; empty slots are all zero
    [5 + 5K : ]      R map rays at angles 2 pi r / R from +x (image axes: +y points down), the
                     distance to the first obstacle pixel or map border, m, capped at the ray range
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from nsp_env.env.config import ObservationConfig
from nsp_env.errors import ConfigError
from nsp_env.physics.neighbours import NeighbourPairs, find_neighbours
from nsp_env.physics.state import CrowdState

SELF_SIZE = 5
EGO_SELF_SIZE = 4
NEIGHBOUR_FEATURES = 5


def observation_size(config: ObservationConfig) -> int:
    """Length of one agent's observation vector (``config.frame``'s layout)."""
    own = EGO_SELF_SIZE if config.frame == "egocentric" else SELF_SIZE
    return own + NEIGHBOUR_FEATURES * config.n_neighbours + config.n_rays


def rank_within_agent(pairs: NeighbourPairs, n_slots: int) -> tuple[Tensor, Tensor]:
    """For packed pairs, (sort order, rank by distance among the same agent's pairs)."""
    flat = pairs.flat_agent_index
    by_distance = torch.argsort(pairs.distance, stable=True)
    order = by_distance[torch.argsort(flat[by_distance], stable=True)]
    sorted_flat = flat[order]
    counts = torch.bincount(sorted_flat, minlength=n_slots)
    starts = counts.cumsum(0) - counts
    rank = torch.arange(len(order), device=order.device) - starts[sorted_flat]
    return order, rank


class RayCaster:
    """Distances to the nearest obstacle pixel along fixed directions, for all agents at once."""

    def __init__(self, obstacle: Tensor, n_rays: int, range_px: float, n_samples: int = 32):
        self.height, self.width = obstacle.shape
        self.blocked = obstacle.reshape(-1)
        angle = torch.arange(n_rays, dtype=torch.float32) * (2 * math.pi / max(n_rays, 1))
        self.directions = torch.stack([angle.cos(), angle.sin()], -1).to(obstacle.device)
        self.range_px = float(range_px)
        self.steps = torch.linspace(
            self.range_px / n_samples, self.range_px, n_samples, device=obstacle.device
        )

    def cast(self, position: Tensor, heading: Tensor | None = None) -> Tensor:
        """``[B, N, R]`` distance to the first blocked sample along each ray, px.

        ``heading``: optional ``[B, N, 2]`` unit vectors (cos, sin); ray r then points at
        2 pi r / R from the heading instead of from +x (egocentric rays).
        """
        directions = self.directions[None, None]  # [1, 1, R, 2]
        if heading is not None:
            c, s = heading[..., None, 0], heading[..., None, 1]
            dx, dy = directions[..., 0], directions[..., 1]
            directions = torch.stack([c * dx - s * dy, s * dx + c * dy], -1)  # [B, N, R, 2]
        # Sample points [B, N, R, S, 2] along each ray.
        points = position[:, :, None, None, :] + (
            directions[:, :, :, None, :] * self.steps[None, None, None, :, None]
        )
        col = torch.floor(points[..., 0]).to(torch.int64)
        row = torch.floor(points[..., 1]).to(torch.int64)
        outside = (col < 0) | (col >= self.width) | (row < 0) | (row >= self.height)
        index = row.clamp(0, self.height - 1) * self.width + col.clamp(0, self.width - 1)
        hit = outside | self.blocked[index]
        first = hit.to(torch.int8).argmax(-1)  # index of the first True along S
        distance = self.steps[first]
        return torch.where(hit.any(-1), distance, torch.full_like(distance, self.range_px))


def build_observations(
    state: CrowdState,
    rays: RayCaster,
    metres_per_pixel: float,
    config: ObservationConfig,
) -> Tensor:
    """``[B, N, D]`` float32 observations (module docstring gives the layout); zeros for dead."""
    if config.frame != "world":
        raise ConfigError(
            f"build_observations builds world-frame observations; frame={config.frame!r} is "
            "built for the CrowdNav envs' controlled agent (egocentric_observations)"
        )
    b, n = state.n_envs, state.n_agents
    k = config.n_neighbours
    mpp = metres_per_pixel
    own = torch.cat(
        [
            state.velocity * mpp,
            (state.goal - state.position) * mpp,
            state.time_left.unsqueeze(-1),
        ],
        -1,
    )
    slots = state.position.new_zeros(b * n, max(k, 1), NEIGHBOUR_FEATURES)
    if k > 0:
        pairs = find_neighbours(
            state.position,
            state.velocity,
            state.alive,
            config.neighbour_radius_m / mpp,
            math.pi,
            k,
        )
        order, rank = rank_within_agent(pairs, b * n)
        flat_agent = pairs.flat_agent_index[order]
        flat_other = pairs.flat_other_index[order]
        velocity = state.velocity.reshape(b * n, 2)
        features = torch.cat(
            [
                -pairs.offset[order] * mpp,  # p_j - p_n
                (velocity[flat_other] - velocity[flat_agent]) * mpp,
                torch.ones_like(pairs.distance[order]).unsqueeze(-1),
            ],
            -1,
        )
        slots[flat_agent, rank] = features
    neighbours = slots[:, :k].reshape(b, n, NEIGHBOUR_FEATURES * k)
    ray_m = rays.cast(state.position) * mpp if config.n_rays else own.new_zeros(b, n, 0)
    obs = torch.cat([own, neighbours, ray_m], -1)
    return torch.where(state.alive.unsqueeze(-1), obs, 0.0).to(torch.float32)


def distances_from(state: CrowdState, agent: int) -> Tensor:
    """``[B, N]`` centre distance from slot ``agent`` to every slot, px; inf for itself and
    for slots that are not alive."""
    d = torch.linalg.vector_norm(state.position - state.position[:, agent : agent + 1], dim=-1)
    others = state.alive.clone()
    others[:, agent] = False
    return torch.where(others, d, torch.full_like(d, math.inf))


def agent_observations(
    state: CrowdState,
    agent: int,
    rays: RayCaster,
    metres_per_pixel: float,
    config: ObservationConfig,
    distance_px: Tensor | None = None,
) -> Tensor:
    """``[B, D]`` float32: `build_observations`' vector for the one slot ``agent`` of every
    environment (same layout and values), without building the other agents' observations.

    ``distance_px`` may pass `distances_from` when the caller has it already.
    """
    b, n = state.n_envs, state.n_agents
    k, mpp = config.n_neighbours, metres_per_pixel
    own = torch.cat(
        [
            state.velocity[:, agent] * mpp,
            (state.goal[:, agent] - state.position[:, agent]) * mpp,
            state.time_left[:, agent, None],
        ],
        -1,
    )
    parts = [own]
    if k > 0:
        d = distances_from(state, agent) if distance_px is None else distance_px
        # Nearest first; ties in index order, as `rank_within_agent`'s stable sorts.
        order = torch.sort(d, dim=-1, stable=True).indices[:, : min(k, n)]
        nearest = torch.gather(d, 1, order)
        present = nearest < config.neighbour_radius_m / mpp
        rows = torch.arange(b, device=d.device)[:, None]
        offset = (state.position[rows, order] - state.position[:, agent, None]) * mpp
        relative_v = (state.velocity[rows, order] - state.velocity[:, agent, None]) * mpp
        features = torch.cat([offset, relative_v, torch.ones_like(nearest)[..., None]], -1)
        features = torch.where(present[..., None], features, 0.0)
        if features.shape[1] < k:  # fewer other slots than K: empty slots stay zero
            features = torch.cat([features, features.new_zeros(b, k - features.shape[1], 5)], 1)
        parts.append(features.reshape(b, NEIGHBOUR_FEATURES * k))
    if config.n_rays:
        parts.append(rays.cast(state.position[:, agent : agent + 1])[:, 0] * mpp)
    obs = torch.cat(parts, -1)
    return torch.where(state.alive[:, agent, None], obs, 0.0).to(torch.float32)


def goal_frame(state: CrowdState, agent: int) -> Tensor:
    """``[B, 2]`` unit vector from slot ``agent`` to its goal: the egocentric frame's x axis
    (+x of the map when the agent stands on its goal)."""
    to_goal = state.goal[:, agent] - state.position[:, agent]
    length = torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True)
    x_axis = torch.zeros_like(to_goal)
    x_axis[:, 0] = 1.0
    return torch.where(length > 0, to_goal / length.clamp_min(1e-12), x_axis)


def to_frame(vectors: Tensor, axis: Tensor) -> Tensor:
    """World vectors ``[B, ..., 2]`` in the frame whose x axis is ``axis`` ``[B, 2]``: (u . x,
    u . y) with y = x turned by +90 degrees in map axes."""
    c = axis[:, 0].reshape(-1, *([1] * (vectors.dim() - 2)))
    s = axis[:, 1].reshape(-1, *([1] * (vectors.dim() - 2)))
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack([c * x + s * y, -s * x + c * y], -1)


def from_frame(vectors: Tensor, axis: Tensor) -> Tensor:
    """The inverse of `to_frame`: frame vectors ``[B, 2]`` back in world axes."""
    c, s = axis[:, 0], axis[:, 1]
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], -1)


def egocentric_observations(
    state: CrowdState,
    agent: int,
    rays: RayCaster,
    metres_per_pixel: float,
    config: ObservationConfig,
    time_fraction_left: Tensor,
    distance_px: Tensor | None = None,
) -> Tensor:
    """``[B, D]`` float32 goal-frame observations of slot ``agent``, every entry in [-1, 1].

    Layout (x axis towards the goal, y = x turned +90 degrees in map axes):

        [0]          goal distance, clipped at ``goal_distance_clip_m``, / that clip
        [1:3]        own velocity / ``velocity_scale_mps``, clipped to [-1, 1]
        [3]          time to truncation, (max_steps - steps) / max_steps (``time_fraction_left``)
        [4 : 4+5K]   K nearest neighbours within ``neighbour_radius_m``, nearest first:
                     (dx, dy) / radius, (dvx, dvy) / (2 velocity_scale_mps) clipped, present
        [4+5K : ]    R rays at 2 pi r / R from the goal direction, distance / ray range
    """
    b, n = state.n_envs, state.n_agents
    k, mpp = config.n_neighbours, metres_per_pixel
    axis = goal_frame(state, agent)
    goal_m = torch.linalg.vector_norm(state.goal[:, agent] - state.position[:, agent], dim=-1)
    goal_m = goal_m * mpp
    v_scale = config.velocity_scale_mps
    own_v = to_frame(state.velocity[:, agent] * mpp, axis) / v_scale
    parts = [
        (goal_m.clamp(max=config.goal_distance_clip_m) / config.goal_distance_clip_m)[:, None],
        own_v.clamp(-1.0, 1.0),
        time_fraction_left.to(own_v.dtype).clamp(0.0, 1.0)[:, None],
    ]
    if k > 0:
        d = distances_from(state, agent) if distance_px is None else distance_px
        order = torch.sort(d, dim=-1, stable=True).indices[:, : min(k, n)]
        nearest = torch.gather(d, 1, order)
        radius_px = config.neighbour_radius_m / mpp
        present = nearest < radius_px
        rows = torch.arange(b, device=d.device)[:, None]
        offset = to_frame(state.position[rows, order] - state.position[:, agent, None], axis)
        relative_v = to_frame(state.velocity[rows, order] - state.velocity[:, agent, None], axis)
        features = torch.cat(
            [
                (offset / radius_px).clamp(-1.0, 1.0),
                (relative_v * mpp / (2 * v_scale)).clamp(-1.0, 1.0),
                torch.ones_like(nearest)[..., None],
            ],
            -1,
        )
        features = torch.where(present[..., None], features, 0.0)
        if features.shape[1] < k:
            features = torch.cat([features, features.new_zeros(b, k - features.shape[1], 5)], 1)
        parts.append(features.reshape(b, NEIGHBOUR_FEATURES * k))
    if config.n_rays:
        ray_px = rays.cast(state.position[:, agent : agent + 1], axis[:, None])[:, 0]
        parts.append(ray_px / rays.range_px)
    obs = torch.cat(parts, -1)
    return torch.where(state.alive[:, agent, None], obs, 0.0).to(torch.float32)


def controlled_observations(
    state: CrowdState,
    agent: int,
    rays: RayCaster,
    metres_per_pixel: float,
    config: ObservationConfig,
    time_fraction_left: Tensor,
    distance_px: Tensor | None = None,
) -> Tensor:
    """``[B, D]`` observations of slot ``agent`` in ``config.frame``: `agent_observations`
    (world axes) or `egocentric_observations` (goal frame; uses ``time_fraction_left``)."""
    if config.frame == "egocentric":
        return egocentric_observations(
            state, agent, rays, metres_per_pixel, config, time_fraction_left, distance_px
        )
    return agent_observations(state, agent, rays, metres_per_pixel, config, distance_px)
