"""Policies and predictors of the experiments by name.

Names (``--policy`` / ``--model`` of ``nsp-env density`` and ``nsp-env benchmark``):

* crowd models: ``nsp`` (the shipped SDD checkpoint), ``nsp:<checkpoint>``, ``sf25``, ``sf50``;
* ``cv``: constant velocity (`policies.ConstantVelocityPolicy`; open loop
  `policies.constant_velocity_predictor`);
* ``orca``: RVO2 (`policies.ORCAPolicy`, needs the ``orca`` extra), closed loop only;
* ``lstm`` / ``lstm:<checkpoint>``: the black-box LSTM predictor trained on SDD
  (`policies.lstm_predictor_policy`);
* ``module:callable``: a user's predictor, ``history [M, 8, 2] -> [M, 12, 2]`` (or
  ``[M, K, 12, 2]`` samples) in scene pixels, wrapped with `policies.PredictorPolicy`.

Closed loop a name drives every agent of the simulated crowd; open loop (predictors only) it is
fed 8 observed frames and predicts the next 12 (`open_loop_predict`).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from nsp_env.crowd_models import make_crowd_model
from nsp_env.env.config import CrowdConfig
from nsp_env.physics.config import ForceConfig
from nsp_env.scenes.scene import Scene

BUILTIN_POLICIES = ("nsp", "sf25", "sf50", "cv", "orca", "lstm")
#: Names that are crowd models (force models, closed loop only).
FORCE_MODELS = ("nsp", "sf25", "sf50")


@dataclasses.dataclass
class Driver:
    """What a `CrowdSimulator` needs to be driven by a named policy."""

    name: str
    crowd_model: Any = None
    force_config: ForceConfig | None = None
    background_policy: Any = None

    def simulator_kwargs(self) -> dict:
        return {
            "crowd_model": self.crowd_model,
            "force_config": self.force_config,
            "background_policy": self.background_policy,
        }


def is_force_model(name: str) -> bool:
    return name in FORCE_MODELS or name.startswith("nsp:")


def user_callable(name: str, role: str = "policy") -> Callable:
    """``module:callable`` imported (the working directory is searched too, as ``python -m``);
    ``role`` names what it is for in the messages ("policy", "controller")."""
    module, _, attr = name.partition(":")
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    try:
        fn = importlib.import_module(module)
    except ImportError as err:
        raise ValueError(f"cannot import {module!r} for {role} {name!r}: {err}") from None
    for part in attr.split("."):
        fn = getattr(fn, part, None)
        if fn is None:
            raise ValueError(f"{module!r} has no attribute {attr!r} ({role} {name!r})")
    if not callable(fn):
        raise ValueError(f"{role} {name!r} is not callable")
    return fn


def predictor_policy(name: str):
    """The `PredictorPolicy` of a predictor name (``cv``, ``lstm[:ckpt]``, ``module:callable``)."""
    from policies import PredictorPolicy, constant_velocity_predictor, lstm_predictor_policy

    if name == "cv":
        return PredictorPolicy(constant_velocity_predictor)
    if name == "lstm" or name.startswith("lstm:"):
        return lstm_predictor_policy(name.partition(":")[2] or "lstm_predictor")
    if ":" in name and not is_force_model(name):
        return PredictorPolicy(user_callable(name))
    raise ValueError(
        f"{name!r} is not a predictor; open-loop scoring takes cv, lstm, lstm:<checkpoint> or "
        "module:callable"
    )


def check_policy_name(name: str) -> None:
    """Raise ValueError unless ``name`` is a known policy or an importable ``module:callable``."""
    if name in BUILTIN_POLICIES or name.startswith(("nsp:", "lstm:")):
        return
    if ":" in name:
        user_callable(name)
        return
    raise ValueError(
        f"unknown policy {name!r}; choose one of {', '.join(BUILTIN_POLICIES)}, nsp:<checkpoint>, "
        "lstm:<checkpoint> or module:callable"
    )


def build_driver(name: str, scene: Scene, config: CrowdConfig) -> Driver:
    """The crowd model or background policy that makes every agent follow ``name``."""
    if is_force_model(name):
        crowd_model, force_config = make_crowd_model(name, scene, config)
        return Driver(name, crowd_model=crowd_model, force_config=force_config)
    if name == "cv":
        from policies import ConstantVelocityPolicy

        return Driver(name, background_policy=ConstantVelocityPolicy())
    if name == "orca":
        from policies import ORCAPolicy

        return Driver(name, background_policy=ORCAPolicy())
    if name == "lstm" or name.startswith("lstm:") or ":" in name:
        return Driver(name, background_policy=predictor_policy(name))
    raise ValueError(
        f"unknown policy {name!r}; choose one of {', '.join(BUILTIN_POLICIES)}, nsp:<checkpoint>, "
        "lstm:<checkpoint> or module:callable"
    )


def as_policy(driver: Driver):
    """The driver as a `Policy` object (force models as `ForceModelPolicy`)."""
    if driver.background_policy is not None:
        return driver.background_policy
    from policies import ForceModelPolicy

    return ForceModelPolicy(driver.crowd_model)


@torch.no_grad()
def open_loop_predict(
    policy,
    histories_px: Tensor,
    scene: Scene,
    dt: float,
    generator: torch.Generator,
    goals_px: Tensor | None = None,
    time_left: Tensor | None = None,
) -> Tensor:
    """``[M, H, 2]`` px: a `PredictorPolicy`'s predictor on observed histories ``[M, 8, 2]`` px.

    One future per agent, chosen among samples as the policy's ``sample`` says (random draws
    from ``generator``). A predictor that takes ``context=`` gets one environment holding the M
    agents (goals and deadlines when given, else the last observed point and 0 s).
    """
    m = histories_px.shape[0]
    scale = scene.metres_per_pixel if policy.units == "m" else 1.0
    rows = histories_px.to(torch.float32) * scale
    policy.generator = generator
    context = None
    if policy.takes_context:
        from policies import PredictionContext

        goal = histories_px[:, -1] if goals_px is None else goals_px
        left = torch.zeros(m) if time_left is None else time_left
        context = PredictionContext(
            scene=scene,
            env_index=torch.zeros(m, dtype=torch.int64),
            agent_index=torch.arange(m),
            goal=goal.to(torch.float32) * scale,
            time_left=left,
            histories=rows[None],
            alive=torch.ones(1, m, dtype=torch.bool),
            dt=dt,
            units=policy.units,
            metres_per_pixel=scene.metres_per_pixel,
        )
    return policy.predict(rows, context) / scale
