"""CI smoke test of examples/sb3_vector_crowdnav.py (SB3 PPO through CrowdNavVectorEnv)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "sb3_vector_crowdnav.py"


def test_sb3_vector_example_smoke(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    spec = importlib.util.spec_from_file_location("sb3_vector_crowdnav", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    result = example.main(["--smoke", "--out", str(tmp_path)])
    assert result["timesteps"] >= 256
    assert result["episodes"] >= 4
    assert 0.0 <= result["success_rate"] <= 1.0
    assert 0.0 <= result["episodes_with_contact"] <= 1.0
    assert json.loads((tmp_path / "results.json").read_text()) == result
    assert (tmp_path / "ppo_crowdnav_vec.zip").stat().st_size > 0


def test_torchrl_vector_example_smoke(tmp_path: Path) -> None:
    pytest.importorskip("torchrl")
    path = EXAMPLE.parent / "torchrl_vector_crowdnav.py"
    spec = importlib.util.spec_from_file_location("torchrl_vector_crowdnav", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    summary = example.main(["--smoke", "--out", str(tmp_path)])
    assert [row["env_steps"] for row in summary["history"]] == [32, 64]
    assert (tmp_path / "policy.pt").stat().st_size > 0
