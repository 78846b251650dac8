"""Batched NSP-SFM physics: pure functions over ``[B, N, 2]`` tensors with an alive mask."""

from nsp_env.physics.config import ForceConfig, force_config_for
from nsp_env.physics.environment import ObstacleField
from nsp_env.physics.goal import desired_velocity, goal_attraction
from nsp_env.physics.integrator import apply_position_noise, semi_implicit_euler
from nsp_env.physics.neighbours import NeighbourPairs, find_neighbours
from nsp_env.physics.parameters import (
    SOCIAL_FORCE_PRESETS,
    FixedParameters,
    ForceParameters,
    ParameterSource,
)
from nsp_env.physics.pedestrian import pair_repulsion, pedestrian_repulsion
from nsp_env.physics.state import CrowdState
from nsp_env.physics.step import Forces, StepResult, compute_forces, step

__all__ = [
    "SOCIAL_FORCE_PRESETS",
    "CrowdState",
    "FixedParameters",
    "ForceConfig",
    "ForceParameters",
    "Forces",
    "NeighbourPairs",
    "ObstacleField",
    "ParameterSource",
    "StepResult",
    "apply_position_noise",
    "compute_forces",
    "desired_velocity",
    "find_neighbours",
    "force_config_for",
    "goal_attraction",
    "pair_repulsion",
    "pedestrian_repulsion",
    "semi_implicit_euler",
    "step",
]
