"""Mean and 95 % confidence interval of a metric over episodes: Student t for continuous
metrics, Wilson score for rates (0/1 per episode)."""

from __future__ import annotations

import math
from collections.abc import Iterable


def _finite(values: Iterable[float]) -> list[float]:
    return [float(v) for v in values if math.isfinite(float(v))]


def _check(confidence: float) -> None:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def mean_interval(values: Iterable[float], confidence: float = 0.95) -> dict[str, float | int]:
    """``{"mean", "low", "high", "n"}`` over the finite values: the sample mean and the Student
    t interval mean +- t_{(1 + c) / 2, n - 1} s / sqrt(n) (s the sample standard deviation).

    NaN (undefined, e.g. the time to goal of a failed episode) and inf (unbounded, e.g. no
    approach to any human) values are left out and counted out of ``n``; with n = 0 everything
    is NaN, with n = 1 the interval is NaN.
    """
    _check(confidence)
    finite = _finite(values)
    n = len(finite)
    if n == 0:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    mean = sum(finite) / n
    if n == 1:
        return {"mean": mean, "low": math.nan, "high": math.nan, "n": 1}
    from scipy.stats import t

    std = math.sqrt(sum((v - mean) ** 2 for v in finite) / (n - 1))
    half = float(t.ppf((1 + confidence) / 2, n - 1)) * std / math.sqrt(n)
    return {"mean": mean, "low": mean - half, "high": mean + half, "n": n}


def rate_interval(values: Iterable[float], confidence: float = 0.95) -> dict[str, float | int]:
    """``{"mean", "low", "high", "n"}`` of a rate (values 0 or 1): the share p and the Wilson
    score interval (p + z^2 / 2n +- z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n),
    z = Phi^-1((1 + c) / 2). Unlike the t interval it stays inside [0, 1] and is not empty
    when every episode agrees."""
    _check(confidence)
    finite = _finite(values)
    if any(v not in (0.0, 1.0) for v in finite):
        raise ValueError("rate_interval takes 0/1 values per episode; use mean_interval")
    n = len(finite)
    if n == 0:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    from scipy.stats import norm

    p = sum(finite) / n
    z = float(norm.ppf((1 + confidence) / 2))
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return {"mean": p, "low": max(0.0, centre - half), "high": min(1.0, centre + half), "n": n}
