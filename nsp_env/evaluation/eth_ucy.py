"""``nsp-env evaluate --dataset eth_ucy``: NSP and baselines on an ETH/UCY leave-one-out test fold.

The model runs in the pixel space of each scene's map (`nsp_env.datasets.sgan.sgan_to_pixels`);
predictions and ground truth are mapped back to world **metres** per scene with Y-net's
homographies (`Homography.pixel_to_world`) before anything is scored, so ADE / FDE are in metres
and the collision rate uses r = 0.2 m, 2r = 0.4 m (spec 8), in both groupings of
`nsp_env.evaluation.scoring` (per window, per video).

Only the ground-truth goal exists here (no Y-net goals were released for ETH/UCY), so every
table is a diagnostic with the GT goal, not the paper's protocol (best of 20 Y-net goals); the
paper's numbers (spec 9.1-9.3) are printed beside ours for orientation only.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from nsp_env.datasets.sgan import (
    SGAN_FOLDS,
    TEST_SCENE_FOLD,
    load_homography,
)
from nsp_env.datasets.windows import WindowBatch
from nsp_env.evaluation.scoring import Collision, Row, Scoring, evaluate_methods, format_table
from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel

#: The paper's radius on ETH/UCY is r = 0.2 m: a pair collides below 2r = 0.4 m (spec 8).
ETH_UCY_TWO_R_M = 0.4
FOLDS_AND_AVG = (*SGAN_FOLDS, "avg")

#: Spec 9.1 (Tab. 1, best of 20, metres): ADE / FDE.
PAPER_NSP = {
    "eth": (0.25, 0.24),
    "hotel": (0.09, 0.13),
    "univ": (0.21, 0.38),
    "zara1": (0.16, 0.27),
    "zara2": (0.12, 0.20),
    "avg": (0.17, 0.24),
}
PAPER_YNET = {
    "eth": (0.28, 0.33),
    "hotel": (0.10, 0.14),
    "univ": (0.24, 0.41),
    "zara1": (0.17, 0.27),
    "zara2": (0.13, 0.22),
    "avg": (0.18, 0.27),
}
#: Spec 9.2 (Tab. 2, ultra-sampling, metres).
PAPER_NSP_ULTRA = {
    "eth": (0.07, 0.09),
    "hotel": (0.03, 0.07),
    "univ": (0.03, 0.04),
    "zara1": (0.02, 0.04),
    "zara2": (0.02, 0.04),
    "avg": (0.03, 0.06),
}
#: Spec 9.3 (Tab. 3, collision rate on test data, fractions).
_TAB3 = {  # eth, hotel, univ, zara1, zara2, avg (%)
    "NSP-SFM": (0, 0, 1.48, 0, 0.66, 0.43),
    "Y-net": (0, 0, 1.51, 0.82, 1.31, 0.73),
    "S-CSR": (0, 0, 1.82, 0.41, 1.31, 0.71),
}
PAPER_COLLISION = {
    method: {f: v / 100 for f, v in zip(FOLDS_AND_AVG, values, strict=True)}
    for method, values in _TAB3.items()
}


def fold_of(batch: WindowBatch) -> str | None:
    """The leave-one-out fold whose test scenes ``batch`` holds (None if mixed or unknown)."""
    folds = {TEST_SCENE_FOLD.get(name) for name in batch.scene_names}
    return folds.pop() if len(folds) == 1 else None


def pixels_to_metres(
    xy_px: Tensor, batch: WindowBatch, root: str | os.PathLike | None = None
) -> Tensor:
    """``[..., A, T, 2]`` pixels of ``batch``'s agents -> world metres, per scene (homography of
    ``batch.scene_names[scene_index]``)."""
    out = torch.empty_like(xy_px)
    for i, scene in enumerate(batch.scene_names):
        rows = (batch.scene_index == i).nonzero(as_tuple=True)[0]
        if rows.numel():
            h = load_homography(scene, root)
            out.index_copy_(-3, rows, h.pixel_to_world(xy_px.index_select(-3, rows)))
    return out


def paper_numbers(fold: str | None) -> tuple[dict, dict]:
    """(ADE / FDE per method, collision rate per method) of the paper for ``fold``."""
    if fold not in FOLDS_AND_AVG:
        return {}, {}
    ade_fde = {
        "NSP-SFM deterministic": PAPER_NSP[fold],
        "NSP-SFM ultra-sampling (oracle)": PAPER_NSP_ULTRA[fold],
    }
    return ade_fde, {"NSP-SFM deterministic": PAPER_COLLISION["NSP-SFM"][fold]}


def paper_note(fold: str | None, sampled_goals: bool = False) -> str:
    """One line with the paper's other methods for ``fold`` (to read beside the table)."""
    if fold not in FOLDS_AND_AVG:
        return "Paper numbers: none (not a single leave-one-out test fold)."
    y = PAPER_YNET[fold]
    col = ", ".join(f"{m} {100 * PAPER_COLLISION[m][fold]:.2f} %" for m in PAPER_COLLISION)
    return (
        f"Paper ({fold}): Y-net ADE / FDE {y[0]:.2f} / {y[1]:.2f} m (Tab. 1, best of 20 Y-net "
        f"goals); R_col (Tab. 3, grouping unstated) {col}. The paper's NSP-SFM row is best of "
        + (
            "20 with Y-net goals; ours is best of 20 with our sampler's goals."
            if sampled_goals
            else "20 with Y-net goals: not comparable to a GT-goal diagnostic."
        )
    )


