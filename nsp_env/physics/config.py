"""Hyperparameters of the NSP-SFM force model (paper supplement, spec table 9.6)."""

from __future__ import annotations

import dataclasses
import math

from nsp_env.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class ForceConfig:
    """Fixed hyperparameters of the three forces, in the scene's pixel units.

    Attributes:
        dt: integration time step Delta t, s (NSP: 0.4 s, 2.5 fps).
        r_col: neighbourhood radius and potential length scale r_col, px.
        omega: half-angle omega of the view cone for neighbours, rad (pi/3: +-60 degrees).
        max_neighbours: at most this many nearest neighbours per agent (NSP code: 25).
        r_env: side of the square view box for environment repulsion r_env, px.
        lambda_weak: weight lambda_weak of weakly repulsive (lawn) pixels.
        min_env_distance: distances to an obstacle centroid below this are raised to it, px;
            bounds k_env / d when an agent stands on the centroid.
        max_desired_speed: optional cap on |v_des|, px/s (None: the paper's uncapped form).
    """

    dt: float = 0.4
    r_col: float = 100.0
    omega: float = math.pi / 3
    max_neighbours: int = 25
    r_env: float = 50.0
    lambda_weak: float = 0.2
    min_env_distance: float = 1.0
    max_desired_speed: float | None = None

    def __post_init__(self) -> None:
        for name in ("dt", "r_col", "r_env", "min_env_distance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"ForceConfig.{name} must be a positive number, got {value}")
        if not 0 < self.omega <= math.pi:
            raise ConfigError(f"ForceConfig.omega is a half-angle in (0, pi], got {self.omega}")
        if self.max_neighbours < 1:
            raise ConfigError("ForceConfig.max_neighbours must be at least 1")
        if self.lambda_weak < 0:
            raise ConfigError("ForceConfig.lambda_weak must be non-negative")


# Spec 9.6: per dataset column. Values in the pixel space the models were trained in.
_HYPERPARAMETERS: dict[str, dict[str, float]] = {
    "sdd": {"r_col": 100.0, "r_env": 50.0, "lambda_weak": 0.2},
    "eth": {"r_col": 75.0, "r_env": 50.0, "lambda_weak": 0.0},
    "hotel": {"r_col": 75.0, "r_env": 50.0, "lambda_weak": 0.0},
    "univ": {"r_col": 75.0, "r_env": 50.0, "lambda_weak": 0.0},
    "zara1": {"r_col": 75.0, "r_env": 75.0, "lambda_weak": 0.0},
    "zara2": {"r_col": 75.0, "r_env": 75.0, "lambda_weak": 0.0},
}


def force_config_for(hyperparameter_set: str, **overrides: float) -> ForceConfig:
    """The paper's `ForceConfig` for a dataset column of table 9.6 ("sdd", "eth", ...)."""
    try:
        base = _HYPERPARAMETERS[hyperparameter_set]
    except KeyError:
        known = ", ".join(sorted(_HYPERPARAMETERS))
        raise ConfigError(
            f"unknown hyperparameter set {hyperparameter_set!r}; known: {known}"
        ) from None
    return ForceConfig(**{**base, **overrides})
