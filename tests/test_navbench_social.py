"""navbench's social task (batched through the vector env), the PPO actor file and the shipped
``ppo`` controller, and the PPO recipe's smoke run and resume."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from nsp_env.env.crowdnav import CrowdNavEnv
from nsp_env.errors import ConfigError
from nsp_env.experiments.controllers import make_controller
from nsp_env.experiments.navbench import (
    NavbenchSettings,
    evaluation_env,
    run_episodes,
    run_navbench,
    run_social_episodes,
)
from nsp_env.experiments.ppo_policy import (
    PPOPolicyConfig,
    load_ppo_policy,
    save_ppo_policy,
)

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "examples" / "train_ppo_crowdnav.py"


def _env(n: int, **kw):
    kw = {"scene": "crossing", "n_background": 0, "background_policy": "sf25", **kw}
    return evaluation_env(n, max_steps=kw.pop("max_steps", 150), **kw)


def test_converted_world_axes_controller_reaches_its_goals():
    """The P-controller acts in world axes; turned into the goal frame it still walks straight
    to every goal (an unconverted world action would send it astray in the goal frame)."""
    rows = run_social_episodes(_env(3), make_controller("p"), [0, 1, 2])
    for r in rows:
        assert r["success"] == 1.0 and r["timeout"] == 0.0
        assert r["spl"] > 0.9
        assert r["speed_max_mps"] <= 2.5 + 1e-4
    assert [r["seed"] for r in rows] == [0, 1, 2]


def test_social_episode_starts_are_the_same_for_every_controller_and_batching():
    """Episode i starts from seed first + i whatever the controller and the batch it is in."""
    starts = {}
    for name, seeds in (("p", [5, 6, 7]), ("random", [5, 6, 7]), ("cv", [6, 7])):
        env = _env(len(seeds), n_background=3, max_steps=3)
        controller = make_controller(name)
        env.reset(seed=seeds)
        pos = env.sim.state.position[:, :].clone()
        run_social_episodes(env, controller, seeds)
        starts[name] = dict(zip(seeds, pos, strict=True))
    for s in (6, 7):
        assert torch.equal(starts["p"][s], starts["random"][s])
        assert torch.equal(starts["p"][s], starts["cv"][s])
    # and a second run of a deterministic controller gives the same metrics
    a = run_social_episodes(_env(2, n_background=3, max_steps=5), make_controller("sf25"), [1, 2])
    b = run_social_episodes(_env(2, n_background=3, max_steps=5), make_controller("sf25"), [1, 2])
    assert json.dumps(a) == json.dumps(b)


def test_random_controller_is_per_episode_in_the_social_task():
    one = run_social_episodes(_env(1, max_steps=4), make_controller("random"), [3])
    two = run_social_episodes(_env(2, max_steps=4), make_controller("random"), [3, 4])
    assert one[0]["path_length_m"] == pytest.approx(two[0]["path_length_m"], rel=1e-5)


def test_sb3_refusals_name_the_task(tmp_path):
    """A social-task SB3 model is scored in --task social and refused in classic with a
    message that says so; a classic model is refused in social."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from nsp_env.env import CrowdNavVectorEnv
    from nsp_env.env.sb3_vec_env import CrowdNavSB3VecEnv

    vec = CrowdNavSB3VecEnv(
        CrowdNavVectorEnv(2, scene="corridor", n_background=2, background_policy="sf25")
    )
    PPO("MlpPolicy", vec, n_steps=8, batch_size=8, device="cpu").save(tmp_path / "v.zip")
    controller = make_controller(f"sb3:{tmp_path / 'v.zip'}")
    classic = CrowdNavEnv(scene="corridor", n_background=2, background_policy="sf25", max_steps=3)
    with pytest.raises(ConfigError, match="--task social"):
        run_episodes(classic, controller, [0])
    rows = run_social_episodes(_env(2, n_background=2, max_steps=3), controller, [0, 1])
    assert len(rows) == 2 and all(r["steps"] == 3 for r in rows)
    gym_model = tmp_path / "c.zip"
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(
        lambda: CrowdNavEnv(scene="corridor", n_background=2, background_policy="sf25"), 1
    )
    PPO("MlpPolicy", venv, n_steps=8, batch_size=8, device="cpu").save(gym_model)
    with pytest.raises(ConfigError, match="--task classic"):
        run_social_episodes(
            _env(1, n_background=2, max_steps=3), make_controller(f"sb3:{gym_model}"), [0]
        )


def _policy_file(path: Path, obs_dim: int = 60, seed: int = 0) -> Path:
    config = PPOPolicyConfig(obs_dim=obs_dim, hidden=(8, 8))
    g = torch.Generator().manual_seed(seed)
    tensors = {
        "mlp_extractor.policy_net.0.weight": torch.randn(8, obs_dim, generator=g),
        "mlp_extractor.policy_net.0.bias": torch.zeros(8),
        "mlp_extractor.policy_net.2.weight": torch.randn(8, 8, generator=g),
        "mlp_extractor.policy_net.2.bias": torch.zeros(8),
        "action_net.weight": torch.randn(2, 8, generator=g) * 10,
        "action_net.bias": torch.zeros(2),
        "log_std": torch.zeros(2),
    }
    return save_ppo_policy(path, tensors, config, card={"task": "test"})