def metre_scoring(
    batch_px: WindowBatch, fold: str | None = None, root: str | os.PathLike | None = None
) -> Scoring:
    """Metres via the homographies, 2r = 0.4 m, the paper's numbers for ``fold``."""
    paper, paper_col = paper_numbers(fold)
    return Scoring(
        "m",
        (ETH_UCY_TWO_R_M,),
        lambda xy: pixels_to_metres(xy, batch_px, root),
        paper,
        paper_col,
    )


@torch.no_grad()
def evaluate_eth_ucy(
    batch_px: WindowBatch,
    fields: dict,
    model: NSPModel | None,
    goal_model: NSPModel | None = None,
    cvae: AlphaCVAE | None = None,
    goal_source: str = "gt",
    fold: str | None = None,
    root: str | os.PathLike | None = None,
    seed: int = 0,
    ultra_candidates: int = 15,
    goals: Tensor | None = None,
    goals_label: str = "ours 20",
) -> list[Row]:
    """Every method on ETH/UCY windows in map pixels, scored in **metres** (rows in the paper's
    order, goals "GT", or ``goals`` ``[K, A, 2]`` px from a goal sampler, labelled
    ``goals_label``). ``fold`` picks the paper's numbers (inferred from the scenes when
    None); the social-force baselines use ``model``'s config, else the fold's (spec 9.6)."""
    if goals is None and goal_source != "gt":
        raise ValueError(
            "ETH/UCY has no Y-net goals in this project (none were released); only the "
            "ground-truth goal can be evaluated (--goals gt)"
        )
    if batch_px.units != "px":
        raise ValueError(
            f"evaluate_eth_ucy takes windows in map pixels (sgan_to_pixels), got units "
            f"{batch_px.units!r}"
        )
    fold = fold or fold_of(batch_px)
    if model is not None:
        config = model.config
    else:
        config = NSPConfig.for_dataset(fold if fold in SGAN_FOLDS else "zara1")
    return evaluate_methods(
        batch_px,
        fields,
        model,
        goal_model,
        cvae,
        batch_px.goals_oracle[None] if goals is None else goals,
        "GT" if goals is None else goals_label,
        [metre_scoring(batch_px, fold, root)],
        config,
        seed,
        ultra_candidates,
    )[0]


def eth_ucy_title(fold: str, agents: int, checkpoint: str, goals: str = "gt") -> str:
    """The table title: which fold, and which goals (``"gt"``: a diagnostic)."""
    what = (
        "DIAGNOSTIC with the ground-truth goal, not the paper's protocol (best of 20 Y-net goals)"
        if goals == "gt"
        else "best of 20 goals from our goal sampler (the paper: best of 20 Y-net goals)"
    )
    return (
        f"ETH/UCY {fold} test ({agents} pedestrian-windows, metres), checkpoint {checkpoint}: "
        + what
    )


def format_eth_ucy_table(
    rows: list[Row], fold: str, agents: int, checkpoint: str, goals: str = "gt"
) -> str:
    """`format_table` with the title for the goal source and the paper's other numbers."""
    return format_table(
        rows,
        eth_ucy_title(fold, agents, checkpoint, goals),
        [paper_note(fold, sampled_goals=goals != "gt")],
    )


def average_over_folds(per_fold: Mapping[str, Sequence[Row]]) -> list[Row]:
    """Unweighted mean over folds (the paper's AVG column) of every method present in every
    fold: ADE, FDE and each collision rate (whose ``colliding`` / ``pairs`` are the sums)."""
    folds = list(per_fold)
    if not folds:
        return []
    by_fold = [{r.method: r for r in per_fold[f]} for f in folds]
    paper, paper_col = paper_numbers("avg") if set(folds) == set(SGAN_FOLDS) else ({}, {})
    out = []
    for first in per_fold[folds[0]]:
        rows = [rows[first.method] for rows in by_fold if first.method in rows]
        if len(rows) != len(folds):
            continue
        collisions = tuple(
            dataclasses.replace(
                c,
                colliding=sum(r.collisions[k].colliding for r in rows),
                pairs=sum(r.collisions[k].pairs for r in rows),
                rate=sum(r.collisions[k].rate for r in rows) / len(rows),
            )
            for k, c in enumerate(first.collisions)
        )
        out.append(
            Row(
                first.method,
                first.goals,
                sum(r.ade for r in rows) / len(rows),
                sum(r.fde for r in rows) / len(rows),
                first.units,
                collisions,
                paper.get(first.method),
                paper_col.get(first.method),
            )
        )
    return out


__all__ = [
    "ETH_UCY_TWO_R_M",
    "PAPER_COLLISION",
    "PAPER_NSP",
    "PAPER_NSP_ULTRA",
    "PAPER_YNET",
    "Collision",
    "average_over_folds",
    "evaluate_eth_ucy",
    "eth_ucy_title",
    "fold_of",
    "format_eth_ucy_table",
    "metre_scoring",
    "paper_note",
    "pixels_to_metres",
]
