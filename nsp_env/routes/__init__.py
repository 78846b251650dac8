"""Geodesic routes over a scene's terrain, reachable starts and goals, stuck pedestrians."""

from nsp_env.routes.config import RouteConfig, StuckConfig
from nsp_env.routes.grid import RouteGrid, build_grid
from nsp_env.routes.planner import RoutePlanner, distance_field
from nsp_env.routes.stuck import StuckDetector

__all__ = [
    "RouteConfig",
    "RouteGrid",
    "RoutePlanner",
    "StuckConfig",
    "StuckDetector",
    "build_grid",
    "distance_field",
]
