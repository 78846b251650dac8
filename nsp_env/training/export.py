"""``nsp-env export``: evaluate a training run and ship its checkpoint with a model card."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from pathlib import Path

import torch

from nsp_env.evaluation.sdd import evaluate_sdd, format_table
from nsp_env.io import atomic_write_text
from nsp_env.models.checkpoint import load_nsp, read_header, save_nsp
from nsp_env.models.registry import CHECKPOINT_DIR, resolve_checkpoint
from nsp_env.training.data import first_windows, load_eth_ucy, load_sdd, sdd_fields
from nsp_env.training.pipeline import describe_data
from nsp_env.training.trainer import validate

#: Pedestrians (whole windows) of the NSP test set in the model card's golden subset.
GOLDEN_SUBSET_AGENTS = 200


def _stage_log(run: Path, stage: str) -> dict:
    path = run / stage / "log.csv"
    if not path.exists():
        return {}
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {"epochs": len(rows), "wall_minutes": round(float(rows[-1]["wall_s"]) / 60, 1)}


def _run_command(run: Path, name: str, default: str) -> str:
    """The commands that made ``run``, as its stage checkpoints recorded them, and the export.

    Runs whose cards predate command recording (or were trained by one ``nsp-env train``)
    get ``default`` for the training part."""
    commands = []
    for stage in ("goal", "collision", "cvae"):
        path = run / stage / "best.safetensors"
        if path.exists():
            card = json.loads(read_header(path).get("card", "{}"))  # no weights needed
            # A CVAE card starts as a copy of its source's; its own command sits under "cvae".
            command = card.get("cvae", {}).get("command") if stage == "cvae" else None
            command = command or card.get("command", "nsp-env train")
            if command not in commands:
                commands.append(command)
    if commands in ([], ["nsp-env train"]):
        commands = [default]
    return " && ".join([*commands, f"nsp-env export --run {run} --name {name}"])


def _final_models(run: Path):
    """(model, cvae, card, goal model, goal card) of a run: its last stage's best checkpoint."""
    final = run / "cvae" / "best.safetensors"
    if not final.exists():
        final = run / "collision" / "best.safetensors"
    model, cvae, card = load_nsp(final)
    goal_model, _, goal_card = load_nsp(run / "goal" / "best.safetensors")
    return model, cvae, card, goal_model, goal_card


def _write_card(out_dir: Path, name: str, model, cvae, card: dict, tables: str) -> Path:
    target = save_nsp(out_dir / f"{name}.safetensors", model, cvae, card=card)
    atomic_write_text(
        out_dir / f"{name}.md",
        f"# Model card: `{name}`\n\nNSP-SFM (Goal-Network, Collision-Network, k_env = "
        f"{float(model.k_env.detach()):.2f}, CVAE: {cvae is not None}) trained by this "
        "project's own code.\n\n"
        f"```json\n{json.dumps({k: v for k, v in card.items() if k != 'test'}, indent=2)}\n```\n\n"
        f"{tables}\n",
    )
    return target


def export_checkpoint(
    run: Path,
    name: str = "sdd",
    root: str | os.PathLike | None = None,
    out_dir: Path = CHECKPOINT_DIR,
) -> Path:
    """Copy the run's final checkpoint into ``out_dir`` with validation and test metrics
    (an ETH/UCY fold's run is dispatched to `export_eth_ucy`)."""
    info_path = run / "run.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {}
    if info.get("dataset") == "eth_ucy":
        return export_eth_ucy(run, info["fold"], name, root, out_dir)
    model, cvae, card, goal_model, goal_card = _final_models(run)
    data = load_sdd(root)
    (val, val_fields), (test, test_fields) = data["val"], data["test"]
    val_ade, val_fde = validate(model, val, "collision", val_fields)
    rows = evaluate_sdd(test, test_fields, model, goal_model, cvae, goal_source="ynet")
    # A fixed subset whose deterministic numbers a test recomputes from the shipped file.
    subset = first_windows(test, GOLDEN_SUBSET_AGENTS)
    golden = evaluate_sdd(subset, sdd_fields(subset, root), model, goal_source="ynet")
    golden_row = next(r for r in golden if r.method == "NSP-SFM deterministic")
    gt_rows = evaluate_sdd(test, test_fields, model, goal_model, None, goal_source="gt")
    card = {
        **card,
        "name": name,
        "data": "SDD, the NSP paper's 20-frame windows (sdd/nsp/*.pickle) with neighbours "
        "recovered from TrajNet and the raw annotations",
        "split": {
            "train": "NSP train windows minus the validation videos",
            "validation": list(val.scene_names),
            "test": "NSP test windows (2,123 pedestrians), Y-net goals",
        },
        "command": _run_command(run, name, f"nsp-env train --out {run}"),
        "stages": {s: _stage_log(run, s) for s in ("goal", "collision", "cvae")},
        "goal_stage_best": {k: goal_card.get(k) for k in ("epoch", "val_ade", "val_fde")},
        "validation_gt_goals": {"ade_px": val_ade, "fde_px": val_fde},
        "test": [dataclasses.asdict(r) for r in rows + gt_rows],
        "golden_subset": {
            "first_agents": GOLDEN_SUBSET_AGENTS,
            "agents": subset.num_agents,
            "ade_px": golden_row.ade,
            "fde_px": golden_row.fde,
        },
        "exported": time.strftime("%Y-%m-%d"),
    }
    table = (
        format_table(rows, "NSP SDD test, best of 20 Y-net goals")
        + "\n\n"
        + format_table(gt_rows, "NSP SDD test, ground-truth goal (diagnostic)")
    )
    return _write_card(out_dir, name, model, cvae, card, table)


