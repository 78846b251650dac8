"""The factories behind the policy names of `nsp_env.env.driver.make_driver`.

``cv``, ``orca``, ``lstm`` / ``lstm:<checkpoint>`` and any ``module:callable`` (a predictor,
``history [M, 8, 2] -> [M, 12, 2]`` or ``[M, K, 12, 2]`` samples, in scene pixels). The registry
names these functions as strings, so the simulator's layer never imports this package.
"""

from __future__ import annotations

from nsp_env.env.config import CrowdConfig
from nsp_env.env.driver import Driver, user_callable
from nsp_env.scenes.scene import Scene
from policies.base import ConstantVelocityPolicy
from policies.orca import ORCAPolicy
from policies.predictor import PredictorPolicy, lstm_predictor_policy


def constant_velocity(name: str, scene: Scene, config: CrowdConfig) -> Driver:
    """``cv``: every agent keeps its velocity (`ConstantVelocityPolicy`)."""
    return Driver(name, background_policy=ConstantVelocityPolicy())


def orca(name: str, scene: Scene, config: CrowdConfig) -> Driver:
    """``orca``: RVO2 (`ORCAPolicy`, needs the ``orca`` extra)."""
    return Driver(name, background_policy=ORCAPolicy())


def lstm_predictor(name: str, scene: Scene, config: CrowdConfig) -> Driver:
    """``lstm`` / ``lstm:<checkpoint>``: the black-box LSTM predictor, receding horizon."""
    return Driver(name, background_policy=lstm_predictor_policy(predictor_checkpoint(name)))


def user_predictor(name: str, scene: Scene, config: CrowdConfig) -> Driver:
    """``module:callable``: a user's predictor wrapped in a `PredictorPolicy`."""
    return Driver(name, background_policy=PredictorPolicy(user_callable(name)))


def predictor_checkpoint(name: str) -> str:
    """The checkpoint of ``lstm`` / ``lstm:<checkpoint>`` (``lstm_predictor`` by default)."""
    return name.partition(":")[2] or "lstm_predictor"
