"""The crowd environment: the batched simulator and its PettingZoo edge."""

from nsp_env.env.config import CrowdConfig, ObservationConfig, RewardConfig, SpawnConfig
from nsp_env.env.observation import observation_size
from nsp_env.env.parallel_env import ActionError, CrowdEnv
from nsp_env.env.simulator import CrowdSimulator, StepOutcome
from nsp_env.env.spawning import SpawnError, SpawnSampler
from nsp_env.env.tensor_env import CrowdTensorEnv
from nsp_env.env.vector_env import CrowdNavVectorEnv

__all__ = [
    "ActionError",
    "CrowdConfig",
    "CrowdEnv",
    "CrowdNavVectorEnv",
    "CrowdSimulator",
    "CrowdTensorEnv",
    "ObservationConfig",
    "RewardConfig",
    "SpawnConfig",
    "SpawnError",
    "SpawnSampler",
    "StepOutcome",
    "observation_size",
]
