"""Social navigation metrics (Francis et al. 2023, *Principles and Guidelines for Evaluating
Social Robot Navigation Algorithms*, Table 1), as pure batched functions of episode tensors.

Shapes (one controlled agent, the "robot", per episode): B episodes, T frames, H humans.
Frame 0 is the start (after reset), frame t the state after step t; ``valid [B, T]`` marks the
frames that belong to each episode (a prefix: an episode of n steps has n + 1 valid frames).
Lengths are in one unit throughout (the env's recorder passes metres), times in seconds.

* outcome: `timeout`, `failure_to_progress` (success is the env's arrival flag);
* collisions: `contact_steps` over a contact series (humans: the simulator's contacts;
  obstacles: `obstacle_contacts`);
* efficiency: `path_length`, `straight_line_shortest_path`, `spl`, `time_to_goal`,
  `stalled_time`;
* motion: `motion_statistics` (speed, acceleration, jerk from finite differences of positions);
* safety / comfort: `human_distances`, `minimum_distance`, `clearance`,
  `personal_space_compliance`, `time_to_collision`, `minimum_time_to_collision`.

Undefined values are NaN by design (time to goal of a failed episode, jerk of a two-step
episode) and +inf where the quantity is unbounded (no human ever present, no approach); the
summaries (`nsp_env.metrics.summary`) average over the finite values and report their count.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

PERSONAL_SPACE_M = 0.5  #: personal-space distance of Francis et al. (gap between discs), m


def _check_valid(valid: Tensor, shape: tuple[int, int]) -> None:
    if valid.dtype != torch.bool or tuple(valid.shape) != tuple(shape):
        raise ValueError(
            f"valid must be a bool tensor of shape {tuple(shape)} ([B, T] frames of each "
            f"episode), got {valid.dtype} {tuple(valid.shape)}"
        )


def step_mask(valid: Tensor) -> Tensor:
    """``[B, T - 1]`` bool: steps t -> t + 1 whose two frames are both in the episode."""
    return valid[:, 1:] & valid[:, :-1]


def episode_steps(valid: Tensor) -> Tensor:
    """``[B]`` int64: steps of each episode (valid frames - 1, at least 0)."""
    return (valid.sum(1) - 1).clamp_min(0)


# -- outcome -------------------------------------------------------------------------------
def timeout(success: Tensor, truncated: Tensor) -> Tensor:
    """``[B]`` bool: the episode hit the time limit without reaching the goal."""
    return truncated & ~success


def failure_to_progress(
    goal_distance: Tensor,
    valid: Tensor,
    success: Tensor,
    dt: float,
    window_s: float = 10.0,
    min_progress: float = 0.5,
) -> Tensor:
    """``[B]`` bool: a failed episode in which, over some window of ``window_s``, the closest
    approach to the goal so far improved by less than ``min_progress`` (the robot froze,
    oscillated or wandered: Francis et al.'s "failure to progress").

    Args:
        goal_distance: ``[B, T]`` distance from the robot's centre to its goal.
        valid: ``[B, T]`` bool frames of each episode.
        success: ``[B]`` bool, reached the goal (a success never fails to progress).
        dt: time step, s.
        window_s: the window, s (rounded to whole steps, at least one).
        min_progress: the least improvement of the closest approach over a window.
    """
    _check_valid(valid, goal_distance.shape)
    w = max(1, round(window_s / dt))
    if goal_distance.shape[1] <= w:
        return torch.zeros_like(success)
    d = torch.where(valid, goal_distance, math.inf)
    best = torch.cummin(d, dim=1).values  # closest approach so far
    stuck = (best[:, :-w] - best[:, w:] < min_progress) & valid[:, w:]
    return stuck.any(1) & ~success


# -- collisions ----------------------------------------------------------------------------
def contact_steps(in_contact: Tensor, valid: Tensor) -> Tensor:
    """``[B]`` int64: frames of the episode in contact (the steps spent in a collision)."""
    _check_valid(valid, in_contact.shape)
    return (in_contact & valid).sum(1)


def obstacle_contacts(
    obstacle_distance: Tensor, radius: Tensor | float, tolerance: float = 0.0
) -> Tensor:
    """``[B, T]`` bool: the robot's disc overlaps an obstacle by more than ``tolerance``
    (centre-to-obstacle distance below ``radius - tolerance``)."""
    r = torch.as_tensor(radius, dtype=obstacle_distance.dtype)
    if r.dim() == 1:
        r = r[:, None]
    return obstacle_distance < r - tolerance


# -- efficiency ----------------------------------------------------------------------------
def path_length(position: Tensor, valid: Tensor) -> Tensor:
    """``[B]``: length of the polyline through the episode's positions ``[B, T, 2]``."""
    _check_valid(valid, position.shape[:2])
    step = torch.linalg.vector_norm(position[:, 1:] - position[:, :-1], dim=-1)
    return torch.where(step_mask(valid), step, 0.0).sum(1)


def straight_line_shortest_path(start: Tensor, goal: Tensor, goal_radius: float) -> Tensor:
    """``[B]``: the straight-line distance from the start ``[B, 2]`` to the goal disc's edge,
    ``max(|g - p_0| - r_goal, 0)`` (arrival is within ``r_goal``); obstacles are ignored, so
    this is a lower bound of the geodesic shortest path."""
    return (torch.linalg.vector_norm(goal - start, dim=-1) - goal_radius).clamp_min(0.0)


def spl(success: Tensor, shortest: Tensor, length: Tensor) -> Tensor:
    """``[B]`` success weighted by path length (Anderson et al. 2018): S l / max(p, l).

    An episode that starts at its goal (l = p = 0) scores S.
    """
    longest = torch.maximum(length, shortest)
    ratio = torch.where(longest > 0, shortest / longest.clamp_min(1e-12), 1.0)
    return success.to(ratio.dtype) * ratio


def time_to_goal(success: Tensor, valid: Tensor, dt: float) -> Tensor:
    """``[B]`` s: steps until arrival x dt for successful episodes (which end on arrival),
    NaN for the others."""
    steps = episode_steps(valid).to(torch.float64) * dt
    return torch.where(success, steps, math.nan)


def stalled_time(position: Tensor, valid: Tensor, dt: float, stall_speed: float = 0.1) -> Tensor:
    """``[B]`` s: time spent moving slower than ``stall_speed`` (per step, from positions)."""
    _check_valid(valid, position.shape[:2])
    speed = torch.linalg.vector_norm(position[:, 1:] - position[:, :-1], dim=-1) / dt
    return ((speed < stall_speed) & step_mask(valid)).sum(1).to(torch.float64) * dt


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    count = mask.sum(1)
    total = torch.where(mask, values, 0.0).sum(1)
    return torch.where(count > 0, total / count.clamp_min(1), math.nan)


def motion_statistics(position: Tensor, valid: Tensor, dt: float) -> dict[str, Tensor]:
    """Per-episode means ``[B]`` of |v|, |a| and |j| (jerk) by finite differences of positions.

    v_t = (p_{t+1} - p_t) / dt, a_t = (v_{t+1} - v_t) / dt, j_t = (a_{t+1} - a_t) / dt, each
    over the differences whose frames all lie in the episode (NaN when there are none).
    Returns ``{"speed", "speed_max", "acceleration", "jerk"}``.
    """
    _check_valid(valid, position.shape[:2])
    v = (position[:, 1:] - position[:, :-1]) / dt
    a = (v[:, 1:] - v[:, :-1]) / dt
    j = (a[:, 1:] - a[:, :-1]) / dt
    mv = step_mask(valid)
    ma = mv[:, 1:] & mv[:, :-1]
    mj = ma[:, 1:] & ma[:, :-1]
    speed = torch.linalg.vector_norm(v, dim=-1)
    speed_max = torch.where(mv, speed, -math.inf).amax(1)
    return {
        "speed": _masked_mean(speed, mv),
        "speed_max": torch.where(mv.any(1), speed_max, math.nan),
        "acceleration": _masked_mean(torch.linalg.vector_norm(a, dim=-1), ma),
        "jerk": _masked_mean(torch.linalg.vector_norm(j, dim=-1), mj),
    }


# -- safety and comfort --------------------------------------------------------------------
def human_distances(position: Tensor, human_position: Tensor, human_present: Tensor) -> Tensor:
    """``[B, T, H]`` centre-to-centre distances from the robot ``[B, T, 2]`` to each human
    ``[B, T, H, 2]``; +inf where the human is absent (``human_present [B, T, H]``)."""
    d = torch.linalg.vector_norm(human_position - position[:, :, None, :], dim=-1)
    return torch.where(human_present, d, math.inf)


def minimum_distance(distance: Tensor, valid: Tensor) -> Tensor:
    """``[B]``: the smallest robot-human distance ``[B, T, H]`` over the episode (+inf if no
    human was present)."""
    _check_valid(valid, distance.shape[:2])
    nearest = distance.amin(2) if distance.shape[2] else torch.full(valid.shape, math.inf)
    return torch.where(valid, nearest.to(torch.float64), math.inf).amin(1)


def clearance(obstacle_distance: Tensor, valid: Tensor, radius: Tensor | float) -> Tensor:
    """``[B]``: the smallest gap between the robot's disc and an obstacle over the episode,
    min_t (d_obs(t) - r) (negative: the disc overlapped an obstacle)."""
    _check_valid(valid, obstacle_distance.shape)
    r = torch.as_tensor(radius, dtype=torch.float64)
    gap = torch.where(valid, obstacle_distance.to(torch.float64), math.inf).amin(1)
    return gap - r


def personal_space_compliance(
    distance: Tensor,
    valid: Tensor,
    contact_distance: Tensor | float,
    personal_space: float = PERSONAL_SPACE_M,
) -> Tensor:
    """``[B]`` share of the episode's frames in which every human's disc is at least
    ``personal_space`` away from the robot's (gap d - (r_robot + r_human) >= personal_space).

    Args:
        distance: ``[B, T, H]`` centre distances (`human_distances`).
        valid: ``[B, T]`` frames of each episode.
        contact_distance: r_robot + r_human: a scalar, ``[H]`` or ``[B, H]``.
        personal_space: the distance, 0.5 m by default (Francis et al.).
    """
    _check_valid(valid, distance.shape[:2])
    reach = torch.as_tensor(contact_distance, dtype=distance.dtype)
    if reach.dim() == 2:
        reach = reach[:, None, :]
    intruded = (distance - reach < personal_space).any(2)
    kept = (~intruded & valid).sum(1).to(torch.float64)
    frames = valid.sum(1)
    return torch.where(frames > 0, kept / frames.clamp_min(1), math.nan)


def time_to_collision(
    relative_position: Tensor, relative_velocity: Tensor, contact_distance: Tensor | float
) -> Tensor:
    """Constant-velocity time to collision between discs, s: the least t >= 0 with
    |dp + dv t| = R (R = r_i + r_j); 0 when the discs already overlap, +inf when they never
    touch (moving apart, or passing wide).

    Args:
        relative_position: ``[..., 2]`` p_j - p_i.
        relative_velocity: ``[..., 2]`` v_j - v_i.
        contact_distance: R, broadcastable to ``[...]``.
    """
    dp, dv = relative_position.to(torch.float64), relative_velocity.to(torch.float64)
    reach = torch.as_tensor(contact_distance, dtype=torch.float64)
    a = (dv * dv).sum(-1)
    b = (dp * dv).sum(-1)  # half of the quadratic's linear coefficient
    c = (dp * dp).sum(-1) - reach**2
    discriminant = b * b - a * c
    approaching = (b < 0) & (a > 0) & (discriminant >= 0)
    # Smaller root of a t^2 + 2 b t + c = 0, written c / (-b + sqrt(.)) to avoid cancellation.
    root = c / (-b + discriminant.clamp_min(0).sqrt()).clamp_min(1e-300)
    ttc = torch.where(approaching, root, math.inf)
    return torch.where(c <= 0, 0.0, ttc)


def minimum_time_to_collision(
    position: Tensor,
    velocity: Tensor,
    human_position: Tensor,
    human_velocity: Tensor,
    human_present: Tensor,
    valid: Tensor,
    contact_distance: Tensor | float,
) -> Tensor:
    """``[B]`` s: min over the episode's frames and the present humans of `time_to_collision`
    (+inf when no human is ever on a collision course)."""
    _check_valid(valid, position.shape[:2])
    reach = torch.as_tensor(contact_distance, dtype=torch.float64)
    if reach.dim() == 2:
        reach = reach[:, None, :]
    ttc = time_to_collision(
        human_position - position[:, :, None, :], human_velocity - velocity[:, :, None, :], reach
    )
    ttc = torch.where(human_present & valid[:, :, None], ttc, math.inf)
    if ttc.shape[2] == 0:
        return torch.full(valid.shape[:1], math.inf, dtype=torch.float64)
    return ttc.amin((1, 2))
