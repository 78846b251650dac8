"""What drives pedestrians: the `Policy` protocol the simulator consumes, and its optional extras.

A policy is reset for a set of agent slots and then, every step, returns accelerations for all
slots at once (``[B, N, 2]`` px/s^2; rows outside its slots are ignored). A reset at step 0 (from
``sim.reset``) starts a new episode and clears the policy's memory of every slot; a reset later in
an episode restarts only the given slots (agents that appear), the others keep their memory. It
reads the simulator (state, scene, configuration) but never mutates it; per-agent memory
(recurrent state, histories) is kept in tensors indexed by slot, so it follows agents as they
appear and leave. All randomness comes from the generator handed to ``reset`` (the environment's
own).

A policy may have any of three extras, each a small protocol checked with ``isinstance``:

* `ForceModel` (``parameter_source``): its forces are NSP-SFM's with theta from a
  `ParameterSource`; as a background policy the source becomes the simulator's crowd model and the
  forces are computed once per step (`policies.ForceModelPolicy`).
* `SupportsAlpha` (``alpha(sim) -> [B, N, 2] | None``): a stochastic position term (px) the
  simulator adds to the policy's agents after integration (NSP's CVAE).
* `SupportsWarmStart` (``warm_start(sim, histories [B, N, L, 2])``): start per-agent memory from
  real observed frames instead of the synthetic straight-line history used at ``reset``.

A crowd model (a `ParameterSource`) may itself be `WarmStartSource`. The implementations live in
the top-level ``policies`` package, which builds on this module.

`make_driver` is the one registry from a name (``nsp``, ``nsp:<checkpoint>``, ``sf25``, ``sf50``,
``cv``, ``orca``, ``lstm``, ``lstm:<checkpoint>``, ``module:callable``) to a `Driver`: the crowd
model or background policy a `CrowdSimulator` takes. The CrowdNav envs, the CLI and the
experiments resolve names through it; `register_driver` adds a name.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import torch
from torch import Tensor

from nsp_env.env.config import CrowdConfig
from nsp_env.errors import ConfigError
from nsp_env.physics.config import ForceConfig
from nsp_env.physics.parameters import ParameterSource
from nsp_env.physics.state import CrowdState
from nsp_env.scenes.scene import Scene

if TYPE_CHECKING:  # annotations only: the simulator imports this module
    from nsp_env.env.simulator import CrowdSimulator


@runtime_checkable
class Policy(Protocol):
    """Batched driver of pedestrians."""

    def reset(self, sim: CrowdSimulator, agents: Tensor, generator: torch.Generator) -> None:
        """(Re)start the slots in ``agents`` (``[B, N]`` bool) of ``sim``'s current state."""
        ...

    def act(self, sim: CrowdSimulator, agents: Tensor) -> Tensor:
        """``[B, N, 2]`` accelerations, px/s^2, for the slots in ``agents``."""
        ...


@runtime_checkable
class ForceModel(Protocol):
    """A policy whose forces are NSP-SFM's with theta from ``parameter_source``."""

    parameter_source: ParameterSource


@runtime_checkable
class SupportsAlpha(Protocol):
    """A policy with a stochastic position term added after integration."""

    def alpha(self, sim: CrowdSimulator) -> Tensor | None:
        """``[B, N, 2]`` px for the policy's agents, or None for none this step."""
        ...


@runtime_checkable
class SupportsWarmStart(Protocol):
    """A policy whose per-agent memory can start from real observed positions."""

    def warm_start(self, sim: CrowdSimulator, histories: Tensor) -> None:
        """Replace the memory of every slot with ``histories`` ``[B, N, L, 2]`` px ending now."""
        ...


@runtime_checkable
class WarmStartSource(Protocol):
    """A crowd model (`ParameterSource`) whose recurrent state can start from observed frames."""

    def warm_start(self, histories: Tensor, state: CrowdState) -> None:
        """Start from ``histories`` ``[B * N, L, 2]`` px ending at ``state``."""
        ...


def force_model_source(policy: object) -> ParameterSource | None:
    """The parameter source of a `ForceModel` policy, else None."""
    return policy.parameter_source if isinstance(policy, ForceModel) else None


