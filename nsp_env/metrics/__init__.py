"""Metrics with masks: collision rate and minimum distance of a crowd (paper section 4.3), and the
social navigation metrics of one controlled agent (Francis et al. 2023, Table 1:
`navigation`, `episode`, `recorder`, `summary`)."""

from nsp_env.metrics.collisions import collision_rate, minimum_distance, window_collision_pairs
from nsp_env.metrics.episode import (
    METRIC_NAMES,
    MetricOptions,
    NavigationEpisodes,
    navigation_metrics,
)

__all__ = [
    "METRIC_NAMES",
    "MetricOptions",
    "NavigationEpisodes",
    "collision_rate",
    "minimum_distance",
    "navigation_metrics",
    "window_collision_pairs",
]
