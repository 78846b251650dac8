"""The per-step navigation reward, the sum of the `RewardConfig` terms, for all agents at once."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:  # the config lives with the env; the task only reads its numbers
    from nsp_env.env.config import RewardConfig


def navigation_reward(
    progress_m: Tensor,
    colliding: Tensor,
    arrived: Tensor,
    alive: Tensor,
    config: RewardConfig,
) -> Tensor:
    """``[B, N]`` reward of one step.

    r = progress_per_m * (|p_T - p(t)| - |p_T - p(t + dt)|) + collision * [in contact]
        + goal * [arrived] + time_per_step, and 0 for slots that were not alive.

    Args:
        progress_m: ``[B, N]`` reduction of the distance to the goal over the step, m.
        colliding: ``[B, N]`` bool, in contact after the step.
        arrived: ``[B, N]`` bool, reached the goal during the step.
        alive: ``[B, N]`` bool, the slot held an agent at the start of the step.
        config: the weights.
    """
    dtype = progress_m.dtype
    reward = (
        config.progress_per_m * progress_m
        + config.collision * colliding.to(dtype)
        + config.goal * arrived.to(dtype)
        + config.time_per_step
    )
    return torch.where(alive, reward, torch.zeros_like(reward))


def discomfort_penalty(gap_m: Tensor, colliding: Tensor, config: RewardConfig, dt: float) -> Tensor:
    """Personal-space term: discomfort_per_m_s * (gap - discomfort_distance_m) * dt while the
    gap (centre distance minus both radii, m) to the nearest other agent is below
    ``discomfort_distance_m`` and the agent is not in contact (a contact pays the collision
    penalty instead, as in CrowdNav); 0 otherwise. Shaped like ``gap_m``."""
    inside = (gap_m < config.discomfort_distance_m) & ~colliding
    penalty = config.discomfort_per_m_s * (gap_m - config.discomfort_distance_m) * dt
    return torch.where(inside, penalty, torch.zeros_like(penalty))
