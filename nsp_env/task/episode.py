"""Termination and truncation flags of an episode, batched."""

from __future__ import annotations

from torch import Tensor


def episode_end(
    arrived: Tensor,
    colliding: Tensor,
    steps: Tensor,
    max_steps: int,
    terminate_on_collision: bool = False,
) -> tuple[Tensor, Tensor]:
    """(terminated, truncated), both shaped like ``arrived``.

    An episode terminates on arrival, or on a contact with ``terminate_on_collision``; it is
    truncated when it reaches ``max_steps`` steps (``steps`` counts the steps taken, this one
    included) without terminating, so the two flags are never both set.
    """
    terminated = arrived | (colliding & terminate_on_collision)
    return terminated, truncated_at(steps, max_steps) & ~terminated


def truncated_at(steps: Tensor, max_steps: int) -> Tensor:
    """Bool, the step counter ``steps`` has reached the time limit ``max_steps``."""
    return steps >= max_steps
