"""CI smoke tests of the multi-agent RL examples on a tiny budget (each a subprocess, < 60 s).

* examples/sb3_supersuit.py: SB3 PPO through SuperSuit (black death, vector env);
* examples/rl_cross_the_crowd.py: the full example (learning curve, comparison table);
* examples/rllib_parallel.py: RLlib's ParallelPettingZooEnv (skipped without ray[rllib]);
* examples/torchrl_pettingzoo.py: TorchRL's PettingZooWrapper (skipped without torchrl).

Plus fast checks of `RLCrowd`, the env wrapper the examples share.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run_example(name: str, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=EXAMPLES.parent,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def load_sb3_supersuit():
    spec = importlib.util.spec_from_file_location("sb3_supersuit", EXAMPLES / "sb3_supersuit.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sb3_supersuit_example_tiny_budget(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("supersuit")
    proc = run_example("sb3_supersuit.py", "--smoke", "--out", str(tmp_path))
    for name in ("ppo_shared.zip", "vecnormalize.pkl", "learning_curve.png", "results.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    summary = json.loads((tmp_path / "results.json").read_text())
    r = summary["results"]["PPO (shared)"]
    assert r["episodes"] == 1 and r["agent_episodes"] == 4
    assert 0.0 <= r["success_rate"] <= 1.0 and 0.0 <= r["collision_rate"] <= 1.0
    assert "background crowd model: " in proc.stdout
    assert "| PPO (shared) |" in proc.stdout


def test_rl_cross_the_crowd_example_tiny_budget(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("supersuit")
    proc = run_example("rl_cross_the_crowd.py", "--smoke", "--out", str(tmp_path))
    for name in ("learning_curve.png", "results.md", "results.json", "ppo_shared.zip"):
        assert (tmp_path / name).stat().st_size > 0, name
    summary = json.loads((tmp_path / "results.json").read_text())
    results = summary["results"]
    assert len(results) == 4 and "PPO (shared policy)" in results
    for r in results.values():
        assert r["episodes"] == 1 and r["agent_episodes"] == 4
        assert 0.0 <= r["success_rate"] <= 1.0 and 0.0 <= r["collision_rate"] <= 1.0
    header = "| agents | agent-episodes | success rate | collision rate | mean time to goal (s) "
    assert header in proc.stdout
    assert "| PPO (shared policy) |" in proc.stdout
    background = summary["settings"]["background"]
    assert f"background crowd model: {background}" in proc.stdout
    assert f"| crowd model ({background}) in the simulator |" in proc.stdout


def test_rllib_parallel_example_tiny_budget(tmp_path: Path) -> None:
    pytest.importorskip(
        "ray.rllib",
        reason="ray[rllib] is not installed (optional extra nsp-env[rllib]; rllib pins its own "
        "gymnasium, so it may live in a separate virtual environment)",
    )
    proc = run_example("rllib_parallel.py", "--smoke", "--out", str(tmp_path), timeout=300.0)
    summary = json.loads((tmp_path / "results.json").read_text())
    assert len(summary["history"]) == 1
    assert summary["history"][0]["env_steps"] >= 200
    assert (tmp_path / "checkpoint").is_dir() and any((tmp_path / "checkpoint").iterdir())
    assert "iteration 1:" in proc.stdout


def test_torchrl_pettingzoo_example_tiny_budget(tmp_path: Path) -> None:
    pytest.importorskip(
        "torchrl", reason="torchrl is not installed (optional extra nsp-env[torchrl])"
    )
    proc = run_example("torchrl_pettingzoo.py", "--smoke", "--out", str(tmp_path))
    summary = json.loads((tmp_path / "results.json").read_text())
    assert len(summary["history"]) == 1
    assert np.isfinite(summary["history"][0]["mean_reward_per_agent_step"])
    assert (tmp_path / "policy.pt").stat().st_size > 0
    assert "iteration 1:" in proc.stdout


# -- RLCrowd, the wrapper the examples share ----------------------------------------------------
def test_rl_crowd_scales_actions_and_limits_speed() -> None:
    ex = load_sb3_supersuit()
    env = ex.rl_crowd(scene="crossing", n_agents=6, learned_agents=2, max_steps=20)
    crowd = env.unwrapped
    assert env.action_space("ped_0").low.tolist() == [-1.0, -1.0]
    env.reset(seed=3)
    mpp = crowd.scene.metres_per_pixel
    for _ in range(10):
        _, _, _, _, infos = env.step({a: np.ones(2, np.float32) for a in env.agents})
        assert not any(info["action_clipped"] for info in infos.values())
        speeds = np.linalg.norm(crowd.sim.state.velocity[0, :2].numpy() * mpp, axis=-1)
        assert (speeds <= env.max_speed_mps + 1e-4).all(), speeds
    accel = env.acceleration({"ped_0": np.array([0.5, -0.25])})["ped_0"]
    assert np.abs(accel).max() <= env.a_max + 1e-6


def test_rl_crowd_pickles_by_rebuilding() -> None:
    """SuperSuit's concat_vec_envs_v1 copies the env with cloudpickle."""
    cloudpickle = pytest.importorskip("cloudpickle")
    ex = load_sb3_supersuit()
    env = ex.rl_crowd(scene="crossing", n_agents=6, learned_agents=2, max_steps=20)
    copy = cloudpickle.loads(cloudpickle.dumps(env))
    a, _ = env.reset(seed=1)
    b, _ = copy.reset(seed=1)
    assert copy.unwrapped is not env.unwrapped
    for agent in a:
        np.testing.assert_array_equal(a[agent], b[agent])


def test_supersuit_vec_env_ends_and_resets_episodes() -> None:
    """Black death keeps the width; the episode ends (and resets) when the crowd's does."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("supersuit")
    ex = load_sb3_supersuit()
    make_env = lambda: ex.rl_crowd(scene="crossing", n_agents=6, learned_agents=3, max_steps=8)  # noqa: E731
    venv = ex.make_sb3_vec_env(make_env, n_copies=2, seed=0)
    assert venv.num_envs == 6
    obs = venv.reset()
    assert obs.shape == (6, venv.observation_space.shape[0])
    done_steps = []
    for t in range(20):
        obs, rewards, dones, infos = venv.step(np.zeros((6, 2), np.float32))
        assert obs.shape[0] == 6 and np.isfinite(obs).all()
        if dones.all():
            done_steps.append(t + 1)
            assert all("episode" in info for info in infos)
        else:
            assert not dones.any()
    assert done_steps[:2] == [8, 16]  # the step limit, then again after the automatic reset


def test_smoke_flag_sets_the_small_budget_and_explicit_options_win() -> None:
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("supersuit")
    ex = load_sb3_supersuit()
    full, smoke = ex.parse_args([]), ex.parse_args(["--smoke"])
    assert full.timesteps == 50_000  # docs/rl.md's command
    assert {k: getattr(smoke, k) for k in ex.SMOKE} == ex.SMOKE
    assert ex.parse_args(["--smoke", "--timesteps", "512"]).timesteps == 512
    for path in sorted(EXAMPLES.glob("*.py")):  # every example has the flag
        text = path.read_text()
        assert "parse_with_smoke(" in text and "SMOKE = {" in text, path.name
