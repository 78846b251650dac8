"""`run_training` (what ``nsp-env train`` runs) is reproducible from its seed, refuses bad
options before loading any data, and keeps log.csv's wall clock running across a resume.

The fast tests replace the data load with tiny synthetic windows, so they run the pipeline's
own code path (model construction, stages, checkpoints) in seconds; the slow one runs the
command twice on the real SDD windows."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import nsp_env.runs as runs
import nsp_env.training.pipeline as pipeline
import nsp_env.training.trainer as trainer
from nsp_env.datasets.windows import WindowBatch
from nsp_env.physics.environment import ObstacleField


def toy_windows(n_agents: int, seed: int) -> WindowBatch:
    """Noisy straight walks, 20 frames, 3 agents per window, in px."""
    g = np.random.default_rng(seed)
    start = g.uniform(100, 400, (n_agents, 1, 2))
    step = g.uniform(-6, 6, (n_agents, 1, 2))
    t = np.arange(20)[None, :, None]
    positions = start + step * t + g.normal(0, 0.3, (n_agents, 20, 2))
    scene = np.zeros(n_agents, np.int64)
    return WindowBatch.from_numpy(positions, "px", ("toy",), scene, np.arange(n_agents) // 3)


@pytest.fixture
def toy_data(monkeypatch) -> list[str]:
    """`run_training` on synthetic windows; returns the log of data loads (one per call)."""
    fields = {0: ObstacleField(np.zeros((500, 500), bool), np.zeros((500, 500), bool))}
    loads: list[str] = []

    def load(dataset, fold=None, root=None):
        loads.append(dataset)
        return {"train": (toy_windows(24, 0), fields), "val": (toy_windows(9, 1), fields)}

    monkeypatch.setattr(pipeline, "load_training_data", load)
    monkeypatch.setattr(pipeline, "collision_distances", lambda d, b, r=None: {"toy": 30.0})
    return loads


def train_goal_then_cvae(out: Path, seed: int, global_seed: int) -> dict[str, dict]:
    """Stage goal for one epoch, then stage cvae on that Goal-Network (as the collision
    checkpoint: the synthetic windows have no neighbours or obstacles for stage 2 to learn
    from); ``global_seed`` stands in for whatever state torch's global RNG is in when the
    command starts (another process, earlier imports). Returns both stages' weights."""
    options = {"epochs": 1, "batch_agents": 12, "seed": seed, "resume": False}
    torch.manual_seed(global_seed)
    pipeline.run_training(out, stage="goal", **options)
    (out / "collision").mkdir()
    shutil.copy(out / "goal" / "best.safetensors", out / "collision" / "best.safetensors")
    torch.manual_seed(global_seed + 1)
    pipeline.run_training(out, stage="cvae", **options)
    return {stage: load_file(out / stage / "best.safetensors") for stage in ("goal", "cvae")}


def test_same_seed_gives_bitwise_identical_weights(tmp_path, toy_data) -> None:
    """Item 2 of issue 23: the model was built before torch was seeded."""
    a = train_goal_then_cvae(tmp_path / "a", seed=0, global_seed=1)
    b = train_goal_then_cvae(tmp_path / "b", seed=0, global_seed=2)
    for stage in a:
        assert a[stage].keys() == b[stage].keys()
        for key in a[stage]:
            assert torch.equal(a[stage][key], b[stage][key]), (stage, key)
    # Another seed: other initial weights (so the comparison above can fail).
    torch.manual_seed(1)
    other = tmp_path / "other"
    pipeline.run_training(other, stage="goal", epochs=1, batch_agents=12, seed=1, resume=False)
    other_goal = load_file(other / "goal" / "best.safetensors")
    assert any(not torch.equal(a["goal"][k], other_goal[k]) for k in other_goal)


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("lr", float("nan"), "--lr (Adam learning rate) must be a finite number > 0, got nan"),
        ("lr", 0.0, "--lr (Adam learning rate) must be a finite number > 0"),
        ("lr", float("inf"), "--lr (Adam learning rate) must be a finite number > 0"),
        ("max_minutes", float("nan"), "--max-minutes (wall-time budget per stage) must be"),
        ("max_minutes", -1.0, "--max-minutes (wall-time budget per stage) must be"),
        ("epochs", 0, "--epochs must be a positive integer, got 0"),
        ("epochs", 2.5, "--epochs must be a positive integer, got 2.5"),
        ("batch_agents", -3, "--batch-agents must be a positive integer"),
        ("limit_agents", 0, "--limit-agents must be a positive integer"),
        ("kl_weight", float("nan"), "--kl-weight (lambda of l_cvae) must be a finite number >= 0"),
        ("kl_weight", -1.0, "--kl-weight (lambda of l_cvae) must be a finite number >= 0"),
        ("collision_weight", float("inf"), "--collision-weight (lambda_col) must be a finite"),
        ("crowd_weight", -0.5, "--crowd-weight (lambda_crowd) must be a finite number >= 0"),
        ("seed", -1, "--seed must be an integer 0 <= seed < 2**63, got -1"),
        ("seed", 1.5, "--seed must be an integer 0 <= seed < 2**63, got 1.5"),
        ("stage", "goalz", "--stage must be one of goal, collision, cvae, all, goals"),
        ("goal_model", "gan", "--goal-model must be one of cvae, unet"),
        ("stage", "collision", "goal/best.safetensors is missing: run `nsp-env train --stage"),
        ("stage", "cvae", "collision/best.safetensors is missing"),
    ],
)
def test_bad_options_refused_before_the_data_load(
    tmp_path, toy_data, option: str, value, message: str
) -> None:
    """Item 13 of issue 23: `--lr nan` failed after the data load, leaving run.json and an
    empty goal/ folder."""
    out = tmp_path / "run"
    with pytest.raises((ValueError, FileNotFoundError)) as info:
        pipeline.run_training(out, **{option: value})
    assert message in str(info.value)
    assert toy_data == [] and not out.exists()  # no data loaded, nothing written


