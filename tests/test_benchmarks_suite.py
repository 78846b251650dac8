"""Smoke runs of the benchmark suite (``python -m benchmarks``): it runs, prints, writes JSON."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str, tmp_path: Path) -> dict:
    out = tmp_path / "bench.json"
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks", *args, "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(out.read_text()) | {"stdout": result.stdout}


def test_step_section_reports_every_config(tmp_path):
    report = _run(
        "--sections",
        "step",
        "--agents",
        "50",
        "--envs",
        "2",
        "--models",
        "sf25",
        "nsp",
        "nsp-bf16",
        tmp_path=tmp_path,
    )
    rows = report["step"]
    assert [(r["model"], r["N"], r["B"]) for r in rows] == [
        ("sf25", 50, 1),
        ("nsp", 50, 1),
        ("nsp-bf16", 50, 1),
        ("sf25", 200, 2),
        ("nsp", 200, 2),
        ("nsp-bf16", 200, 2),
    ]
    for row in rows:
        assert "error" not in row, row
        assert 0 < row["physics_ms"] < 1e4 and 0 < row["simulator_ms"] < 1e4
        assert row["peak_rss_mb"] > 50  # a real child process with torch loaded
        if row["model"] == "sf25":  # no networks, no floor
            assert "floor_ms" not in row
        else:
            assert row["floor_ms"] > 0 and row["floor_mean_ms"] > row["floor_ms"]
            ratio = row["simulator_ms"] / row["floor_ms"]
            assert row["x_floor_simulator"] == pytest.approx(ratio, abs=0.01)
    assert "|    model |" in report["stdout"] and "x sim" in report["stdout"]
    # The host line names the CPU, the threads, torch and the matmul peak the floor uses.
    assert f"2 threads, torch {report['torch']}" in report["stdout"]
    assert report["matmul"]["peak_gflops"] > 0 and "GFLOP/s" in report["stdout"]


def test_floor_counts_the_networks_multiply_adds():
    from benchmarks.floor import floor_ms, nsp_macs
    from nsp_env.models.config import NSPConfig
    from nsp_env.models.networks import NSPModel

    model = NSPModel(NSPConfig())
    # Per agent: 2 x (4*64 + (64 + 256)*1024 + 256*16) encoders, 2*64 + 64*256 + 256*16
    # destination, 32*512 + 512*256 + 256*512 + 512 tau decoder; per pair 4*64 + 64*256 +
    # 256*16 neighbour MLP and the same decoder.
    assert nsp_macs(model, 1, 0) == 963_712
    assert nsp_macs(model, 0, 1) == 299_776
    # The warm-up's 7 extra LSTM steps in 12 add half a step of both encoders' embedding + cell.
    assert nsp_macs(model, 12, 0, 1.5) - nsp_macs(model, 12, 0) == 6 * 2 * (256 + 327_680)
    assert floor_ms(1e9, 200.0) == pytest.approx(10.0)


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("jupedsim") is None, reason="jupedsim not installed (extra: bench)"
)
def test_peers_section_runs_jupedsim(tmp_path):
    report = _run("--sections", "peers", "--agents", "50", tmp_path=tmp_path)
    peers = [r for r in report["peers"] if r.get("peer") == "JuPedSim SFM"]
    assert peers and peers[0]["N"] == 50 and peers[0]["ms_per_0.4s"] > 0


def test_benchmark_scenario_is_the_same_for_everyone():
    from benchmarks import scenario

    start, goal = scenario.starts_and_goals(200)
    mask = scenario.obstacle_mask(200)
    assert mask.shape == (1000, 1000)
    assert not mask[start[:, 1].astype(int), start[:, 0].astype(int)].any()
    assert not mask[goal[:, 1].astype(int), goal[:, 0].astype(int)].any()
    # Starts never overlap (JuPedSim refuses overlapping agents): >= 1.0 m apart.
    gaps = np.linalg.norm(start[:, None] - start[None], axis=-1) + 1e9 * np.eye(200)
    assert gaps.min() * scenario.METRES_PER_PIXEL >= 1.0 - 1e-9


def test_env_steps_measures_every_api() -> None:
    from benchmarks.env_steps import APIS, measure_env_steps

    for api in APIS:
        row = measure_env_steps(api, "sf25", n_envs=2, min_seconds=0.0, min_steps=3)
        assert row["api"] == api and row["steps"] >= 3
        assert row["B"] == (1 if api == "single" else 2)
        assert row["env_steps_per_s"] > 0
