"""Configuration of geodesic routes and of stuck pedestrians (SI units unless a name says px)."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal


@dataclasses.dataclass(frozen=True)
class RouteConfig:
    """How pedestrians find their way round obstacles (`nsp_env.routes`).

    NSP is a local model trained to reach a goal 12 frames (4.8 s) ahead. With ``mode`` =
    "geodesic" each pedestrian's NSP goal is a sub-goal on its geodesic route to its
    destination, where it would be after ``horizon_s`` at its desired speed; "straight" is the
    paper's straight line to the destination.

    Attributes:
        mode: "geodesic" (routes) or "straight" (the paper's goals; the default, so that the
            paper-protocol experiments and every published number stay as they were).
        cell_m: side of the coarse grid the cost fields are computed on, m.
        weak_cost: cost per metre of weak terrain (lawns) relative to free ground (1).
        horizon_s: the sub-goal's look-ahead, s (NSP's 12 x 0.4 s).
        goal_region_m: goals in one square of this side share one distance field, m.
        goal_margin_m: sampled goals and starts keep at least the disc radius plus this from
            obstacles and the map border, m.
        max_fields: distance fields kept in the cache (least recently used ones are dropped).
        label_costs: ``((label, cost), ...)``: cost per metre of the scene's raw label values,
            overriding ``weak_cost`` and free ground's 1 for those labels (e.g. SDD roads, 2);
            obstacle labels stay impassable.
    """

    mode: Literal["geodesic", "straight"] = "straight"
    cell_m: float = 0.2
    weak_cost: float = 2.0
    horizon_s: float = 4.8
    goal_region_m: float = 1.0
    goal_margin_m: float = 0.1
    max_fields: int = 512
    label_costs: tuple[tuple[int, float], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("geodesic", "straight"):
            raise ValueError(
                f"RouteConfig.mode must be 'geodesic' or 'straight', got {self.mode!r}"
            )
        for name in ("cell_m", "horizon_s", "goal_region_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"RouteConfig.{name} must be a positive number, got {value}")
        if not (math.isfinite(self.weak_cost) and self.weak_cost >= 1):
            raise ValueError(
                f"RouteConfig.weak_cost must be at least 1 (free ground costs 1), got "
                f"{self.weak_cost}"
            )
        if not (math.isfinite(self.goal_margin_m) and self.goal_margin_m >= 0):
            raise ValueError(f"RouteConfig.goal_margin_m must be >= 0, got {self.goal_margin_m}")
        for pair in self.label_costs:
            if (
                len(pair) != 2
                or not isinstance(pair[0], int)
                or not (math.isfinite(pair[1]) and pair[1] >= 1)
            ):
                raise ValueError(
                    f"RouteConfig.label_costs must be ((label, cost), ...) with integer labels "
                    f"and costs of at least 1 (free ground costs 1), got {pair!r}"
                )
        if self.max_fields < 1:
            raise ValueError(f"RouteConfig.max_fields must be at least 1, got {self.max_fields}")


@dataclasses.dataclass(frozen=True)
class StuckConfig:
    """When a pedestrian counts as stuck, and what happens then.

    A pedestrian is stuck when it is alive, has not arrived, and its displacement over the last
    ``window_s`` is under ``min_displacement_m``.

    Attributes:
        window_s: observation window, s.
        min_displacement_m: displacement under which the pedestrian is stuck, m.
        replan: "goal": a stuck background pedestrian gets a new reachable goal (and route);
            "none": stuck pedestrians are only counted; "auto" (default): "goal" with geodesic
            routes, "none" with the paper's straight-line goals (which stay as they were).
    """

    window_s: float = 10.0
    min_displacement_m: float = 0.5
    replan: Literal["auto", "goal", "none"] = "auto"

    def __post_init__(self) -> None:
        for name in ("window_s", "min_displacement_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"StuckConfig.{name} must be a positive number, got {value}")
        if self.replan not in ("auto", "goal", "none"):
            raise ValueError(
                f"StuckConfig.replan must be 'auto', 'goal' or 'none', got {self.replan!r}"
            )
