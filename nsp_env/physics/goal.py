"""Goal attraction F_goal (paper eq. 4, spec 2.1)."""

from __future__ import annotations

import torch
from torch import Tensor


def desired_velocity(
    position: Tensor,
    goal: Tensor,
    time_left: Tensor,
    dt: float,
    max_speed: float | None = None,
) -> Tensor:
    """v_des = (p_T - p_t) / ((T - t) dt), ``[B, N, 2]`` px/s.

    The remaining time is floored at one step ``dt``: on the last step, and after a missed
    deadline, the agent aims to arrive within one step rather than dividing by zero or by a
    negative time. ``max_speed`` optionally caps |v_des| (px/s).
    """
    remaining = time_left.clamp_min(dt).unsqueeze(-1)
    v_des = (goal - position) / remaining
    if max_speed is not None:
        speed = torch.linalg.vector_norm(v_des, dim=-1, keepdim=True)
        v_des = v_des * (max_speed / speed.clamp_min(max_speed))
    return v_des


def goal_attraction(velocity: Tensor, desired: Tensor, tau: Tensor) -> Tensor:
    """F_goal = (v_des - v) / tau, ``[B, N, 2]`` px/s^2; tau ``[B, N]`` (or broadcastable) in s."""
    return (desired - velocity) / tau.unsqueeze(-1)
