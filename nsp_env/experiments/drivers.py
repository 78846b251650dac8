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

import torch
from torch import Tensor

from nsp_env.env.driver import (
    FORCE_MODELS,
    Driver,
    check_driver_name,
    driver_names,
    is_force_model,
    make_driver,
    user_callable,
)
from nsp_env.scenes.scene import Scene

__all__ = [
    "BUILTIN_POLICIES",
    "FORCE_MODELS",
    "Driver",
    "as_policy",
    "build_driver",
    "check_policy_name",
    "is_force_model",
    "open_loop_predict",
    "predictor_policy",
    "user_callable",
]

BUILTIN_POLICIES = driver_names()
#: The crowd or background policy that makes every agent follow a name (`make_driver`, the one
#: registry the envs and the CLI use too).
build_driver = make_driver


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
    check_driver_name(name)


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
