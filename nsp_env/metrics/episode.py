"""All the navigation metrics of a batch of episodes at once (`navigation_metrics`)."""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from nsp_env.metrics import navigation as nav

#: Metric names, in the order of tables (units in `METRIC_UNITS`).
METRIC_NAMES = (
    "success",
    "collision",
    "human_collision",
    "obstacle_collision",
    "human_collision_steps",
    "obstacle_collision_steps",
    "timeout",
    "failure_to_progress",
    "time_to_goal_s",
    "path_length_m",
    "shortest_path_m",
    "spl",
    "stalled_time_s",
    "speed_mps",
    "speed_max_mps",
    "acceleration_mps2",
    "jerk_mps3",
    "clearance_m",
    "personal_space_compliance",
    "min_human_distance_m",
    "min_time_to_collision_s",
    "steps",
)


@dataclasses.dataclass(frozen=True)
class NavigationEpisodes:
    """The trajectory tensors of B episodes of one controlled agent, metres / seconds.

    Attributes:
        position, velocity: ``[B, T, 2]`` the robot's centre and velocity; frame 0 the start.
        valid: ``[B, T]`` bool, frames of each episode (a prefix).
        goal: ``[B, 2]`` the episode's goal.
        human_position, human_velocity: ``[B, T, H, 2]`` the other agents.
        human_present: ``[B, T, H]`` bool.
        human_contact: ``[B, T]`` bool, the robot touches a human after the step to this frame
            (the simulator's contact test; False at frame 0).
        obstacle_distance: ``[B, T]`` the robot's centre to the nearest obstacle (the map's edge
            counts as one).
        radius: ``[B]`` the robot's disc radius.
        contact_distance: ``[B, H]`` r_robot + r_human.
        success, truncated: ``[B]`` bool, reached the goal / hit the step limit.
        dt: step, s.
        goal_radius: arrival radius.
    """

    position: Tensor
    velocity: Tensor
    valid: Tensor
    goal: Tensor
    human_position: Tensor
    human_velocity: Tensor
    human_present: Tensor
    human_contact: Tensor
    obstacle_distance: Tensor
    radius: Tensor
    contact_distance: Tensor
    success: Tensor
    truncated: Tensor
    dt: float
    goal_radius: float


@dataclasses.dataclass(frozen=True)
class MetricOptions:
    """Thresholds of the metrics (Francis et al. leave them to the benchmark; ours, in m / s)."""

    personal_space_m: float = nav.PERSONAL_SPACE_M
    stall_speed_mps: float = 0.1
    progress_window_s: float = 10.0
    min_progress_m: float = 0.5
    #: an obstacle overlap deeper than this counts as a contact (solid walls leave
    #: sub-centimetre overlaps from the bilinear distance field)
    obstacle_tolerance_m: float = 0.02


def navigation_metrics(
    ep: NavigationEpisodes, options: MetricOptions | None = None
) -> dict[str, Tensor]:
    """``{name: [B] tensor}`` for every name of `METRIC_NAMES` (rates as 0/1 per episode).

    Collisions, clearance, personal space, minimum distance and minimum TTC are taken over the
    frames after each step (t >= 1); paths and motion start at the start frame.
    """
    o = options or MetricOptions()
    valid, dt = ep.valid, ep.dt
    # Safety and comfort are scored on the frames after each step, the ones the controller's
    # actions produced: the start frame is the same for every controller of a seed.
    stepped = valid & (torch.arange(valid.shape[1]) > 0)
    distance = nav.human_distances(ep.position, ep.human_position, ep.human_present)
    obstacle_hit = nav.obstacle_contacts(ep.obstacle_distance, ep.radius, o.obstacle_tolerance_m)
    human_steps = nav.contact_steps(ep.human_contact, stepped)
    obstacle_steps = nav.contact_steps(obstacle_hit, stepped)
    goal_distance = torch.linalg.vector_norm(ep.goal[:, None, :] - ep.position, dim=-1)
    length = nav.path_length(ep.position, valid)
    shortest = nav.straight_line_shortest_path(ep.position[:, 0], ep.goal, ep.goal_radius)
    motion = nav.motion_statistics(ep.position, valid, dt)
    f64 = torch.float64
    return {
        "success": ep.success.to(f64),
        "collision": ((human_steps + obstacle_steps) > 0).to(f64),
        "human_collision": (human_steps > 0).to(f64),
        "obstacle_collision": (obstacle_steps > 0).to(f64),
        "human_collision_steps": human_steps.to(f64),
        "obstacle_collision_steps": obstacle_steps.to(f64),
        "timeout": nav.timeout(ep.success, ep.truncated).to(f64),
        "failure_to_progress": nav.failure_to_progress(
            goal_distance, valid, ep.success, dt, o.progress_window_s, o.min_progress_m
        ).to(f64),
        "time_to_goal_s": nav.time_to_goal(ep.success, valid, dt),
        "path_length_m": length.to(f64),
        "shortest_path_m": shortest.to(f64),
        "spl": nav.spl(ep.success, shortest, length).to(f64),
        "stalled_time_s": nav.stalled_time(ep.position, valid, dt, o.stall_speed_mps),
        "speed_mps": motion["speed"].to(f64),
        "speed_max_mps": motion["speed_max"].to(f64),
        "acceleration_mps2": motion["acceleration"].to(f64),
        "jerk_mps3": motion["jerk"].to(f64),
        "clearance_m": nav.clearance(ep.obstacle_distance, stepped, ep.radius),
        "personal_space_compliance": nav.personal_space_compliance(
            distance, stepped, ep.contact_distance, o.personal_space_m
        ),
        "min_human_distance_m": nav.minimum_distance(distance, stepped),
        "min_time_to_collision_s": nav.minimum_time_to_collision(
            ep.position,
            ep.velocity,
            ep.human_position,
            ep.human_velocity,
            ep.human_present,
            stepped,
            ep.contact_distance,
        ),
        "steps": nav.episode_steps(valid).to(f64),
    }
