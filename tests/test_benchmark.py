"""`nsp-env benchmark`: metrics by hand, the CLI with a user's predictor, ADE/FDE on data."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from nsp_env.cli import main
from nsp_env.experiments.benchmark import benchmark_cell, speed_summary, wasserstein1


def user_predictor(history: torch.Tensor) -> torch.Tensor:
    """A user's predictor (history [N, 8, 2] -> [N, 12, 2]): constant velocity at half speed."""
    step = (history[:, -1:] - history[:, -2:-1]) / 2
    return history[:, -1:] + step * torch.arange(1, 13, dtype=history.dtype).view(1, -1, 1)


def test_wasserstein_and_speed_summary_by_hand() -> None:
    assert wasserstein1(np.array([0.0, 1.0]), np.array([1.0, 2.0])) == pytest.approx(1.0)
    assert wasserstein1(np.arange(10.0), np.arange(10.0)) == 0.0
    s = speed_summary(np.array([1.0, 1.0, 3.0, 3.0]), np.array([1.0, 1.0, 3.0, 3.0]))
    assert s["speed_mean"] == 2.0 and s["speed_std"] == 1.0 and s["speed_w1"] == 0.0
    assert speed_summary(np.array([1.0]), None)["speed_w1"] is None


def test_closed_loop_cell_metrics_are_sane() -> None:
    cell = {"kind": "benchmark", "scene": "corridor", "agents": 12, "seed": 0, "policy": "sf25"}
    r = benchmark_cell({**cell, "mode": "closed", "duration_s": 20.0})
    assert 0.0 <= r["goal_success"] <= 1.0
    assert r["run_collision_rate_percent"] >= 0 and len(r["interval_rates_percent"]) == 3
    assert r["min_distance_m"] <= r["mean_closest_m"]
    assert r["path_ratio"] is None or r["path_ratio"] >= 1.0 - 1e-6
    if r["goal_success"] > 0:
        assert 0 < r["time_to_goal_s"] <= 20.0
    assert 0 < r["speed_mean"] < 3.0 and r["speed_p10"] <= r["speed_p50"] <= r["speed_p90"]
    assert r == {**benchmark_cell({**cell, "mode": "closed", "duration_s": 20.0}),
                 "wall_s": r["wall_s"]}  # fmt: skip


def test_benchmark_cli_with_a_user_predictor(tmp_path: Path, capsys) -> None:
    name = f"{__name__}:user_predictor"
    argv = ["benchmark", "--scene", "corridor", "--agents", "10", "--seeds", "2"]
    argv += ["--policy", "sf25", name, "--mode", "closed", "open", "--duration", "8"]
    argv += ["--crowd", "sf25", "--out", str(tmp_path), "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert f"| corridor | 10 | {name} | open |" in out
    assert f"| corridor | 10 | {name} | closed |" in out
    assert "| corridor | 10 | sf25 | closed |" in out
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert [(r["policy"], r["mode"]) for r in rows] == [
        ("sf25", "closed"), (name, "closed"), (name, "open")
    ]  # fmt: skip
    assert all(r["seeds"] == "2" for r in rows)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert len(manifest["cells"]) == 6 and manifest["versions"]["nsp_env"]
    assert len(list((tmp_path / "cells").glob("*.json"))) == 6
    # Run again: everything cached.
    assert main(argv) == 0
    assert "0 cells computed, 6 cached" in capsys.readouterr().out


def test_benchmark_rejects_unknown_policy() -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["benchmark", "--scene", "corridor", "--policy", "nope", "--no-progress"])
    assert exit_info.value.code == 2


@pytest.mark.data
def test_ade_fde_on_dataset_windows(data_root: Path) -> None:
    cell = {"kind": "benchmark", "scene": "sdd/coupa_0", "agents": 1, "seed": 0, "policy": "cv"}
    cell["max_windows"] = 6
    cell["data_root"] = str(data_root)
    opened = benchmark_cell({**cell, "mode": "data-open"})
    closed = benchmark_cell({**cell, "mode": "data-closed"})
    assert opened["dataset_windows"] == 6 and opened["dataset_agents"] > 6
    assert math.isfinite(opened["ade_px"]) and opened["fde_px"] >= opened["ade_px"] * 0.5
    # Constant velocity in the simulator (neighbours replayed, soft walls) is the open-loop CV.
    assert closed["ade_px"] == pytest.approx(opened["ade_px"], rel=1e-3)
    assert closed["fde_px"] == pytest.approx(opened["fde_px"], rel=1e-3)
    assert opened["speed_w1"] is not None
    assert opened["ade_m"] == pytest.approx(opened["ade_px"] * 0.027995674, rel=1e-5)


def test_closed_loop_intervals_match_the_density_experiment() -> None:
    from nsp_env.experiments.density import run_density_cell

    cell = {"kind": "benchmark", "scene": "corridor", "agents": 16, "seed": 1, "policy": "sf25"}
    r = benchmark_cell({**cell, "mode": "closed", "duration_s": 30.0})
    d = run_density_cell("corridor", 16, "sf25", seed=1)
    assert r["interval_rates_percent"] == pytest.approx(d["rates_percent"], rel=1e-6)
    assert r["collision_rate_percent"] == pytest.approx(d["avg_percent"], rel=1e-6)
