"""The density experiment: protocol bookkeeping and determinism."""

from __future__ import annotations

import pytest

from nsp_env.experiments.density import DensityProtocol, run_density_cell, summarise


def test_cell_is_deterministic_and_counts_intervals() -> None:
    a = run_density_cell("corridor", 30, "sf25", seed=1)
    b = run_density_cell("corridor", 30, "sf25", seed=1)
    c = run_density_cell("corridor", 30, "sf25", seed=2)
    assert a["rates_percent"] == b["rates_percent"]
    assert a["colliding_pairs"] == b["colliding_pairs"]
    assert len(a["rates_percent"]) == 3
    assert a["agents_scored"][0] == 30  # nobody has crossed the corridor within 8 s
    for rate, pairs, n in zip(
        a["rates_percent"], a["colliding_pairs"], a["agents_scored"], strict=True
    ):
        assert rate == pytest.approx(100.0 * pairs / (n * (n - 1) / 2), rel=1e-6)
    assert c["seed"] == 2 and len(c["rates_percent"]) == 3


def test_summary_mean_and_spread() -> None:
    cells = [
        {
            "scene": "s",
            "agents": 10,
            "model": "m",
            "rates_percent": [1.0, 2.0, 3.0],
            "avg_percent": 2.0,
        },
        {
            "scene": "s",
            "agents": 10,
            "model": "m",
            "rates_percent": [3.0, 2.0, 1.0],
            "avg_percent": 2.0,
        },
    ]
    (row,) = summarise(cells)
    assert row["mean_percent"] == [2.0, 2.0, 2.0, 2.0]
    assert row["std_percent"] == [1.0, 0.0, 1.0, 0.0]


def test_protocol_defaults_follow_the_paper() -> None:
    p = DensityProtocol()
    assert p.duration_s == 30.0 and p.intervals_s == (0.0, 4.0, 8.0)
    assert p.interval_frames == 20 and p.scored_frames == 12
