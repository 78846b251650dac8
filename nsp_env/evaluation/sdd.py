"""``nsp-env evaluate``: NSP and baselines on the NSP SDD test windows (pixels), and on the SDD
TrajNet test split (`evaluate_trajnet`: pixels and metres, ground-truth goal only).

Goal sources are labelled in every row: "Y-net 20" (the 20 precomputed Y-net goals per agent,
best of 20: the paper's protocol) or "GT" (the ground-truth endpoint, a diagnostic upper bound).
The methods and the scoring are shared with ETH/UCY (`nsp_env.evaluation.scoring`); collision
rates come per window and per video (see there).
"""

from __future__ import annotations

import os

import torch
from torch import Tensor

from nsp_env.datasets.windows import WindowBatch
from nsp_env.evaluation.scoring import (  # re-exported: the SDD names predate scoring.py
    Collision,
    Row,
    Scoring,
    evaluate_methods,
    format_table,
    ultra_sampling,
)
from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel

__all__ = [
    "PAPER_SDD",
    "PAPER_SDD_COLLISION",
    "SDD_SCORING",
    "Collision",
    "Row",
    "evaluate_sdd",
    "evaluate_trajnet",
    "format_table",
    "goal_samples",
    "trajnet_scorings",
    "ultra_sampling",
]

#: Paper numbers (spec 9), SDD, px: ADE / FDE.
PAPER_SDD = {
    "ground truth": None,
    "constant velocity": None,
    "straight line to goal": None,
    "social force k=25 (hand-tuned)": (8.32, 10.97),
    "social force k=50 (hand-tuned)": (7.54, 10.81),
    "NSP goal attraction only": (6.57, 10.68),
    "NSP-SFM deterministic": (6.52, 10.61),
    "NSP-SFM + CVAE (random z)": None,
    "NSP-SFM ultra-sampling (oracle)": (1.78, 3.44),
}


#: Paper collision rate (spec 9.3, Tab. 3), SDD: NSP-SFM 0.42 % (Y-net 0.47 %, S-CSR 0.42 %).
PAPER_SDD_COLLISION = {"NSP-SFM deterministic": 0.0042}
PAPER_SDD_NOTE = (
    "Paper, Tab. 3 (SDD, grouping unstated): R_col Y-net 0.47 %, S-CSR 0.42 %, NSP-SFM 0.42 %."
)

#: SDD in pixels: the paper's radius r = 15 px (2r = 30 px) and 2r = 15 px (spec 8).
SDD_SCORING = Scoring("px", (30.0, 15.0), None, PAPER_SDD, PAPER_SDD_COLLISION)


def goal_samples(batch: WindowBatch, source: str) -> Tensor:
    """``[K, A, 2]`` absolute goals: "ynet" (K = 20) or "gt" (K = 1)."""
    if source == "gt":
        return batch.goals_oracle[None]
    if batch.goals_ynet is None:
        raise ValueError("these windows carry no Y-net goals (only the NSP SDD test set does)")
    return batch.goals_ynet


@torch.no_grad()
def evaluate_sdd(
    batch: WindowBatch,
    fields: dict,
    model: NSPModel | None,
    goal_model: NSPModel | None = None,
    cvae: AlphaCVAE | None = None,
    goal_source: str = "ynet",
    seed: int = 0,
    ultra_candidates: int = 15,
    goals: Tensor | None = None,
    goals_label: str = "ours 20",
) -> list[Row]:
    """Every method on ``batch`` with the given goal source; rows in the paper's order.
    ``goals`` ``[K, A, 2]`` (e.g. from a `nsp_env.goals.GoalSampler`) replace the source, and
    are labelled ``goals_label``."""
    config = model.config if model is not None else NSPConfig.for_dataset("sdd")
    if goals is None:
        goals = goal_samples(batch, goal_source)
        goals_label = "Y-net 20" if goal_source == "ynet" else "GT"
    label = goals_label
    return evaluate_methods(
        batch,
        fields,
        model,
        goal_model,
        cvae,
        goals,
        label,
        [SDD_SCORING],
        config,
        seed,
        ultra_candidates,
    )[0]


def trajnet_scorings(batch: WindowBatch, root: str | os.PathLike | None = None) -> list[Scoring]:
    """Pixel scoring (as `SDD_SCORING`, paper numbers left out: they are for the NSP windows)
    and metre scoring of TrajNet windows: ``metres = pixels * ratio`` per video (the "A" rows of
    ``H_SDD.txt``, the ratio TrajNet's metre files were made with), collisions at 2r = 0.4 m
    (r = 0.2 m, the paper's ETH/UCY radius)."""
    from nsp_env.datasets.trajnet import read_sdd_ratios, trajnet_dir

    ratios = read_sdd_ratios(trajnet_dir(root) / "H_SDD.txt")
    missing = [n for n in batch.scene_names if n not in ratios]
    if missing:
        raise ValueError(f"no metres-per-pixel ratio in H_SDD.txt for {', '.join(missing)}")
    per_scene = torch.tensor([ratios[n] for n in batch.scene_names], dtype=torch.float32)
    per_agent = per_scene[batch.scene_index].view(-1, 1, 1)

    def to_metres(xy_px: Tensor) -> Tensor:
        return xy_px * per_agent

    return [Scoring("px", (30.0, 15.0)), Scoring("m", (0.4,), to_metres)]


@torch.no_grad()
def evaluate_trajnet(
    batch: WindowBatch,
    fields: dict,
    model: NSPModel | None,
    goal_model: NSPModel | None = None,
    cvae: AlphaCVAE | None = None,
    goal_source: str = "gt",
    root: str | os.PathLike | None = None,
    seed: int = 0,
    ultra_candidates: int = 15,
) -> tuple[list[Row], list[Row]]:
    """Every method on the SDD TrajNet test windows (`load_sdd_trajnet`, pixels), ground-truth
    goal only (there are no Y-net goals for these windows): a diagnostic, not the paper's
    protocol. Returns (rows in pixels, rows in metres)."""
    if goal_source != "gt":
        raise ValueError(
            "the TrajNet windows carry no Y-net goals (only the NSP SDD test windows do); "
            "use the ground-truth goal (--goals gt)"
        )
    config = model.config if model is not None else NSPConfig.for_dataset("sdd")
    px, m = evaluate_methods(
        batch,
        fields,
        model,
        goal_model,
        cvae,
        goal_samples(batch, "gt"),
        "GT",
        trajnet_scorings(batch, root),
        config,
        seed,
        ultra_candidates,
    )
    return px, m
