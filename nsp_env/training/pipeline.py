"""``nsp-env train``: the stages in order, each resuming from its own folder."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from pathlib import Path

import torch

from nsp_env.datasets.windows import WindowBatch
from nsp_env.io import atomic_write_text
from nsp_env.models.checkpoint import load_nsp
from nsp_env.models.config import NSPConfig
from nsp_env.models.networks import NSPModel
from nsp_env.training.data import collision_distances, first_windows, load_training_data
from nsp_env.training.options import check_training_options
from nsp_env.training.trainer import StageConfig, train_stage

#: Defaults per dataset and stage: epochs, lr, agents per update, wall-time budget (minutes).
#: ETH/UCY trains five folds, so each gets a fifth of SDD's budget.
STAGE_DEFAULTS = {
    "sdd": {
        "goal": StageConfig(stage="goal", epochs=150, lr=3e-4, batch_agents=512, max_minutes=30),
        "collision": StageConfig(
            stage="collision", epochs=60, lr=1e-4, batch_agents=256, max_minutes=38
        ),
    },
    "eth_ucy": {
        "goal": StageConfig(stage="goal", epochs=100, lr=3e-4, batch_agents=512, max_minutes=7),
        "collision": StageConfig(
            stage="collision", epochs=30, lr=1e-4, batch_agents=256, max_minutes=6
        ),
    },
}


#: Wall-time budget of the CVAE stage per dataset, minutes.
CVAE_MAX_MINUTES = {"sdd": 20.0, "eth_ucy": 3.0}


def describe_data(dataset: str, fold: str | None, refit: bool = False) -> str:
    """The training data of a run, for its model card (``refit``: validation videos included)."""
    if dataset == "sdd":
        text = "NSP SDD windows (train minus validation videos)"
    else:
        text = (
            f"ETH/UCY Social-GAN leave-one-out fold '{fold}' (train and val folders: the other "
            "scenes; test: the held-out scene), in map pixels through Y-net's homographies"
        )
    return f"{text}; refit: trained on the validation windows too" if refit else text


def run_training(
    out: Path,
    stage: str = "all",
    root: str | os.PathLike | None = None,
    epochs: int | None = None,
    lr: float | None = None,
    batch_agents: int | None = None,
    max_minutes: float | None = None,
    seed: int = 0,
    resume: bool = True,
    limit_agents: int | None = None,
    dataset: str = "sdd",
    fold: str | None = None,
    collision_weight: float | None = None,
    crowd_weight: float | None = None,
    goal_model: str = "cvae",
    kl_weight: float = 1.0,
    command: str = "nsp-env train",
    refit: bool = False,
    goal_frame_m_per_px: float | None = None,
    goal_recon_sigma_px: float | None = None,
) -> None:
    """Train the requested stage(s) of NSP-SFM into ``out``: on the NSP SDD windows, or on one
    ETH/UCY leave-one-out ``fold`` with the spec 9.6 hyperparameters of that fold.

    ``refit``: stages 1 and 2 train on the training and validation videos together for exactly
    ``epochs`` epochs (chosen beforehand on a run that held the validation videos out) and keep
    the last epoch; no test data is involved in either choice.

    Every option is checked before the data load, so a bad one leaves no file behind. ``seed``
    seeds torch's global RNG before the model is built (its initial weights), the shuffling
    and augmentation of each epoch (seed + epoch) and the CVAEs' noise: the same command gives
    bitwise-identical weights (at the same ``torch.get_num_threads()``).
    """
    out = Path(out)
    check_training_options(
        out, stage, dataset, fold, epochs, lr, batch_agents, max_minutes, seed, limit_agents,
        collision_weight, crowd_weight, goal_model, kl_weight,
    )  # fmt: skip
    if refit and (epochs is None or stage not in ("goal", "collision")):
        raise ValueError(
            "--refit trains one stage (--stage goal or collision) for a fixed --epochs, the "
            "epoch count chosen on a run that held the validation videos out"
        )
    for name, value in (
        ("--goal-frame-m-per-px", goal_frame_m_per_px),
        ("--goal-recon-sigma-px", goal_recon_sigma_px),
    ):
        if value is not None and (stage != "goals" or goal_model != "cvae"):
            raise ValueError(
                f"{name} is an option of the endpoint CVAE goal sampler "
                "(--stage goals --goal-model cvae)"
            )
    data = load_training_data(dataset, fold, root)
    out.mkdir(parents=True, exist_ok=True)
    if limit_agents is not None:
        # Smoke runs: the first windows holding about limit_agents agents of each split (the
        # sub-batch drops unused scenes, so its tables are re-keyed).
        data = {
            name: (small := first_windows(batch, limit_agents), _rekey(fields, batch, small))
            for name, (batch, fields) in data.items()
        }
    (train, train_fields), (val, val_fields) = data["train"], data["val"]
    if refit:
        both = WindowBatch.concat([train, val])
        train_fields = {**_rekey(train_fields, train, both), **_rekey(val_fields, val, both)}
        train = both
    fields = {"train": train_fields, "val": val_fields}
    stages = ["goal", "collision", "cvae"] if stage == "all" else [stage]
    run_info = {
        "command": command,
        "dataset": dataset,
        "fold": fold,
        "torch": torch.__version__,
        # Weights are bitwise reproducible at the same seed and thread count (matrix products
        # sum in another order on more threads).
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "train_agents": train.num_agents,
        "val_agents": val.num_agents,
        "val_videos": list(val.scene_names),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    if refit:
        run_info["refit"] = (
            f"trained on the training and validation videos for a fixed {epochs} epochs "
            "(chosen on a run that held the validation videos out); the val_* numbers are "
            "in-sample"
        )
    if stage == "goals":
        _train_goal_sampler(
            out,
            dataset,
            root,
            train,
            val,
            run_info,
            epochs,
            lr,
            max_minutes,
            seed,
            resume,
            goal_model,
            goal_frame_m_per_px,
            goal_recon_sigma_px,
        )
        return
    atomic_write_text(out / "run.json", json.dumps(run_info, indent=2))
    # The initial weights are the first draws of the run: seed them, or every run differs.
    torch.manual_seed(seed)
    model = NSPModel(NSPConfig.for_dataset(fold or dataset))
    for name in stages:
        if name == "cvae":
            from nsp_env.training.cvae_stage import train_cvae

            budget = CVAE_MAX_MINUTES[dataset] if max_minutes is None else max_minutes
            train_cvae(
                out,
                data,
                epochs=epochs,
                lr=lr,
                seed=seed,
                resume=resume,
                max_minutes=budget,
                kl_weight=kl_weight,
                command=command,
            )
            continue
        if name == "collision":
            # Stage 2 starts from the best stage-1 Goal-Network.
            goal_best = out / "goal" / "best.safetensors"
            if not goal_best.exists():
                raise FileNotFoundError(
                    f"{goal_best} is missing: run `nsp-env train --stage goal --out {out}` first"
                )
            loaded, _, _ = load_nsp(goal_best)
            model.goal.load_state_dict(loaded.goal.state_dict())
        base = STAGE_DEFAULTS[dataset][name]
        cfg = dataclasses.replace(
            base,
            epochs=epochs or base.epochs,
            lr=lr or base.lr,
            batch_agents=batch_agents or base.batch_agents,
            max_minutes=max_minutes if max_minutes is not None else base.max_minutes,
            seed=seed,
            collision_weight=(
                base.collision_weight if collision_weight is None else collision_weight
            ),
            crowd_weight=base.crowd_weight if crowd_weight is None else crowd_weight,
            select="last" if refit else "validation",
        )
        started = time.perf_counter()
        best = train_stage(
            model,
            train,
            val,
            train_fields,
            cfg,
            out / name,
            resume=resume,
            card={"data": describe_data(dataset, fold, refit), **run_info},
            val_fields=fields["val"],
            collision_distance=collision_distances(dataset, [train, val], root),
        )
        print(
            f"stage {name}: best epoch {best['epoch']}, validation ADE {best['val_ade']:.3f} px "
            f"({(time.perf_counter() - started) / 60:.1f} min)"
        )
        if math.isinf(best["val_ade"]):
            raise RuntimeError(f"stage {name} produced no checkpoint")


def _rekey(fields: dict, batch: WindowBatch, other: WindowBatch) -> dict:
    """``fields`` keyed by ``batch.scene_index``, re-keyed to ``other``'s indices of the same
    scene names (scenes ``other`` has and ``batch`` lacks are left out)."""
    by_name = {batch.scene_names[i]: f for i, f in fields.items()}
    return {i: by_name[n] for i, n in enumerate(other.scene_names) if n in by_name}


def _train_goal_sampler(
    out: Path,
    dataset: str,
    root: str | os.PathLike | None,
    train,
    val,
    run_info: dict,
    epochs: int | None,
    lr: float | None,
    max_minutes: float | None,
    seed: int,
    resume: bool,
    goal_model: str = "cvae",
    frame_m_per_px: float | None = None,
    recon_sigma_px: float | None = None,
) -> None:
    """``--stage goals``: the endpoint CVAE into ``out/goals`` or the U-Net into
    ``out/goals_unet`` (each with its own run.json)."""
    from nsp_env.goals.training import (
        GOAL_TRAIN_DEFAULTS,
        goal_model_config,
        scenes_of,
        train_goal_sampler,
    )

    base = GOAL_TRAIN_DEFAULTS[goal_model]
    config = dataclasses.replace(
        base,
        epochs=epochs or base.epochs,
        lr=lr or base.lr,
        max_minutes=max_minutes if max_minutes is not None else base.max_minutes,
        seed=seed,
    )
    stage_dir = out / ("goals" if goal_model == "cvae" else "goals_unet")
    stage_dir.mkdir(parents=True, exist_ok=True)
    # Every command that trained this folder (a resume may extend --epochs), for the card.
    info_path = stage_dir / "run.json"
    earlier = json.loads(info_path.read_text()) if resume and info_path.exists() else {}
    commands = earlier.get("commands", [])
    if run_info["command"] not in commands:
        commands.append(run_info["command"])
    info = {**run_info, "commands": commands, "config": vars(config)}
    atomic_write_text(info_path, json.dumps(info, indent=2, default=str))
    prefix = "sdd" if dataset == "sdd" else "eth_ucy"
    started = time.perf_counter()
    summary = train_goal_sampler(
        stage_dir,
        train,
        val,
        scenes_of(train, prefix, root),
        scenes_of(val, prefix, root),
        config,
        goal_model_config(goal_model, frame_m_per_px, recon_sigma_px),
        resume=resume,
        card={"data": describe_data(dataset, run_info.get("fold")), **run_info},
    )
    print(
        f"goal sampler: best epoch {summary['epoch']}, validation best-of-20 goal error "
        f"{summary['val_goal_error_px']:.2f} px ({(time.perf_counter() - started) / 60:.1f} min)"
    )
