"""A shorter soak run (benchmarks/soak.py) per built-in scene: 1500 steps of 200 respawning agents
under the shipped NSP crowd. No NaN / inf, discs stay off obstacle pixels, memory stays flat."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from nsp_env.scenes import BUILTIN_SCENES

SOAK = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"
STEPS, AGENTS, WARMUP = 1500, 200, 500


def load_soak():
    spec = importlib.util.spec_from_file_location("soak", SOAK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("scene", list(BUILTIN_SCENES))
def test_soak(scene: str) -> None:
    row = load_soak().soak_scene(scene, STEPS, AGENTS, "nsp", seed=0, warmup=WARMUP, progress=False)
    assert row["steps"] == STEPS and row["positions_checked"] == STEPS * AGENTS
    assert row["nonfinite_steps"] == 0, row
    assert row["arrivals"] > 0  # the crowd walks and respawns
    assert row["obstacle_fraction"] < 1e-3, row  # < 0.1 % of positions on obstacle pixels
    assert row["rss_end_mb"] - row["rss_warm_mb"] < 50, row  # no leak after the warm-up