# -- drivers by name ---------------------------------------------------------------------------
@dataclasses.dataclass
class Driver:
    """What a `CrowdSimulator` needs to be driven by a named crowd model or policy: a crowd model
    (`ParameterSource`, with its force hyperparameters) or a background `Policy`."""

    name: str
    crowd_model: ParameterSource | None = None
    force_config: ForceConfig | None = None
    background_policy: Policy | None = None

    def simulator_kwargs(self) -> dict:
        """The `CrowdSimulator` keywords of this driver."""
        return {
            "crowd_model": self.crowd_model,
            "force_config": self.force_config,
            "background_policy": self.background_policy,
        }


#: A factory turns the full name (``"lstm:<checkpoint>"``), the scene and the configuration into a
#: `Driver`.
DriverFactory = Callable[[str, Scene, CrowdConfig], Driver]


def _force_model(name: str, scene: Scene, config: CrowdConfig) -> Driver:
    from nsp_env.crowd_models import make_crowd_model

    crowd_model, force_config = make_crowd_model(name, scene, config)
    return Driver(name, crowd_model=crowd_model, force_config=force_config)


#: name -> (factory, whether it takes ``name:<argument>``). A factory given as "module:function"
#: is imported when first used (as gymnasium's registry does): the policies of the top-level
#: ``policies`` package build on this module, so it names them instead of importing them.
_REGISTRY: dict[str, tuple[str | DriverFactory, bool]] = {
    "nsp": (_force_model, True),
    "sf25": (_force_model, False),
    "sf50": (_force_model, False),
    "cv": ("policies.drivers:constant_velocity", False),
    "orca": ("policies.drivers:orca", False),
    "lstm": ("policies.drivers:lstm_predictor", True),
}
#: Any other ``module:callable``: a user's trajectory predictor.
_USER_PREDICTOR = "policies.drivers:user_predictor"
#: The names that are crowd models (force models, closed loop only).
FORCE_MODELS = ("nsp", "sf25", "sf50")


def driver_names() -> tuple[str, ...]:
    """The registered names (``nsp`` and ``lstm`` also take ``:<checkpoint>``)."""
    return tuple(_REGISTRY)


def register_driver(name: str, factory: str | DriverFactory, with_argument: bool = False) -> None:
    """Make ``name`` (and ``name:<argument>`` when ``with_argument``) a driver name."""
    if not name or ":" in name:
        raise ConfigError(f"a driver name is a word without ':', got {name!r}")
    _REGISTRY[name] = (factory, with_argument)


def is_force_model(name: str) -> bool:
    """Whether ``name`` is a crowd model (``nsp``, ``nsp:<checkpoint>``, ``sf25``, ``sf50``)."""
    return name in FORCE_MODELS or name.startswith("nsp:")


def _unknown(name: str) -> ConfigError:
    return ConfigError(
        f"unknown crowd model or policy {name!r}; choose one of {', '.join(_REGISTRY)}, "
        "nsp:<checkpoint>, lstm:<checkpoint> or module:callable"
    )


def _factory(name: str) -> str | DriverFactory:
    base, colon, _ = name.partition(":")
    if base in _REGISTRY:
        factory, with_argument = _REGISTRY[base]
        if colon and not with_argument:
            raise _unknown(name)
        return factory
    if colon and base:
        return _USER_PREDICTOR
    raise _unknown(name)


def check_driver_name(name: str) -> None:
    """Raise `ConfigError` unless ``name`` is registered or an importable ``module:callable``."""
    if _factory(name) is _USER_PREDICTOR:
        user_callable(name)


def make_driver(name: str, scene: Scene, config: CrowdConfig) -> Driver:
    """The crowd model or background policy that makes every agent follow ``name``: ``nsp``,
    ``nsp:<checkpoint>``, ``sf25``, ``sf50``, ``cv``, ``orca``, ``lstm``, ``lstm:<checkpoint>``,
    a `register_driver` name, or ``module:callable`` (a predictor wrapped in a
    `policies.PredictorPolicy`)."""
    if not isinstance(name, str):
        raise TypeError(f"a driver name is a string, got {type(name).__name__}")
    factory = _factory(name)
    if isinstance(factory, str):
        factory = user_callable(factory, "driver factory")
    return factory(name, scene, config)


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
