"""``nsp-env navbench`` and its controllers: behaviour on hand-checkable episodes, the summary's
interval, and a CLI smoke run on a tiny budget."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nsp_env.env.crowdnav import CrowdNavEnv
from nsp_env.experiments.controllers import make_controller
from nsp_env.experiments.navbench import run_episodes
from nsp_env.metrics.summary import mean_interval, rate_interval

ROOT = Path(__file__).resolve().parents[1]


def test_mean_interval_is_students_t():
    got = mean_interval([1.0, 2.0, 3.0, math.nan, math.inf])
    # mean 2, s = 1, n = 3: t_{0.975, 2} = 4.302653 -> half width 4.302653 / sqrt(3)
    half = 4.302653 / math.sqrt(3)
    assert got["n"] == 3 and got["mean"] == pytest.approx(2.0)
    assert (got["low"], got["high"]) == pytest.approx((2 - half, 2 + half), rel=1e-6)
    assert math.isnan(mean_interval([5.0])["low"]) and mean_interval([])["n"] == 0
    with pytest.raises(ValueError, match="confidence"):
        mean_interval([1.0], confidence=1.5)


def test_rate_interval_is_wilsons():
    got = rate_interval([1.0] * 7 + [0.0] * 3)
    # 7 of 10: Wilson 95 % = [0.3968, 0.8922] (textbook value)
    assert got["mean"] == pytest.approx(0.7) and got["n"] == 10
    assert (got["low"], got["high"]) == pytest.approx((0.3968, 0.8922), abs=1e-4)
    every = rate_interval([1.0] * 20)
    assert every["high"] == 1.0 and every["low"] == pytest.approx(0.8389, abs=1e-4)
    with pytest.raises(ValueError, match="0/1 values"):
        rate_interval([0.5])


def test_p_controller_walks_straight_to_the_goal_in_an_empty_scene():
    env = CrowdNavEnv(scene="crossing", n_background=0, background_policy="sf25", max_steps=150)
    rows = run_episodes(env, make_controller("p"), [0, 1, 2])
    for r in rows:
        assert r["success"] == 1.0 and r["timeout"] == 0.0
        assert r["spl"] > 0.9  # nearly the straight line (it starts with a jittered heading)
        assert r["min_human_distance_m"] == math.inf  # nobody there
        assert r["personal_space_compliance"] == 1.0
        assert r["speed_max_mps"] <= 2.5 + 1e-4  # the speed limit


def test_controllers_are_deterministic_per_seed():
    env = CrowdNavEnv(scene="corridor", n_background=4, background_policy="sf25", max_steps=12)
    for name in ("random", "sf25", "cv"):
        first = run_episodes(env, make_controller(name), [7, 8])
        again = run_episodes(env, make_controller(name), [7, 8])
        assert json.dumps(first) == json.dumps(again), name  # NaN-safe equality
    stopped = run_episodes(env, make_controller("navbench_controller:brake"), [7])[0]
    assert stopped["stalled_time_s"] > 0.8 * 12 * 0.4  # braked at once, then stood still


def test_unknown_controller_names_the_choices():
    with pytest.raises(ValueError, match="unknown controller 'bogus'; choose one of p, random"):
        make_controller("bogus")
    with pytest.raises(ValueError, match="cannot import 'no_such_module'"):
        make_controller("no_such_module:f")
    with pytest.raises(ValueError, match="SB3 checkpoint .* not found"):
        make_controller("sb3:/no/such/model.zip")


def test_sb3_checkpoint_maps_its_unit_box_to_the_env(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium
    from stable_baselines3 import PPO

    env = CrowdNavEnv(scene="corridor", n_background=2, background_policy="sf25", max_steps=3)
    scaled = gymnasium.wrappers.RescaleAction(env, -1.0, 1.0)
    PPO("MlpPolicy", scaled, n_steps=8, batch_size=8, device="cpu").save(tmp_path / "m.zip")
    controller = make_controller(f"sb3:ppo:{tmp_path / 'm.zip'}")
    obs, _ = env.reset(seed=0)
    action = controller(obs, env)
    assert action.shape == (2,) and np.all(np.abs(action) <= env.config.max_acceleration_mps2)
    assert len(run_episodes(env, controller, [0])) == 1
    # VecNormalize statistics beside the zip normalise the observations
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    stats = VecNormalize(DummyVecEnv([lambda: scaled]))
    stats.obs_rms.mean[:] = 3.0
    stats.save(tmp_path / "vecnormalize.pkl")
    normalised = make_controller(f"sb3:{tmp_path / 'm.zip'}")
    assert normalised.normaliser is not None
    assert np.allclose(normalised.normaliser.obs_rms.mean, 3.0)
    assert normalised(obs, env).shape == (2,)


def test_navbench_cli_smoke(tmp_path):
    out = tmp_path / "nb"
    result = subprocess.run(
        [
            sys.executable, "-m", "nsp_env.cli", "--threads", "1", "navbench", "--task", "classic",
            "--scenes", "corridor", "--controllers", "p,random,navbench_controller:brake",
            "--episodes", "2", "--n-background", "3", "--max-steps", "6",
            "--background", "sf25", "--out", str(out), "--no-progress",
        ],
        capture_output=True, text=True, timeout=600, cwd=Path(__file__).parent,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert "| corridor | P-controller |" in result.stdout
    report = json.loads((out / "navbench.json").read_text())
    assert report["settings"]["seeds"] == [10000, 10001]
    cells = report["results"]
    assert [c["controller"] for c in cells] == ["p", "random", "navbench_controller:brake"]
    assert all(len(c["episodes"]) == 2 for c in cells)
    assert cells[0]["summary"]["success"]["n"] == 2
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert len(rows) == 3 and "spl_low" in rows[0]
    assert len(list(csv.DictReader((out / "episodes.csv").open()))) == 6
    assert "[" in (out / "table.md").read_text()  # with intervals
    bad = subprocess.run(
        [sys.executable, "-m", "nsp_env.cli", "navbench", "--controllers", "bogus"],
        capture_output=True, text=True, timeout=120, env={"PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    assert bad.returncode == 2 and "unknown controller" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_sb3_model_of_the_social_navigation_task_is_refused_by_name(tmp_path):
    """A PPO trained through CrowdNavVectorEnv (egocentric observations, 60 entries here) does
    not read CrowdNavEnv's classic observations (61): a ConfigError saying so, not SB3's own
    shape error from inside predict."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from nsp_env.env import CrowdNavVectorEnv
    from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv
    from nsp_env.errors import ConfigError

    vec = CrowdNavSB3VecEnv(
        CrowdNavVectorEnv(2, scene="corridor", n_background=2, background_policy="sf25")
    )
    PPO("MlpPolicy", vec, n_steps=8, batch_size=8, device="cpu").save(tmp_path / "v.zip")
    env = CrowdNavEnv(scene="corridor", n_background=2, background_policy="sf25", max_steps=3)
    controller = make_controller(f"sb3:{tmp_path / 'v.zip'}")
    with pytest.raises(ConfigError, match="social-navigation task"):
        run_episodes(env, controller, [0])