def export_eth_ucy(
    run: Path,
    fold: str,
    name: str,
    root: str | os.PathLike | None = None,
    out_dir: Path = CHECKPOINT_DIR,
) -> Path:
    """Ship one ETH/UCY leave-one-out fold's checkpoint: validation ADE/FDE in map pixels
    (ground-truth goals, the fold's val folder), test rows in metres (ground-truth goal: a
    diagnostic until a goal sampler is used), and a golden subset of the test windows."""
    from nsp_env.evaluation.eth_ucy import evaluate_eth_ucy, format_eth_ucy_table

    model, cvae, card, goal_model, goal_card = _final_models(run)
    data = load_eth_ucy(fold, root)
    (val, val_fields), (test, test_fields) = data["val"], data["test"]
    val_ade, val_fde = validate(model, val, "collision", val_fields)
    started = time.perf_counter()
    rows = evaluate_eth_ucy(test, test_fields, model, goal_model, cvae, fold=fold, root=root)
    eval_s = time.perf_counter() - started
    subset = first_windows(test, GOLDEN_SUBSET_AGENTS)
    golden = evaluate_eth_ucy(subset, test_fields, model, fold=fold, root=root)
    golden_row = next(r for r in golden if r.method == "NSP-SFM deterministic")
    card = {
        **card,
        "name": name,
        "data": f"ETH/UCY, Social-GAN leave-one-out fold '{fold}', in map pixels through "
        "Y-net's homographies; scored in metres",
        "split": {
            "train": f"eth_ucy/sgan/{fold}/train (windows every 4 frames)",
            "validation": f"eth_ucy/sgan/{fold}/val (windows every 4 frames)",
            "test": f"eth_ucy/sgan/{fold}/test ({test.num_agents} pedestrian-windows, stride 1)",
        },
        "command": _run_command(
            run, name, f"nsp-env train --dataset eth_ucy --fold {fold} --out {run}"
        ),
        "stages": {s: _stage_log(run, s) for s in ("goal", "collision", "cvae")},
        "goal_stage_best": {k: goal_card.get(k) for k in ("epoch", "val_ade", "val_fde")},
        "validation_gt_goals": {"ade_px": val_ade, "fde_px": val_fde},
        "test_evaluation_s": round(eval_s, 1),
        "test": [dataclasses.asdict(r) for r in rows],
        "golden_subset": {
            "first_agents": GOLDEN_SUBSET_AGENTS,
            "agents": subset.num_agents,
            "goals": "gt",
            "ade_m": golden_row.ade,
            "fde_m": golden_row.fde,
        },
        "exported": time.strftime("%Y-%m-%d"),
    }
    table = format_eth_ucy_table(rows, fold, test.num_agents, name)
    return _write_card(out_dir, name, model, cvae, card, table)


