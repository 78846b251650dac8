"""Mean and 95 % confidence interval of a metric over episodes (Student t)."""

from __future__ import annotations

import math
from collections.abc import Iterable


def mean_interval(values: Iterable[float], confidence: float = 0.95) -> dict[str, float | int]:
    """``{"mean", "low", "high", "n"}`` over the finite values: the sample mean and the Student
    t interval mean +- t_{(1 + c) / 2, n - 1} s / sqrt(n) (s the sample standard deviation).

    NaN (undefined, e.g. the time to goal of a failed episode) and inf (unbounded, e.g. no
    approach to any human) values are left out and counted out of ``n``; with n = 0 everything
    is NaN, with n = 1 the interval is NaN.
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    finite = [float(v) for v in values if math.isfinite(float(v))]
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
