"""A training run killed mid-stage and resumed from its folder ends exactly where an unbroken run
of the same seed ends (weights, optimiser state, best checkpoint), and its CSV log holds each
epoch once. Tiny synthetic windows, so it runs in seconds."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import nsp_env.runs as runs
import nsp_env.training.cvae_stage as cvae_stage
import nsp_env.training.trainer as trainer
from nsp_env.datasets.windows import WindowBatch
from nsp_env.io import atomic_write, atomic_write_text
from nsp_env.models import checkpoint
from nsp_env.models.checkpoint import save_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.physics.environment import ObstacleField
from nsp_env.training.trainer import StageConfig, train_stage

EPOCHS = 3


class Killed(Exception):
    """Stands in for the process being killed."""


def toy_windows(n_agents: int, seed: int) -> WindowBatch:
    """Noisy straight walks, 20 frames, 3 agents per window, in px."""
    g = np.random.default_rng(seed)
    start = g.uniform(100, 400, (n_agents, 1, 2))
    step = g.uniform(-6, 6, (n_agents, 1, 2))
    t = np.arange(20)[None, :, None]
    positions = start + step * t + g.normal(0, 0.3, (n_agents, 20, 2))
    return WindowBatch.from_numpy(
        positions,
        "px",
        ("toy",),
        np.zeros(n_agents, np.int64),
        np.arange(n_agents) // 3,
    )


@pytest.fixture(scope="module")
def data():
    fields = {0: ObstacleField(np.zeros((500, 500), bool), np.zeros((500, 500), bool))}
    return toy_windows(24, 0), toy_windows(9, 1), fields


def new_model(seed: int) -> NSPModel:
    torch.manual_seed(seed)
    return NSPModel(NSPConfig.for_dataset("sdd"))


def stage_config() -> StageConfig:
    return StageConfig(stage="goal", epochs=EPOCHS, lr=1e-3, batch_agents=7, seed=0)


def read_log(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def assert_same_run(a: Path, b: Path, state_key: str) -> None:
    """Same last.pt tensors (weights, optimiser), same best checkpoint, same log (but wall time)."""
    la, lb = (
        torch.load(a / "last.pt", weights_only=True),
        torch.load(b / "last.pt", weights_only=True),
    )
    assert la["epoch"] == lb["epoch"] == EPOCHS - 1 and la["best"] == lb["best"]
    for k, v in la[state_key].items():
        assert torch.equal(v, lb[state_key][k]), k
    oa, ob = la["optimiser"]["state"], lb["optimiser"]["state"]
    assert oa.keys() == ob.keys()
    for p in oa:
        for k in oa[p]:
            assert torch.equal(torch.as_tensor(oa[p][k]), torch.as_tensor(ob[p][k])), (p, k)
    ba, bb = load_file(a / "best.safetensors"), load_file(b / "best.safetensors")
    assert ba.keys() == bb.keys() and all(torch.equal(ba[k], bb[k]) for k in ba)
    rows_a, rows_b = read_log(a / "log.csv"), read_log(b / "log.csv")
    assert [r["epoch"] for r in rows_b] == [str(e) for e in range(EPOCHS)]  # no duplicates
    for ra, rb in zip(rows_a, rows_b, strict=True):
        assert {k: v for k, v in ra.items() if k != "wall_s"} == {
            k: v for k, v in rb.items() if k != "wall_s"
        }


def kill_on_call(monkeypatch, module, name: str, call: int) -> None:
    """Make ``module.name`` raise `Killed` on its ``call``-th call (1-based)."""
    original, count = getattr(module, name), [0]

    def wrapped(*args, **kwargs):
        count[0] += 1
        if count[0] == call:
            raise Killed(name)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)


@pytest.fixture(scope="module")
def unbroken_goal(tmp_path_factory, data) -> Path:
    train, val, fields = data
    out = tmp_path_factory.mktemp("unbroken") / "goal"
    train_stage(new_model(0), train, val, fields, stage_config(), out, resume=True)
    return out


# 24 agents in batches of <= 7 agents (whole windows of 3): 4 batches per epoch; call 6 is in
# the middle of epoch 2. Killing atomic_write's 2nd call dies after epoch 2's CSV row and best
# checkpoint but before its last.pt, so the resumed run redoes (and must not re-log) epoch 2.
# (atomic_write as nsp_env.runs, which writes last.pt, sees it.)
@pytest.mark.parametrize(
    ("module", "target", "call"),
    [(trainer, "rollout_windows", 6), (runs, "atomic_write", 2)],
    ids=["mid_epoch", "pre_last"],
)
def test_goal_stage_resume_is_bitwise(
    tmp_path, monkeypatch, data, unbroken_goal, module, target: str, call: int
) -> None:
    train, val, fields = data
    out = tmp_path / "goal"
    with monkeypatch.context() as m:
        kill_on_call(m, module, target, call)
        with pytest.raises(Killed):
            train_stage(new_model(0), train, val, fields, stage_config(), out, resume=True)
    assert (out / "last.pt").exists() and (out / "log.csv").exists()
    # A fresh process: other initial weights and RNG state, then resume from the folder.
    torch.manual_seed(12345)
    train_stage(new_model(99), train, val, fields, stage_config(), out, resume=True)
    assert_same_run(unbroken_goal, out, "model")


def test_fresh_run_in_old_folder_starts_a_new_log(tmp_path, data, unbroken_goal) -> None:
    train, val, fields = data
    out = tmp_path / "goal"
    cfg = stage_config()
    train_stage(new_model(0), train, val, fields, cfg, out, resume=True)
    train_stage(new_model(0), train, val, fields, cfg, out, resume=False)
    assert [r["epoch"] for r in read_log(out / "log.csv")] == [str(e) for e in range(EPOCHS)]
    assert_same_run(unbroken_goal, out, "model")


def test_cvae_stage_resume_is_bitwise(tmp_path, monkeypatch, data) -> None:
    """The CVAE's training noise comes from torch's global RNG: last.pt must carry its state."""
    train, val, fields = data
    splits = {"train": (train, fields), "val": (val, fields)}
    folders = {}
    for name in ("unbroken", "resumed"):
        out = tmp_path / name
        save_nsp(out / "collision" / "best.safetensors", new_model(0))
        folders[name] = out
    kwargs = {"epochs": EPOCHS, "seed": 0, "batch_size": 64}
    cvae_stage.train_cvae(folders["unbroken"], splits, **kwargs)
    # 24 agents x 12 steps = 288 samples: 5 batches + 1 validation = 6 loss calls per epoch.
    with monkeypatch.context() as m:
        kill_on_call(m, cvae_stage, "_loss", 6 + 3)  # mid epoch 2
        with pytest.raises(Killed):
            cvae_stage.train_cvae(folders["resumed"], splits, **kwargs)
    torch.manual_seed(777)
    cvae_stage.train_cvae(folders["resumed"], splits, **kwargs)
    assert_same_run(folders["unbroken"] / "cvae", folders["resumed"] / "cvae", "cvae")


# -- atomic writes -------------------------------------------------------------------------------


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path) -> None:
    path = tmp_path / "sub" / "file.txt"
    atomic_write_text(path, "old")

    def broken(tmp: Path) -> None:
        tmp.write_text("half")
        raise Killed

    with pytest.raises(Killed):
        atomic_write(path, broken)
    assert path.read_text() == "old"
    assert sorted(p.name for p in path.parent.iterdir()) == ["file.txt"]  # no temp file left
    assert checkpoint.atomic_write is atomic_write  # the old import still works


def test_truncate_csv_log_drops_redone_and_torn_rows(tmp_path) -> None:
    log = tmp_path / "log.csv"
    for e in range(4):
        runs.append_csv_row(log, {"epoch": e, "loss": 1.0 / (e + 1)})
    with open(log, "a") as f:
        f.write("4,0.2")  # a row torn by a crash (no newline, complete fields though)
    runs.truncate_csv_log(log, 2)
    assert [r["epoch"] for r in read_log(log)] == ["0", "1"]
    runs.truncate_csv_log(log, 0)
    assert not log.exists()