def export_goal_sampler(
    run: Path,
    name: str = "goals_sdd",
    root: str | os.PathLike | None = None,
    out_dir: Path = CHECKPOINT_DIR,
    stage: str = "goals",
) -> Path:
    """Ship ``run/<stage>/best.safetensors`` (stage "goals" or "goals_unet") with its
    validation and test best-of-20 goal errors, and NSP-SFM (the shipped ``sdd`` model, or the
    fold's ``eth_ucy_<fold>``) driven by its goals on the test windows."""
    from nsp_env.evaluation.eth_ucy import pixels_to_metres
    from nsp_env.goals import GoalSampler, best_of_k_goal_error
    from nsp_env.goals.checkpoint import load_goal_sampler, save_goal_sampler
    from nsp_env.goals.training import (
        K_GOALS,
        VALIDATION_SEED,
        goal_error,
        protocol_goals,
        scenes_of,
    )
    from nsp_env.goals.unet import GoalUNet

    info_path = run / stage / "run.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {}
    dataset, fold = info.get("dataset", "sdd"), info.get("fold")
    model, card = load_goal_sampler(run / stage / "best.safetensors")
    kind = "U-Net Goal Sampling Network" if isinstance(model, GoalUNet) else "endpoint CVAE"
    prefix = "sdd" if dataset == "sdd" else "eth_ucy"
    data = load_sdd(root) if dataset == "sdd" else load_eth_ucy(fold, root)
    (val, _), (test, test_fields) = data["val"], data["test"]
    val_error = goal_error(GoalSampler(model, scenes_of(val, prefix, root)), val)
    sampler = GoalSampler(model, scenes_of(test, prefix, root))
    goals = protocol_goals(sampler, test, VALIDATION_SEED)
    errors = {"test_best_of_20_goal_error_px": best_of_k_goal_error(goals, test.goals_oracle)}
    lines = [
        f"| validation (selection) | {val_error:.2f} px |",
        f"| **test** | **{float(errors['test_best_of_20_goal_error_px'].mean()):.2f} px** |",
    ]
    if dataset == "sdd":
        ynet = best_of_k_goal_error(test.goals_ynet, test.goals_oracle)
        errors["test_ynet_best_of_20_goal_error_px"] = ynet
        lines.append(f"| test, Y-net's precomputed goals | {float(ynet.mean()):.2f} px |")
        nsp, _, _ = load_nsp(resolve_checkpoint("sdd"))
        rows = evaluate_sdd(test, test_fields, nsp, None, None, goals=goals)
        table = format_table(
            rows, "NSP SDD test, shipped `sdd` model, best of 20 goals from this sampler"
        )
        split = {
            "train": "NSP train windows minus the validation videos",
            "validation": list(val.scene_names),
            "test": f"NSP test windows ({test.num_agents} pedestrians)",
        }
    else:
        goals_m = pixels_to_metres(goals[:, :, None], test, root)[:, :, 0]
        truth_m = pixels_to_metres(test.goals_oracle[:, None], test, root)[:, 0]
        metres = best_of_k_goal_error(goals_m, truth_m)
        errors["test_best_of_20_goal_error_m"] = metres
        lines.append(f"| **test, metres** | **{float(metres.mean()):.3f} m** |")
        # Only NSP-SFM deterministic and the straight line: every method costs 20 rollouts
        # here, and the univ fold alone takes ~30 s per rollout on one thread.
        nsp, _, _ = load_nsp(resolve_checkpoint(f"eth_ucy_{fold}"))
        rows = _eth_ucy_rows_with_goals(nsp, test, test_fields, goals, fold, root)
        table = format_table(
            rows,
            f"ETH/UCY {fold} test ({test.num_agents} pedestrian-windows, metres), shipped "
            f"`eth_ucy_{fold}`, best of 20 goals from this sampler",
        )
        split = {
            "train": f"eth_ucy/sgan/{fold}/train (windows every 4 frames)",
            "validation": f"eth_ucy/sgan/{fold}/val (windows every 4 frames)",
            "test": f"eth_ucy/sgan/{fold}/test ({test.num_agents} pedestrian-windows)",
        }
    goal_model = "unet" if isinstance(model, GoalUNet) else "cvae"
    where = "" if dataset == "sdd" else f" --dataset eth_ucy --fold {fold}"
    card = {
        **card,
        "name": name,
        "model": kind,
        "parameters": sum(p.numel() for p in model.parameters()),
        "data": describe_data(dataset, fold),
        "split": split,
        "command": " && ".join(
            [
                *info.get(
                    "commands",
                    [f"nsp-env train --stage goals --goal-model {goal_model}{where} --out {run}"],
                ),
                f"nsp-env export --run {run} --stage {stage} --name {name}",
            ]
        ),
        # A re-export of a run whose log is gone keeps the training record of its card.
        "training": _stage_log(run, stage) or card.get("training", {}),
        "validation_best_of_20_goal_error_px": val_error,
        **{k: float(v.mean()) for k, v in errors.items()},
        "test_nsp_with_these_goals": [dataclasses.asdict(r) for r in rows],
        "exported": time.strftime("%Y-%m-%d"),
    }
    target = save_goal_sampler(out_dir / f"{name}.safetensors", model, card=card)
    summary = {k: v for k, v in card.items() if not k.startswith("test_nsp")}
    atomic_write_text(
        out_dir / f"{name}.md",
        f"# Model card: `{name}`\n\nGoal sampler ({kind}) trained by this project's own "
        "code; see docs/goals.md.\n\n"
        f"| split | best-of-{K_GOALS} goal error |\n| --- | --- |\n" + "\n".join(lines) + "\n\n"
        f"```json\n{json.dumps(summary, indent=2)}\n```\n\n"
        f"{table}\n",
    )
    return target


@torch.no_grad()
def _eth_ucy_rows_with_goals(nsp, test, fields, goals, fold: str, root) -> list:
    """Straight line to the goal and NSP-SFM deterministic, best of the K ``goals``, metres."""
    from nsp_env.evaluation.eth_ucy import metre_scoring
    from nsp_env.evaluation.scoring import score
    from nsp_env.models.window_rollout import rollout_windows

    scoring = metre_scoring(test, fold, root)
    obs = test.positions[:, 7:8]
    frac = torch.arange(1, 13, dtype=torch.float32).view(1, 1, 12, 1) / 12
    line = obs[None] + (goals[:, :, None] - obs[None]) * frac
    nsp_samples = torch.stack([rollout_windows(nsp, test, g, fields=fields) for g in goals])
    return [
        score("straight line to goal", "ours 20", line, test, scoring),
        score("NSP-SFM deterministic", "ours 20", nsp_samples, test, scoring),
    ]
