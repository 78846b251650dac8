"""Metrics with masks: collision rate, minimum distance, goal success."""

from nsp_env.metrics.collisions import collision_rate, minimum_distance, window_collision_pairs

__all__ = ["collision_rate", "minimum_distance", "window_collision_pairs"]