def test_cli_refuses_lr_nan_without_a_run_folder(tmp_path) -> None:
    """The command itself: usage error (exit 2), no traceback, no folder, no data needed."""
    out = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "nsp_env.cli", "train", "--lr", "nan", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2, result.stderr
    assert "--lr (Adam learning rate) must be a finite number > 0, got nan" in result.stderr
    assert "Traceback" not in result.stderr and not out.exists()


class FakeClock:
    """``time`` for the trainer: perf_counter advances 1 s per call from ``start``."""

    def __init__(self, start: float) -> None:
        self.now = start

    def perf_counter(self) -> float:
        self.now += 1.0
        return self.now


class Killed(Exception):
    """Stands in for the process being killed."""


def test_wall_clock_continues_after_a_resume(tmp_path, toy_data, monkeypatch) -> None:
    """Item 14 of issue 23: wall_s restarted from 0 in the epochs after a resume."""
    out = tmp_path / "run"
    original, calls = trainer.save_last_state, [0]

    def dies_after_one_epoch(*args, **kwargs):
        original(*args, **kwargs)
        calls[0] += 1
        if calls[0] == 1:
            raise Killed

    with monkeypatch.context() as m:
        clock = FakeClock(1000.0)  # the stage's clock and budget_spent's, one sequence as before
        m.setattr(trainer, "time", clock)
        m.setattr(runs, "time", clock)
        m.setattr(trainer, "save_last_state", dies_after_one_epoch)
        with pytest.raises(Killed):
            pipeline.run_training(out, stage="goal", epochs=3, batch_agents=12, resume=False)
    with monkeypatch.context() as m:
        clock = FakeClock(5.0)  # a new process: another clock origin
        m.setattr(trainer, "time", clock)
        m.setattr(runs, "time", clock)
        pipeline.run_training(out, stage="goal", epochs=3, batch_agents=12, resume=True)
    with open(out / "goal" / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["epoch"] for r in rows] == ["0", "1", "2"]
    wall = [float(r["wall_s"]) for r in rows]
    assert all(later > earlier for earlier, later in zip(wall[:-1], wall[1:], strict=True)), wall


@pytest.mark.data
@pytest.mark.slow
def test_train_command_twice_gives_identical_weights(tmp_path: Path, data_root: Path) -> None:
    """`nsp-env train --stage goal --epochs 1 --limit-agents 200 --no-resume` run twice (two
    processes) on the SDD windows: bitwise-identical best and last checkpoints."""
    files = {}
    for name in ("a", "b"):
        out = tmp_path / name
        result = subprocess.run(
            [
                sys.executable, "-m", "nsp_env.cli", "train", "--stage", "goal", "--epochs",
                "1", "--limit-agents", "200", "--no-resume", "--data", str(data_root),
                "--out", str(out),
            ],
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr[-2000:]
        files[name] = load_file(out / "goal" / "best.safetensors")
        last = torch.load(out / "goal" / "last.pt", weights_only=True)
        files[name].update({f"last.{k}": v for k, v in last["model"].items()})
    assert files["a"].keys() == files["b"].keys()
    for key in files["a"]:
        assert torch.equal(files["a"][key], files["b"][key]), key


def test_resumed_wall_clock_of_older_checkpoints_comes_from_the_log(tmp_path) -> None:
    """A last.pt written before it held the wall time: the last kept log row's wall_s."""
    log = tmp_path / "log.csv"
    for epoch, wall in ((0, 12.5), (1, 30.0)):
        runs.append_csv_row(log, {"epoch": epoch, "wall_s": wall})
    assert runs.resumed_wall_s({"epoch": 1}, log) == 30.0
    assert runs.resumed_wall_s({"epoch": 1, "wall_s": 31.25}, log) == 31.25
    assert runs.resumed_wall_s(None, log) == 0.0  # a fresh run
