"""``nsp-env export``: evaluate a training run and ship its checkpoint with a model card."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from pathlib import Path

from nsp_env.evaluation.sdd import evaluate_sdd, format_table
from nsp_env.io import atomic_write_text
from nsp_env.models.checkpoint import load_nsp, save_nsp
from nsp_env.models.registry import CHECKPOINT_DIR
from nsp_env.training.data import first_windows, load_sdd, sdd_fields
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


def export_checkpoint(
    run: Path,
    name: str = "sdd",
    root: str | os.PathLike | None = None,
    out_dir: Path = CHECKPOINT_DIR,
) -> Path:
    """Copy the run's final checkpoint into ``out_dir`` with validation and test metrics."""
    final = run / "cvae" / "best.safetensors"
    if not final.exists():
        final = run / "collision" / "best.safetensors"
    model, cvae, card = load_nsp(final)
    goal_model, _, goal_card = load_nsp(run / "goal" / "best.safetensors")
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
        "command": f"nsp-env train --out {run} && nsp-env export --run {run} --name {name}",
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
    target = save_nsp(out_dir / f"{name}.safetensors", model, cvae, card=card)
    table = (
        format_table(rows, "NSP SDD test, best of 20 Y-net goals")
        + "\n\n"
        + format_table(gt_rows, "NSP SDD test, ground-truth goal (diagnostic)")
    )
    atomic_write_text(
        out_dir / f"{name}.md",
        f"# Model card: `{name}`\n\nNSP-SFM (Goal-Network, Collision-Network, k_env = "
        f"{float(model.k_env.detach()):.2f}, CVAE: {cvae is not None}) trained by this "
        "project's own code.\n\n"
        f"```json\n{json.dumps({k: v for k, v in card.items() if k != 'test'}, indent=2)}\n```\n\n"
        f"{table}\n",
    )
    return target
