"""``nsp-env evaluate``: NSP and baselines on the NSP SDD test windows (pixels).

Goal sources are labelled in every row: "Y-net 20" (the 20 precomputed Y-net goals per agent,
best of 20: the paper's protocol) or "GT" (the ground-truth endpoint, a diagnostic upper bound).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch
from torch import Tensor

from nsp_env.datasets.windows import WindowBatch
from nsp_env.evaluation.metrics import best_of_k, window_collision_rate
from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import FixedTheta, Forces, rollout_windows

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


@dataclasses.dataclass(frozen=True)
class Row:
    """One line of the results table."""

    method: str
    goals: str
    ade: float
    fde: float
    collision_30px: float
    collision_15px: float
    paper: tuple[float, float] | None


Predictor = Callable[[Tensor], Tensor]  # goals [A, 2] -> future [A, 12, 2]


def _collision(pred: Tensor, batch: WindowBatch, threshold: float) -> float:
    m, pairs = window_collision_rate(pred, batch.window_id, threshold)
    return m / pairs if pairs else 0.0


def _score(name: str, goals_label: str, samples: Tensor, batch: WindowBatch) -> Row:
    truth = batch.positions[:, 8:]
    ade, fde, pick = best_of_k(samples, truth)
    chosen = samples[pick, torch.arange(samples.shape[1])]
    return Row(
        name,
        goals_label,
        float(ade.mean()),
        float(fde.mean()),
        _collision(chosen, batch, 30.0),
        _collision(chosen, batch, 15.0),
        PAPER_SDD.get(name),
    )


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
) -> list[Row]:
    """Every method on ``batch`` with the given goal source; rows in the paper's order."""
    config = model.config if model is not None else NSPConfig.for_dataset("sdd")
    goals = goal_samples(batch, goal_source)
    label = "Y-net 20" if goal_source == "ynet" else "GT"
    obs = batch.positions[:, :8]
    rows = [_score("ground truth", "-", batch.positions[None, :, 8:], batch)]

    cv = obs[:, -1:] + (obs[:, -1:] - obs[:, -2:-1]) * torch.arange(1, 13).view(1, 12, 1)
    rows.append(_score("constant velocity", "none", cv[None], batch))
    frac = torch.arange(1, 13, dtype=torch.float32).view(1, 1, 12, 1) / 12
    line = obs[None, :, -1:] + (goals[:, :, None] - obs[None, :, -1:]) * frac
    rows.append(_score("straight line to goal", label, line, batch))

    def over_goals(fn: Callable[[Tensor], Tensor]) -> Tensor:
        return torch.stack([fn(g) for g in goals])

    for k in (25.0, 50.0):
        sf = FixedTheta(0.5, k, 65.0)
        samples = over_goals(
            lambda g, sf=sf: rollout_windows(sf, batch, g, fields=fields, config=config)
        )
        rows.append(_score(f"social force k={k:.0f} (hand-tuned)", label, samples, batch))
    if goal_model is not None:
        samples = over_goals(
            lambda g: rollout_windows(goal_model, batch, g, forces=Forces(False, False))
        )
        rows.append(_score("NSP goal attraction only", label, samples, batch))
    if model is not None:
        samples = over_goals(lambda g: rollout_windows(model, batch, g, fields=fields))
        rows.append(_score("NSP-SFM deterministic", label, samples, batch))
    if model is not None and cvae is not None:
        generator = torch.Generator().manual_seed(seed)

        def alpha(step: int, history: Tensor, _pred: Tensor) -> Tensor:
            return cvae.sample(history, generator)

        samples = over_goals(
            lambda g: rollout_windows(model, batch, g, fields=fields, alpha_fn=alpha)
        )
        rows.append(_score("NSP-SFM + CVAE (random z)", label, samples, batch))
        rows.append(
            _score(
                "NSP-SFM ultra-sampling (oracle)",
                label,
                over_goals(
                    lambda g: ultra_sampling(
                        model, cvae, batch, g, fields, generator, ultra_candidates
                    )
                ),
                batch,
            )
        )
    return rows


def ultra_sampling(
    model: NSPModel,
    cvae: AlphaCVAE,
    batch: WindowBatch,
    goals: Tensor,
    fields: dict,
    generator: torch.Generator,
    candidates: int = 15,
) -> Tensor:
    """The paper's ultra-sampling as implemented (spec 4): at every step, ``candidates`` alphas
    (one forced to zero) and the one closest to that step's GROUND TRUTH is kept. An oracle:
    it selects against the future, so it is labelled as such everywhere."""
    truth = batch.positions[:, 8:]

    def alpha(step: int, history: Tensor, pred: Tensor) -> Tensor:
        draws = torch.stack([cvae.sample(history, generator) for _ in range(candidates - 1)])
        draws = torch.cat([torch.zeros_like(draws[:1]), draws])  # [C, A, 2]
        err = torch.linalg.vector_norm(pred[None] + draws - truth[None, :, step], dim=-1)
        return draws[err.argmin(0), torch.arange(draws.shape[1])]

    return rollout_windows(model, batch, goals, fields=fields, alpha_fn=alpha)


def format_table(rows: list[Row], title: str) -> str:
    """A markdown table with the paper's numbers beside ours."""
    lines = [
        f"### {title}",
        "",
        "| method | goals | ADE px | FDE px | paper ADE / FDE | R_col 2r=30 px | R_col 2r=15 px |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        paper = f"{r.paper[0]:.2f} / {r.paper[1]:.2f}" if r.paper else "-"
        lines.append(
            f"| {r.method} | {r.goals} | {r.ade:.2f} | {r.fde:.2f} | {paper} | "
            f"{100 * r.collision_30px:.2f} % | {100 * r.collision_15px:.2f} % |"
        )
    return "\n".join(lines)
