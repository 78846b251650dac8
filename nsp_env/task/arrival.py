"""Goal arrival: did the agent's step bring it within the goal disc?

Testing only the step's end point lets a fast agent jump over the disc: at 2.5 m/s one 0.4 s
step is 1 m, so a pass more than sqrt(0.6^2 - 0.5^2) = 0.33 m off-centre skips a 0.6 m disc
between two step ends. The swept test checks the whole segment p(t) -> p(t + dt) the agent
moved along (semi-implicit Euler moves it on a straight line within the step).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from nsp_env.errors import ConfigError

ArrivalMode = Literal["swept", "endpoint"]
ARRIVAL_MODES: tuple[str, ...] = ("swept", "endpoint")


def segment_distance(start: Tensor, end: Tensor, point: Tensor) -> Tensor:
    """``[...]`` distance from ``point`` to the segment ``start`` -> ``end`` (all ``[..., 2]``).

    The closest point is start + t (end - start) with t = clamp((point - start).d / |d|^2, 0, 1);
    a zero-length step (d = 0) gives t = 0, the distance to ``start``.
    """
    d = end - start
    length2 = (d * d).sum(-1)
    t = ((point - start) * d).sum(-1) / length2.clamp_min(torch.finfo(d.dtype).tiny)
    t = torch.where(length2 > 0, t.clamp(0.0, 1.0), torch.zeros_like(t))
    closest = start + t.unsqueeze(-1) * d
    return torch.linalg.vector_norm(point - closest, dim=-1)


def swept_arrival(start: Tensor, end: Tensor, goal: Tensor, radius: float | Tensor) -> Tensor:
    """``[...]`` bool: the segment ``start`` -> ``end`` meets the disc (``goal``, ``radius``)."""
    return segment_distance(start, end, goal) <= radius


def endpoint_arrival(end: Tensor, goal: Tensor, radius: float | Tensor) -> Tensor:
    """``[...]`` bool: the step ends within the disc (the test before swept arrival)."""
    return torch.linalg.vector_norm(goal - end, dim=-1) <= radius


def reached_goal(
    start: Tensor,
    end: Tensor,
    goal: Tensor,
    radius: float | Tensor,
    mode: ArrivalMode = "swept",
) -> Tensor:
    """Arrival by ``mode``: "swept" (the step's segment) or "endpoint" (its end only)."""
    if mode == "swept":
        return swept_arrival(start, end, goal, radius)
    if mode == "endpoint":
        return endpoint_arrival(end, goal, radius)
    raise ConfigError(f"arrival mode must be one of {ARRIVAL_MODES}, got {mode!r}")
