"""Checks of the arguments an env, simulator or ``reset`` call accepts: types, ranges, bounds.

Every refusal is a `nsp_env.errors.ConfigError` that names the argument, quotes a bounded
excerpt of the bad value and says what is accepted (docs/errors.md, "Arguments").
"""

from __future__ import annotations

import difflib
import inspect
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from nsp_env.errors import ConfigError, excerpt

#: Seeds ``reset`` accepts: 0 <= seed < 2**64, torch.Generator's range (gymnasium's rule, a
#: non-negative int, with torch's upper end; -1 would alias 2**64 - 1 there).
SEED_LIMIT = 2**64
#: Largest start speed a reset may give, m/s (pedestrians walk at 1.3 and sprint at ~10).
MAX_START_SPEED_MPS = 50.0


def is_integer(value: Any) -> bool:
    """A Python or numpy integer, not a bool (``True`` as a count or a seed is a mistake)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_seed(seed: Any) -> int | None:
    """``seed`` as an int, or None; a `ConfigError` unless None or an integer in [0, 2**64)."""
    if seed is None:
        return None
    if not is_integer(seed):
        raise ConfigError(
            f"seed must be None or an integer 0 <= seed < 2**64, got {excerpt(seed)} "
            f"({type(seed).__name__}); pass int(seed) if you meant that number"
        )
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ConfigError(
            f"seed must be None or an integer 0 <= seed < 2**64 (gymnasium's rule, torch's "
            f"range), got {excerpt(int(seed))}"
        )
    return int(seed)


def check_count(value: Any, name: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum``; floats (even 2.0), bools and strings are refused."""
    if not is_integer(value):
        raise ConfigError(
            f"{name} must be an integer >= {minimum}, got {excerpt(value)} ({type(value).__name__})"
        )
    if int(value) < minimum:
        bound = f"at least {minimum}" if minimum else ">= 0"  # the messages docs/errors.md shows
        raise ConfigError(f"{name} must be {bound}, got {int(value)}")
    return int(value)


def check_options(options: Any) -> dict[str, Any]:
    """``reset``'s ``options`` as a dict: None or a mapping with string keys."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ConfigError(
            f"reset options must be None or a dict such as {{'positions_px': ...}}, got "
            f"{excerpt(options)} ({type(options).__name__})"
        )
    return dict(options)


def check_keywords(
    function: Callable, given: Mapping[str, Any], aliases: Mapping[str, str] | None = None
) -> None:
    """Refuse keywords ``function`` does not take, with a "did you mean" (``num_agents``)."""
    accepted = [
        p.name
        for p in inspect.signature(function).parameters.values()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"
    ]
    unknown = [k for k in given if k not in accepted]
    if not unknown:
        return
    hints = []
    for key in unknown[:5]:
        close = (aliases or {}).get(key) or next(
            iter(difflib.get_close_matches(key, accepted, n=1)), None
        )
        hints.append(f"{excerpt(key)}" + (f" (did you mean {close!r}?)" if close else ""))
    name = getattr(function, "__qualname__", "the constructor").split(".")[0]
    raise ConfigError(
        f"{name} got unknown arguments {', '.join(hints)}; it accepts {', '.join(accepted)}"
    )


def as_coordinates(value: Any, name: str, device: torch.device) -> Tensor:
    """A real numeric array as a float32 tensor; strings, objects, bools, complex refused."""
    if isinstance(value, Tensor):
        value = value.detach().cpu()
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError):  # ragged nested sequences
        raw = None
    if raw is None or raw.dtype.kind not in "iuf":
        kind = "ragged" if raw is None else f"{raw.dtype} dtype"
        raise ConfigError(
            f"{name} must be a real numeric array (pixels), got {excerpt(value)} ({kind})"
        )
    return torch.as_tensor(raw, dtype=torch.float32, device=device)


def check_inside(points: Tensor, name: str, width: int, height: int) -> None:
    """Refuse coordinates further than one map size outside the ``width x height`` px map.

    Dataset goals and histories may lie a little off the map (tracks leave the frame), so the
    bound is the map grown by its own size on every side, not the map itself; it keeps every
    distance the physics squares far from float32 overflow."""
    x, y = points[..., 0], points[..., 1]
    outside = (x < -width) | (x > 2 * width) | (y < -height) | (y > 2 * height)
    if bool(outside.any()):
        bad = points[outside][0].tolist()
        raise ConfigError(
            f"{name} has {int(outside.sum())} points far outside the {width} x {height} px map, "
            f"e.g. ({bad[0]:.4g}, {bad[1]:.4g}); coordinates are pixels of the map and must lie "
            f"in [-{width}, {2 * width}] x [-{height}, {2 * height}] (the map grown by its size)"
        )


def check_speeds(velocity: Tensor, name: str, metres_per_pixel: float) -> None:
    """Refuse start speeds above `MAX_START_SPEED_MPS`."""
    limit = MAX_START_SPEED_MPS / metres_per_pixel
    speed = torch.linalg.vector_norm(velocity.double(), dim=-1)  # float32 squares overflow
    if bool((speed > limit).any()):
        raise ConfigError(
            f"{name} has speeds up to {float(speed.max()) * metres_per_pixel:.4g} m/s; start "
            f"velocities are px/s and must stay under {MAX_START_SPEED_MPS:g} m/s "
            f"({limit:.4g} px/s on this map)"
        )


def check_indices(values: Iterable[Any], name: str) -> list[int]:
    """A sequence of integer indices; a float or a string among them is refused."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise ConfigError(
            f"{name} must be None, an integer k or a list of agent indices, got "
            f"{excerpt(values)} ({type(values).__name__})"
        )
    items = list(values)
    bad = [v for v in items if not is_integer(v)]
    if bad:
        raise ConfigError(f"{name} indices must be integers, got {excerpt(bad)}")
    return [int(v) for v in items]