def test_ppo_actor_matches_the_mlp_it_stores(tmp_path):
    """The loaded actor is Linear-tanh-Linear-tanh-Linear with the stored weights, clipped to
    the box (a hand-computed forward pass)."""
    from safetensors.torch import load_file

    path = _policy_file(tmp_path / "p.safetensors")
    actor, card = load_ppo_policy(path, obs_dim=60)
    t = load_file(str(path))
    x = torch.rand(5, 60) * 2 - 1
    h = torch.tanh(x @ t["mlp_extractor.policy_net.0.weight"].T)
    h = torch.tanh(h @ t["mlp_extractor.policy_net.2.weight"].T)
    want = (h @ t["action_net.weight"].T).clamp(-5, 5)
    assert torch.allclose(actor.act(x), want, atol=1e-6) and card == {"task": "test"}


def test_bad_ppo_files_raise_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_ppo_policy(tmp_path / "none.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(ConfigError, match="not a PPO policy file|corrupt"):
        load_ppo_policy(junk)
    good = _policy_file(tmp_path / "p.safetensors")
    truncated = tmp_path / "t.safetensors"
    truncated.write_bytes(good.read_bytes()[:-100])
    with pytest.raises(ConfigError):
        load_ppo_policy(truncated)
    with pytest.raises(ConfigError, match="reads 60 observation entries, the env gives 61"):
        load_ppo_policy(good, obs_dim=61)
    from safetensors.torch import load_file, save_file

    tensors = load_file(str(good))
    del tensors["action_net.bias"]
    meta = {"format": "nsp-env/ppo-mlp", "schema_version": "1", "card": "{}"}
    meta["config"] = json.dumps(PPOPolicyConfig(obs_dim=60, hidden=(8, 8)).to_dict())
    save_file(tensors, str(tmp_path / "k.safetensors"), metadata=meta)
    with pytest.raises(ConfigError, match="missing"):
        load_ppo_policy(tmp_path / "k.safetensors")
    nsp = ROOT / "nsp_env" / "checkpoints" / "sdd.safetensors"
    if nsp.is_file():
        with pytest.raises(ConfigError, match="not a PPO policy file"):
            load_ppo_policy(nsp)
    # in the classic task a PPO controller says to use the social one
    classic = CrowdNavEnv(scene="corridor", n_background=1, background_policy="sf25", max_steps=2)
    with pytest.raises(ConfigError, match="--task social"):
        run_episodes(classic, make_controller(f"ppo:{good}"), [0])


def test_shipped_ppo_controller_loads_and_is_deterministic():
    shipped = ROOT / "nsp_env" / "checkpoints" / "ppo_crowdnav_plaza.safetensors"
    if not shipped.is_file():
        pytest.skip("the PPO baseline is not shipped in this checkout")
    settings = NavbenchSettings(
        scenes=("plaza",), controllers=("ppo",), episodes=2, n_background=2,
        background="sf25", max_steps=8,
    )  # fmt: skip
    a = run_navbench(settings, progress=False, log=lambda s: None)
    b = run_navbench(settings, progress=False, log=lambda s: None)
    assert json.dumps(a["results"][0]["episodes"]) == json.dumps(b["results"][0]["episodes"])
    assert a["results"][0]["label"] == "PPO (shipped)"


def _recipe():
    pytest.importorskip("stable_baselines3")
    spec = importlib.util.spec_from_file_location("train_ppo_crowdnav", RECIPE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_recipe_smoke_writes_weights_card_curve_and_resumes(tmp_path):
    recipe = _recipe()
    out = tmp_path / "run"
    first = recipe.main(["--smoke", "--out", str(out), "--no-progress", "--timesteps", "128"])
    assert first["timesteps"] == 128
    assert (out / "checkpoints" / "ppo_128_steps.zip").is_file()
    resumed = recipe.main(["--smoke", "--out", str(out), "--no-progress", "--resume"])
    assert resumed["timesteps"] == 256  # continued from 128, not from 0
    weights = out / "ppo_crowdnav_plaza.safetensors"
    actor, card = load_ppo_policy(weights, obs_dim=60)
    assert card["timesteps"] == 256
    text = (out / "ppo_crowdnav_plaza.md").read_text()
    assert resumed["sha256"] in text and "git commit" in text
    assert (out / "learning_curve.png").stat().st_size > 0
    obs = np.zeros((3, 60), np.float32)
    assert np.all(np.isfinite(actor.act(obs).numpy()))
    assert math.isfinite(resumed["validation"]["success"])


def test_navbench_cli_social_smoke_and_write_docs(tmp_path):
    """``--task social`` (the default) with a world-axes callable and a PPO file, and
    ``--write-docs`` replacing only the marked block."""
    import subprocess
    import sys

    policy = _policy_file(tmp_path / "p.safetensors")
    doc = tmp_path / "doc.md"
    doc.write_text(
        "before\n<!-- navbench:social:begin -->\nold\n<!-- navbench:social:end -->\nafter\n"
    )
    out = tmp_path / "nb"
    result = subprocess.run(
        [
            sys.executable, "-m", "nsp_env.cli", "--threads", "1", "navbench",
            "--scenes", "crossing", "--episodes", "3", "--batch", "2", "--n-background", "2",
            "--max-steps", "5", "--background", "sf25", "--out", str(out), "--no-progress",
            "--controllers", f"p,navbench_controller:brake_batch,ppo:{policy}",
            "--write-docs", str(doc),
        ],
        capture_output=True, text=True, timeout=600, cwd=Path(__file__).parent,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads((out / "navbench.json").read_text())
    assert report["settings"]["task"] == "social"
    assert [r["seed"] for r in report["results"][0]["episodes"]] == [10000, 10001, 10002]
    assert report["results"][2]["label"] == "PPO (p)"
    text = doc.read_text()
    assert text.startswith("before\n<!-- navbench:social:begin -->\nGenerated by `nsp-env")
    assert "old" not in text and text.endswith("<!-- navbench:social:end -->\nafter\n")
    assert "| crossing | P-controller |" in text
