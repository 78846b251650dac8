"""CI smoke test of examples/sb3_crowdnav.py on a tiny budget (SB3 PPO directly on the env)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "sb3_crowdnav.py"


def load_example():
    spec = importlib.util.spec_from_file_location("sb3_crowdnav", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sb3_crowdnav_example_tiny_budget(tmp_path: Path, capsys) -> None:
    pytest.importorskip("stable_baselines3")
    example = load_example()
    summary = example.main(["--smoke", "--out", str(tmp_path)])
    for name in ("learning_curve.png", "results.json", "results.md", "ppo_crowdnav.zip"):
        assert (tmp_path / name).stat().st_size > 0, name
    results = summary["results"]
    assert json.loads((tmp_path / "results.json").read_text())["results"] == results
    assert {"PPO", "social-force agent (sf25)"} <= set(results)
    for r in filter(None, results.values()):
        assert r["episodes"] == 2
        assert 0.0 <= r["success_rate"] <= 1.0 and 0.0 <= r["collision_rate"] <= 1.0
    out = capsys.readouterr().out
    assert "| agent | success rate | collision rate | mean time to goal (s) |" in out
    assert "| PPO |" in out
