"""Stuck pedestrians: alive, not arrived, and displaced less than a threshold over a window."""

from __future__ import annotations

import torch
from torch import Tensor


class StuckDetector:
    """Ring buffer of the last ``window_steps`` positions of every agent, batched ``[B, N]``.

    An agent is stuck when it is alive, has been tracked (since its start or its last replan)
    for the whole window and is less than ``min_displacement_px`` from where it was a window ago.
    """

    def __init__(self, window_steps: int, min_displacement_px: float) -> None:
        if window_steps < 1:
            raise ValueError(f"window_steps must be at least 1, got {window_steps}")
        self.window_steps = int(window_steps)
        self.min_displacement_px = float(min_displacement_px)
        self._history: Tensor | None = None
        self._age: Tensor | None = None
        self._head = 0

    def reset(self, position: Tensor) -> None:
        """Start tracking every agent at ``position`` ``[B, N, 2]`` px."""
        self._history = position.unsqueeze(0).repeat(self.window_steps, 1, 1, 1)
        self._age = torch.zeros(position.shape[:-1], dtype=torch.int64, device=position.device)
        self._head = 0

    def restart(self, agents: Tensor, position: Tensor) -> None:
        """Start the window of ``agents`` ``[B, N]`` bool again at ``position`` (a new goal)."""
        if self._history is None or self._age is None:
            raise RuntimeError("call reset() before restart()")
        self._history = torch.where(agents[None, ..., None], position, self._history)
        self._age = torch.where(agents, 0, self._age)

    def update(self, position: Tensor, alive: Tensor) -> Tensor:
        """Record ``position`` ``[B, N, 2]`` px; ``[B, N]`` bool, the agents stuck now."""
        if self._history is None or self._age is None:
            raise RuntimeError("call reset() before update()")
        self._age = self._age + 1
        # The oldest slot holds the position window_steps steps ago (or the start's, filled in
        # by reset / restart), valid once the agent was tracked that long.
        oldest = self._history[self._head]
        moved = torch.linalg.vector_norm(position - oldest, dim=-1)
        stuck = alive & (self._age >= self.window_steps) & (moved < self.min_displacement_px)
        self._history[self._head] = position
        self._head = (self._head + 1) % self.window_steps
        return stuck
