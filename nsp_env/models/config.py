"""Hyperparameters of an NSP-SFM model, recorded in every checkpoint (spec 2, 4, 9.6)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from nsp_env.models.dict_config import DictConfig
from nsp_env.physics.config import ForceConfig

# Spec 9.6: the bounds tau = a_tau sigmoid(.) + b_tau and k = a_k sigmoid(.) + b_k per dataset.
_BOUNDS: dict[str, dict[str, float]] = {
    "sdd": {"tau_b": 0.4, "k_a": 100.0, "r_col": 100.0, "r_env": 50.0, "lambda_weak": 0.2},
    "eth": {"tau_b": 0.1, "k_a": 50.0, "r_col": 75.0, "r_env": 50.0, "lambda_weak": 0.0},
    "hotel": {"tau_b": 0.1, "k_a": 50.0, "r_col": 75.0, "r_env": 50.0, "lambda_weak": 0.0},
    "univ": {"tau_b": 2.2, "k_a": 50.0, "r_col": 75.0, "r_env": 50.0, "lambda_weak": 0.0},
    "zara1": {"tau_b": 1.6, "k_a": 50.0, "r_col": 75.0, "r_env": 75.0, "lambda_weak": 0.0},
    "zara2": {"tau_b": 1.4, "k_a": 50.0, "r_col": 75.0, "r_env": 75.0, "lambda_weak": 0.0},
}


@dataclasses.dataclass(frozen=True)
class NSPConfig(DictConfig):
    """Everything that fixes the architecture and the physics of an NSP-SFM model.

    Attributes:
        dataset: the spec 9.6 column ("sdd", "eth", "hotel", "univ", "zara1", "zara2").
        units: length unit of positions the model was trained on ("px": image pixels).
        dt: time step, s.
        tau_a, tau_b: tau = tau_a sigmoid(NN) + tau_b, s.
        k_a, k_b: k_nj = k_a sigmoid(NN) + k_b, px/s^2.
        r_col: neighbour radius and potential length scale, px.
        omega: half-angle of the neighbour view cone, rad.
        max_neighbours: nearest neighbours kept per agent.
        r_env: view box side for F_env, px.
        lambda_weak: weight of weakly repulsive pixels.
        k_env_init: initial k_env, px^2/s^2.
        embed_dim, hidden_dim, code_dim: state embedding (64), LSTM (256) and code (16) widths.
        decoder_dims: hidden widths of the tau / k decoders (512, 256, 512).
        obs_len, pred_len: observed (8) and predicted (12) frames of a window.
        cvae_latent_dim, cvae_sigma, cvae_data_scale: the CVAE's z size (16), its test-time
            standard deviation (1.3) and the position scale of its inputs (0.005).
        collision_logit_init: initial bias of the k decoder's output. At -4, k_nj starts near
            k_a sigmoid(-4) = 1.8 px/s^2 (SDD): stage 2 starts from the stage-1 dynamics and
            learns repulsion where it helps, instead of from k = k_a / 2 = 50 px/s^2, which
            makes every rollout worse than goal attraction alone. (The NSP release's initial
            weights come from a file no script creates.)
    """

    dataset: str = "sdd"
    units: str = "px"
    dt: float = 0.4
    tau_a: float = 1.0
    tau_b: float = 0.4
    k_a: float = 100.0
    k_b: float = 0.0
    r_col: float = 100.0
    omega: float = math.pi / 3
    max_neighbours: int = 25
    r_env: float = 50.0
    lambda_weak: float = 0.2
    k_env_init: float = 65.0
    embed_dim: int = 64
    hidden_dim: int = 256
    code_dim: int = 16
    decoder_dims: tuple[int, ...] = (512, 256, 512)
    obs_len: int = 8
    pred_len: int = 12
    cvae_latent_dim: int = 16
    cvae_sigma: float = 1.3
    cvae_data_scale: float = 0.005
    collision_logit_init: float = -4.0

    @classmethod
    def for_dataset(cls, dataset: str, **overrides: Any) -> NSPConfig:
        """The paper's hyperparameters for a dataset column of spec table 9.6."""
        if dataset not in _BOUNDS:
            raise ValueError(f"unknown dataset {dataset!r}; known: {', '.join(_BOUNDS)}")
        return cls(dataset=dataset, **{**_BOUNDS[dataset], **overrides})

    def force_config(self, **overrides: Any) -> ForceConfig:
        """The physics hyperparameters as a `ForceConfig`."""
        base = dict(
            dt=self.dt,
            r_col=self.r_col,
            omega=self.omega,
            max_neighbours=self.max_neighbours,
            r_env=self.r_env,
            lambda_weak=self.lambda_weak,
        )
        return ForceConfig(**{**base, **overrides})


#: Ranges a checkpoint's config must respect (`check_config`): wide enough for any model this
#: code trains (the paper's values sit in the middle), narrow enough that no header can make
#: the loader allocate gigabytes or the physics divide by zero.
_FLOAT_RANGES: dict[str, tuple[float, float, bool]] = {  # (low, high, low end included)
    "dt": (0.0, 10.0, False),
    "tau_a": (0.0, 1e3, True),
    "tau_b": (0.0, 1e3, False),
    "k_a": (0.0, 1e6, True),
    "k_b": (0.0, 1e6, True),
    "r_col": (0.0, 1e5, False),
    "omega": (0.0, math.pi, False),
    "r_env": (0.0, 1e3, False),
    "lambda_weak": (0.0, 1.0, True),
    "k_env_init": (0.0, 1e6, True),
    "cvae_sigma": (0.0, 1e3, False),
    "cvae_data_scale": (0.0, 1e3, False),
    "collision_logit_init": (-100.0, 100.0, True),
}
_INT_RANGES: dict[str, tuple[int, int]] = {
    "max_neighbours": (1, 1024),
    "embed_dim": (1, 4096),
    "hidden_dim": (1, 4096),
    "code_dim": (1, 4096),
    "cvae_latent_dim": (1, 4096),
    "obs_len": (2, 100),
    "pred_len": (1, 100),
}
_UNITS = ("px", "m")


def check_config(config: NSPConfig) -> None:
    """Raise ValueError naming the first field of ``config`` of the wrong type or range
    (NaN, a string for a number, a bool for an int, an unknown dataset, a 10^6-wide layer)."""

    def bad(name: str, value: Any, want: str) -> ValueError:
        shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
        return ValueError(f"{name} = {shown} ({type(value).__name__}); expected {want}")

    if config.dataset not in _BOUNDS:
        raise bad("dataset", config.dataset, f"one of {', '.join(_BOUNDS)}")
    if config.units not in _UNITS:
        raise bad("units", config.units, f"one of {', '.join(_UNITS)}")
    for name, (low, high, closed) in _FLOAT_RANGES.items():
        value = getattr(config, name)
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not ok or not math.isfinite(value) or not (low <= value <= high):
            raise bad(name, value, f"a finite number in {'[' if closed else '('}{low}, {high}]")
        if not closed and value == low:
            raise bad(name, value, f"a number > {low}")
    widths = dict(_INT_RANGES)
    values = {name: getattr(config, name) for name in _INT_RANGES}
    dims = config.decoder_dims
    if not isinstance(dims, tuple) or not 1 <= len(dims) <= 8:
        raise bad("decoder_dims", dims, "a list of 1 to 8 layer widths")
    for i, width in enumerate(dims):
        widths[f"decoder_dims[{i}]"] = (1, 4096)
        values[f"decoder_dims[{i}]"] = width
    for name, (low, high) in widths.items():
        value = values[name]
        if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
            raise bad(name, value, f"an integer in [{low}, {high}]")
