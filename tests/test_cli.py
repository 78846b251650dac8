"""Smoke runs of every ``nsp-env`` subcommand on a tiny budget, and its error handling."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from nsp_env.cli import main
from nsp_env.models.checkpoint import load_nsp, read_header

SUBCOMMANDS = [
    "demo",
    "scenes",
    "train",
    "evaluate",
    "export",
    "density",
    "benchmark",
    "navbench",
    "realism",
]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "nsp_env.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.parametrize("command", [None, *SUBCOMMANDS])
def test_help(command: str | None, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"] if command else ["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "usage: nsp-env" in out
    if command is None:
        for name in SUBCOMMANDS:
            assert name in out


def test_bad_option_values_give_usage_not_traceback() -> None:
    result = run_cli("demo", "--agents", "-3")
    assert result.returncode == 2
    assert "usage:" in result.stderr and "expected a positive integer" in result.stderr
    assert "Traceback" not in result.stderr
    result = run_cli("demo", "--scene", "no-such-scene", "--steps", "1", "--no-video")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "no-such-scene" in result.stderr
    result = run_cli("demo", "--model", "bogus", "--steps", "1", "--no-video")
    assert result.returncode == 2 and "unknown crowd model" in result.stderr


def test_demo_writes_video_and_summary(tmp_path: Path) -> None:
    result = run_cli("demo", "--agents", "12", "--steps", "15", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "collision rate" in result.stdout and "goal success" in result.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["agents"] == 12 and 0.0 <= summary["collision_rate_episode"] <= 1.0
    assert (tmp_path / "demo.mp4").stat().st_size > 1000


def test_demo_names_the_papers_rate_and_announces_an_early_stop(tmp_path: Path) -> None:
    result = run_cli(
        "demo", "--scene", "crossing", "--agents", "4", "--steps", "400", "--model", "sf25",
        "--no-video", "--out", str(tmp_path),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] < 400  # 48 m at ~1.3 m/s: everyone arrives within ~100 steps
    assert f"stopped after {summary['steps']} of 400 steps" in result.stdout
    lines = result.stdout.splitlines()
    window = next(i for i, x in enumerate(lines) if "per 4.8 s window (the paper's metric" in x)
    whole = next(i for i, x in enumerate(lines) if "over the whole run (not the paper's)" in x)
    assert window < whole and "all 6 pairs" in lines[whole]


def test_scenes_lists_and_renders(tmp_path: Path) -> None:
    result = run_cli("scenes", "--render", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "plaza" in result.stdout and "corridor" in result.stdout
    assert (tmp_path / "plaza.png").exists()


@pytest.mark.data
@pytest.mark.slow
def test_train_evaluate_export_smoke(tmp_path: Path, data_root: Path) -> None:
    """A tiny end-to-end run: one epoch per stage on ~60 pedestrians, then evaluation/export."""
    run = tmp_path / "run"
    common = ["--out", str(run), "--data", str(data_root), "--epochs", "1", "--limit-agents", "60"]
    for stage in ("goal", "collision", "cvae"):
        result = run_cli("train", "--stage", stage, *common)
        assert result.returncode == 0, result.stderr[-2000:]
    assert (run / "collision" / "best.safetensors").exists()
    assert (run / "goal" / "log.csv").read_text().count("\n") == 2  # header + one epoch
    # Resuming a finished stage does no further epochs.
    result = run_cli("train", "--stage", "goal", *common)
    assert result.returncode == 0 and "resuming goal stage at epoch 1" in result.stdout
    result = run_cli(
        "evaluate",
        "--checkpoint",
        str(run / "cvae" / "best.safetensors"),
        "--goal-checkpoint",
        str(run / "goal" / "best.safetensors"),
        "--data",
        str(data_root),
        "--subset",
        "40",
        "--json",
    )
    assert result.returncode == 0, result.stderr[-2000:]
    rows = {r["method"]: r for r in json.loads(result.stdout)["rows"]}
    assert "NSP-SFM deterministic" in rows and "NSP-SFM ultra-sampling (oracle)" in rows
    assert all(torch.isfinite(torch.tensor([r["ade"], r["fde"]])).all() for r in rows.values())


@pytest.mark.data
def test_train_refit_keeps_the_last_epoch_on_train_plus_validation(
    tmp_path: Path, data_root: Path
) -> None:
    """--refit: the validation videos join the training windows, the last epoch is kept and
    the card says so; without --epochs it is refused."""
    run = tmp_path / "run"
    common = ["--stage", "goal", "--out", str(run), "--data", str(data_root)]
    common += ["--limit-agents", "60", "--refit"]
    refused = run_cli("train", *common)
    assert refused.returncode != 0 and "--refit trains one stage" in refused.stderr
    result = run_cli("train", *common, "--epochs", "2")
    assert result.returncode == 0, result.stderr[-2000:]
    info = json.loads((run / "run.json").read_text())
    assert "refit" in info and info["train_agents"] > 60  # the validation windows joined
    card = json.loads(read_header(run / "goal" / "best.safetensors")["card"])
    assert card["epoch"] == 1 and "refit" in card["data"]  # the last of two epochs


@pytest.mark.data
@pytest.mark.slow
def test_train_eth_ucy_fold_smoke(tmp_path: Path, data_root: Path) -> None:
    """One epoch per stage on ~60 pedestrians of the zara1 fold, with the intrusion loss."""
    run = tmp_path / "run"
    common = ["--dataset", "eth_ucy", "--fold", "zara1", "--out", str(run)]
    common += ["--data", str(data_root), "--epochs", "1", "--limit-agents", "60"]
    for stage in ("goal", "collision", "cvae"):
        extra = ["--collision-weight", "1"] if stage == "collision" else []
        result = run_cli("train", "--stage", stage, *common, *extra)
        assert result.returncode == 0, result.stderr[-2000:]
    card = json.loads((run / "run.json").read_text())
    assert card["dataset"] == "eth_ucy" and card["fold"] == "zara1"
    assert "val_intrusion_px" in (run / "collision" / "log.csv").read_text()
    model, cvae, _ = load_nsp(run / "cvae" / "best.safetensors")
    assert model.config.dataset == "zara1" and model.config.tau_b == 1.6  # spec 9.6, ZARA1
    assert cvae is not None


@pytest.mark.data
@pytest.mark.slow
@pytest.mark.parametrize("goal_model", ["cvae", "unet"])
def test_train_goal_sampler_and_evaluate_with_it(
    tmp_path: Path, data_root: Path, goal_model: str
) -> None:
    """`train --stage goals` for one epoch on ~60 pedestrians, then NSP with its 20 goals."""
    run = tmp_path / "run"
    result = run_cli(
        "train", "--stage", "goals", "--goal-model", goal_model, "--out", str(run),
        "--data", str(data_root), "--epochs", "1", "--limit-agents", "60",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    stage = "goals" if goal_model == "cvae" else "goals_unet"
    sampler = run / stage / "best.safetensors"
    assert sampler.exists() and (run / stage / "log.csv").exists()
    result = run_cli(
        "evaluate", "--goals", "sampler", "--goal-sampler", str(sampler), "--data",
        str(data_root), "--subset", "40",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert "ours 20" in result.stdout and "best-of-20 goal error" in result.stdout


def test_evaluate_sampler_goals_refused_for_trajnet() -> None:
    result = run_cli("evaluate", "--dataset", "trajnet", "--goals", "sampler")
    assert result.returncode == 2 and "sampler is for --dataset sdd and eth_ucy" in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--dataset", "eth_ucy"], "needs a fold"),
        (["--dataset", "sdd", "--fold", "zara1"], "--fold is for eth_ucy"),
        (["--stage", "goals", "--goal-model", "unet", "--goal-frame-m-per-px", "0.02"], "cvae"),
        (["--stage", "goals", "--goal-frame-m-per-px", "0"], "positive finite number"),
        (["--stage", "goal", "--goal-recon-sigma-px", "20"], "--goal-recon-sigma-px is an option"),
        (["--stage", "goals", "--goal-recon-sigma-px", "-1"], "positive finite number"),
    ],
)
def test_train_refuses_inconsistent_options(tmp_path: Path, args, message: str) -> None:
    result = run_cli("train", *args, "--out", str(tmp_path / "run"))
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "run").exists()


def test_evaluate_missing_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    result = run_cli("evaluate", "--checkpoint", str(tmp_path / "nope.safetensors"))
    assert result.returncode == 2 and "does not exist" in result.stderr
    assert "Traceback" not in result.stderr


def test_realism_smoke(tmp_path: Path, data_root: Path) -> None:
    result = run_cli("realism", "--smoke", "--no-progress", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr[-2000:]
    assert "| sdd | data |" in result.stdout and "| sdd | nsp+routes |" in result.stdout
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert [r["model"] for r in rows] == ["data", "nsp+routes", "cv"]
    assert float(rows[0]["speed_w1_mps"]) == 0.0  # the data against itself
    assert (tmp_path / "realism.png").stat().st_size > 1000


def test_realism_bad_label_cost_is_a_clear_error() -> None:
    result = run_cli("realism", "--smoke", "--label-cost", "road=2")
    assert result.returncode == 2 and "LABEL=COST" in result.stderr
    assert "Traceback" not in result.stderr


def test_density_smoke(tmp_path: Path) -> None:
    result = run_cli(
        "density",
        "--scene",
        "corridor",
        "--agents",
        "10",
        "20",
        "--seeds",
        "2",
        "--model",
        "sf25",
        "--out",
        str(tmp_path),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "| corridor | 20 | sf25 |" in result.stdout
    cells = json.loads((tmp_path / "cells.json").read_text())
    assert len(cells) == 4 and all(len(c["rates_percent"]) == 3 for c in cells)
    assert (tmp_path / "collision_rate_vs_agents.png").stat().st_size > 1000
    csv_rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert [(r["scene"], r["agents"], r["model"]) for r in csv_rows] == [
        ("corridor", "10", "sf25"),
        ("corridor", "20", "sf25"),
    ]
    assert float(csv_rows[1]["small_disc_radius_px"]) > 0
