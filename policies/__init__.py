"""Policies: one batched protocol for everything that drives pedestrians (see `policies.base`).

* force models: `NSPPolicy` (trained NSP networks, optional CVAE), `SocialForcePolicy`;
* baselines: `ConstantVelocityPolicy`, `ORCAPolicy` (RVO2 via the optional ``pyrvo``);
* data: `ReplayPolicy` (recorded trajectories);
* predictors: `PredictorPolicy` (any trajectory predictor, receding horizon),
  `lstm_predictor_policy` (the project's black-box LSTM);
* composition: `MixedPolicy` (agent groups -> policies).

docs/policies.md describes them and how the environment mixes them with RL agents.
"""

from policies.base import (
    ConstantVelocityPolicy,
    ForceModelPolicy,
    HistoryBuffer,
    MixedPolicy,
    Policy,
    SocialForcePolicy,
    reset_from_histories,
)
from policies.nsp import NSPParameterSource, NSPPolicy
from policies.orca import ORCAPolicy
from policies.predictor import (
    PredictionContext,
    PredictorPolicy,
    constant_velocity_predictor,
    lstm_predictor_policy,
)
from policies.replay import ReplayPolicy

__all__ = [
    "ConstantVelocityPolicy",
    "ForceModelPolicy",
    "HistoryBuffer",
    "MixedPolicy",
    "NSPParameterSource",
    "NSPPolicy",
    "ORCAPolicy",
    "Policy",
    "PredictionContext",
    "PredictorPolicy",
    "ReplayPolicy",
    "SocialForcePolicy",
    "constant_velocity_predictor",
    "lstm_predictor_policy",
    "reset_from_histories",
]
