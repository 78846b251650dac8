"""CrowdTensorTorchRLEnv: CrowdTensorEnv (B crowds x k learned agents) as a multi-agent TorchRL
EnvBase, and the MAPPO example that trains on it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

pytest.importorskip("torchrl", reason="extra 'torchrl' not installed")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from nsp_env.env.tensor_env import CrowdTensorEnv  # noqa: E402
from nsp_env.env.torchrl_tensor_env import CrowdTensorTorchRLEnv  # noqa: E402

SMALL = {"scene": "plaza", "n_background": 4, "background_policy": "sf25", "max_steps": 8}
EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "torchrl_mappo_tensor.py"


def test_check_env_specs_three_crowds_of_two():
    env = CrowdTensorTorchRLEnv(CrowdTensorEnv(3, 2, **SMALL))
    assert env.batch_size == torch.Size([3])
    assert env.observation_spec["agents", "observation"].shape == (3, 2, 60)
    assert env.full_action_spec["agents", "action"].shape == (3, 2, 2)
    check_env_specs(env, seed=0)


def test_rollout_transitions_are_the_tensor_envs():
    """Every transition of a TorchRL rollout (with its automatic masked resets) is the tensor
    env's: the finished sub-episodes end at their last observation, the next transition starts
    from the state the step left, and slots are never empty."""
    b, k, t_max = 2, 3, 20
    env = CrowdTensorTorchRLEnv(CrowdTensorEnv(b, k, **SMALL))
    env.set_seed(4)
    g = torch.Generator().manual_seed(0)
    actions = torch.rand(t_max, b, k, 2, generator=g) * 10 - 5
    step = iter(actions)

    def policy(td):
        td["agents", "action"] = next(step)
        return td

    rollout = env.rollout(t_max, policy, break_when_any_done=False)
    assert rollout.batch_size == torch.Size([b, t_max])
    reference = CrowdTensorEnv(b, k, **SMALL)
    obs, _ = reference.reset(seed=4)
    torch.testing.assert_close(rollout["agents", "observation"][:, 0], obs)
    crowd_ends = 0
    for t, action in enumerate(actions):
        obs, reward, terminated, truncated, info = reference.step(action)
        nxt = rollout["next"][:, t]
        last = torch.where(info["_final"][..., None], info["final_obs"], obs)
        torch.testing.assert_close(nxt["agents", "observation"], last)
        torch.testing.assert_close(nxt["agents", "reward"][..., 0], reward)
        assert torch.equal(nxt["agents", "terminated"][..., 0], terminated)
        assert torch.equal(nxt["agents", "done"][..., 0], terminated | truncated)
        assert torch.equal(nxt["done"][:, 0], truncated.any(-1))
        crowd_ends += int(truncated.any(-1).sum())
        if t + 1 < t_max:
            torch.testing.assert_close(rollout["agents", "observation"][:, t + 1], obs)
    assert crowd_ends == 2 * b  # every crowd is truncated at steps 8 and 16
    assert reference.sim.state.alive.all()


def test_mappo_example_smoke(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("torchrl_mappo_tensor", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    summary = example.main(["--smoke", "--out", str(tmp_path)])
    smoke = example.SMOKE
    per_iteration = smoke["n_envs"] * smoke["steps"]
    assert [row["env_steps"] for row in summary["history"]] == [per_iteration, 2 * per_iteration]
    for row in summary["history"]:
        assert 0.0 <= row["contact_share"] <= 1.0
        assert row["success_rate"] is None or 0.0 <= row["success_rate"] <= 1.0
    assert json.loads((tmp_path / "results.json").read_text()) == summary
    assert (tmp_path / "policy.pt").stat().st_size > 0
    ippo = example.main(["--smoke", "--critic", "ippo", "--iterations", "1", "--out",
                         str(tmp_path / "ippo")])  # fmt: skip
    assert len(ippo["history"]) == 1
