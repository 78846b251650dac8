"""Shared evaluation core: every method's predictions on a set of windows, scored in any units.

`method_predictions` rolls out the methods of the paper's tables (ground truth, constant
velocity, straight line to the goal, hand-tuned social force, NSP goal attraction only, NSP-SFM
deterministic, + CVAE, ultra-sampling) in the model's pixel space; `score` turns one method's
``[K, A, 12, 2]`` samples into a `Row` under a `Scoring` (units conversion, collision
thresholds 2r, the paper's numbers). `evaluate_sdd` (pixels) and `evaluate_eth_ucy` (metres via
the homographies) are thin wrappers around `evaluate_methods`.

Collision rates (spec 8) are computed on the min-ADE sample of each agent, in two groupings:

* **per window**: pairs of agents of the same 20-frame window; R = sum M / sum pairs over windows.
* **per video**: N = the distinct pedestrians of a video that were evaluated, all N (N - 1) / 2
  pairs in the denominator; pairs never predicted in a common window cannot collide, a pair that
  collides in any shared window counts once; R = sum M / sum N (N - 1) / 2 over videos.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping, Sequence

import torch
from torch import Tensor

from nsp_env.datasets.windows import WindowBatch
from nsp_env.evaluation.metrics import best_of_k, video_collision_rate, window_collision_rate
from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import FixedTheta, Forces, rollout_windows

GROUPINGS = ("window", "video")
GROUPING_NOTE = (
    "R_col: min-ADE sample of each agent; *per window*: pairs of the same 20-frame window, "
    "sum M / sum pairs; *per video*: N = distinct pedestrians of a video, sum M / sum N(N-1)/2 "
    "(pairs never in a common window cannot collide)."
)


@dataclasses.dataclass(frozen=True)
class Collision:
    """One collision rate: ``colliding`` of ``pairs`` pairs came closer than ``two_r``."""

    grouping: str  # "window" or "video"
    two_r: float
    units: str
    colliding: int
    pairs: int
    rate: float

    @property
    def label(self) -> str:
        return f"per {self.grouping} 2r={self.two_r:g} {self.units}"


@dataclasses.dataclass(frozen=True)
class Row:
    """One line of a results table (``ade`` / ``fde`` in ``units``)."""

    method: str
    goals: str
    ade: float
    fde: float
    units: str
    collisions: tuple[Collision, ...]
    paper: tuple[float, float] | None
    paper_collision: float | None = None

    def rate(self, grouping: str, two_r: float) -> float:
        """The collision rate of a grouping ("window" / "video") at threshold ``two_r``."""
        for c in self.collisions:
            if c.grouping == grouping and abs(c.two_r - two_r) < 1e-9:
                return c.rate
        raise KeyError(f"no {grouping} collision rate at 2r = {two_r} in row {self.method!r}")

    @property
    def collision_30px(self) -> float:
        """Per-window rate at 2r = 30 px (SDD rows)."""
        return self.rate("window", 30.0)

    @property
    def collision_15px(self) -> float:
        """Per-window rate at 2r = 15 px (SDD rows)."""
        return self.rate("window", 15.0)


@dataclasses.dataclass(frozen=True)
class Scoring:
    """How predictions are scored.

    Attributes:
        units: "px" or "m", the units of ADE / FDE and of ``two_r``.
        two_r: collision thresholds 2r in ``units``.
        to_units: maps ``[..., A, T, 2]`` pixels of the batch's agents to ``units`` (None: the
            identity, for pixel scoring).
        paper: the paper's (ADE, FDE) per method name, in ``units``.
        paper_collision: the paper's collision rate (fraction) per method name.
    """

    units: str
    two_r: tuple[float, ...]
    to_units: Callable[[Tensor], Tensor] | None = None
    paper: Mapping[str, tuple[float, float] | None] = dataclasses.field(default_factory=dict)
    paper_collision: Mapping[str, float] = dataclasses.field(default_factory=dict)


def collisions(
    trajectories: Tensor, batch: WindowBatch, two_r: Sequence[float], units: str
) -> tuple[Collision, ...]:
    """Both groupings at every threshold, for ``[A, T, 2]`` trajectories in ``units``."""
    out = []
    for grouping in GROUPINGS:
        for r2 in two_r:
            if grouping == "window":
                m, pairs = window_collision_rate(trajectories, batch.window_id, r2)
            else:
                m, pairs = video_collision_rate(
                    trajectories, batch.window_id, batch.scene_index, r2, batch.track_id
                )
            out.append(Collision(grouping, float(r2), units, m, pairs, m / pairs if pairs else 0.0))
    return tuple(out)


def score(
    name: str, goals_label: str, samples: Tensor, batch: WindowBatch, scoring: Scoring
) -> Row:
    """Best of K over ``samples`` ``[K, A, 12, 2]`` (pixels) against the batch's frames 8..19."""
    truth = batch.positions[:, 8:]
    if scoring.to_units is not None:
        samples, truth = scoring.to_units(samples), scoring.to_units(truth)
    ade, fde, pick = best_of_k(samples, truth)
    chosen = samples[pick, torch.arange(samples.shape[1])]
    return Row(
        name,
        goals_label,
        float(ade.mean()),
        float(fde.mean()),
        scoring.units,
        collisions(chosen, batch, scoring.two_r, scoring.units),
        scoring.paper.get(name),
        scoring.paper_collision.get(name),
    )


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


def method_predictions(
    batch: WindowBatch,
    fields: dict,
    model: NSPModel | None,
    goal_model: NSPModel | None,
    cvae: AlphaCVAE | None,
    goals: Tensor,
    goals_label: str,
    config: NSPConfig,
    seed: int = 0,
    ultra_candidates: int = 15,
) -> Iterator[tuple[str, str, Tensor]]:
    """``(method, goals label, samples [K, A, 12, 2] px)`` for every method, in the paper's
    order; ``goals`` is ``[K, A, 2]`` absolute pixels. ``ultra_candidates`` 0 skips the
    ultra-sampling oracle. Lazily: one method's samples at a time."""
    obs = batch.positions[:, :8]
    yield "ground truth", "-", batch.positions[None, :, 8:]
    cv = obs[:, -1:] + (obs[:, -1:] - obs[:, -2:-1]) * torch.arange(1, 13).view(1, 12, 1)
    yield "constant velocity", "none", cv[None]
    frac = torch.arange(1, 13, dtype=torch.float32).view(1, 1, 12, 1) / 12
    yield (
        "straight line to goal",
        goals_label,
        obs[None, :, -1:] + (goals[:, :, None] - obs[None, :, -1:]) * frac,
    )

    def over_goals(fn: Callable[[Tensor], Tensor]) -> Tensor:
        return torch.stack([fn(g) for g in goals])

    for k in (25.0, 50.0):
        sf = FixedTheta(0.5, k, 65.0)
        samples = over_goals(
            lambda g, sf=sf: rollout_windows(sf, batch, g, fields=fields, config=config)
        )
        yield f"social force k={k:.0f} (hand-tuned)", goals_label, samples
    if goal_model is not None:
        samples = over_goals(
            lambda g: rollout_windows(goal_model, batch, g, forces=Forces(False, False))
        )
        yield "NSP goal attraction only", goals_label, samples
    if model is not None:
        samples = over_goals(lambda g: rollout_windows(model, batch, g, fields=fields))
        yield "NSP-SFM deterministic", goals_label, samples
    if model is not None and cvae is not None:
        generator = torch.Generator().manual_seed(seed)

        def alpha(step: int, history: Tensor, _pred: Tensor) -> Tensor:
            return cvae.sample(history, generator)

        samples = over_goals(
            lambda g: rollout_windows(model, batch, g, fields=fields, alpha_fn=alpha)
        )
        yield "NSP-SFM + CVAE (random z)", goals_label, samples
        if ultra_candidates:
            samples = over_goals(
                lambda g: ultra_sampling(model, cvae, batch, g, fields, generator, ultra_candidates)
            )
            yield "NSP-SFM ultra-sampling (oracle)", goals_label, samples


@torch.no_grad()
def evaluate_methods(
    batch: WindowBatch,
    fields: dict,
    model: NSPModel | None,
    goal_model: NSPModel | None,
    cvae: AlphaCVAE | None,
    goals: Tensor,
    goals_label: str,
    scorings: Sequence[Scoring],
    config: NSPConfig,
    seed: int = 0,
    ultra_candidates: int = 15,
) -> list[list[Row]]:
    """Every method scored under every ``scorings`` entry: one list of rows per scoring."""
    out: list[list[Row]] = [[] for _ in scorings]
    for name, label, samples in method_predictions(
        batch, fields, model, goal_model, cvae, goals, goals_label, config, seed, ultra_candidates
    ):
        for rows, scoring in zip(out, scorings, strict=True):
            rows.append(score(name, label, samples, batch, scoring))
    return out


def _length(value: float, units: str) -> str:
    return f"{value:.3f}" if units == "m" else f"{value:.2f}"


def format_table(rows: list[Row], title: str, notes: Sequence[str] = ()) -> str:
    """A markdown table with the paper's numbers beside ours; ``notes`` go under it."""
    units = rows[0].units if rows else "px"
    labels = [c.label for c in rows[0].collisions] if rows else []
    head = [
        "method",
        "goals",
        f"ADE {units}",
        f"FDE {units}",
        "paper ADE / FDE",
        *(f"R_col {label}" for label in labels),
        "paper R_col (Tab. 3, grouping unstated)",
    ]
    lines = [
        f"### {title}",
        "",
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" for _ in head) + " |",
    ]
    for r in rows:
        paper = f"{r.paper[0]:.2f} / {r.paper[1]:.2f}" if r.paper else "-"
        paper_col = "-" if r.paper_collision is None else f"{100 * r.paper_collision:.2f} %"
        cells = [
            r.method,
            r.goals,
            _length(r.ade, units),
            _length(r.fde, units),
            paper,
            *(f"{100 * c.rate:.2f} %" for c in r.collisions),
            paper_col,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    for note in (GROUPING_NOTE, *paper_collision_notes(rows), *notes):
        lines += ["", note]
    return "\n".join(lines)


def paper_collision_notes(rows: Sequence[Row]) -> list[str]:
    """One sentence per row carrying a paper R_col: our rate in every grouping beside the ground
    truth's in the same grouping, so that no comparison mixes denominators."""
    truth = next((r for r in rows if r.method == "ground truth"), None)
    notes = []
    for r in rows:
        if r.paper_collision is None:
            continue
        ours = []
        for c in r.collisions:
            gt = (
                ""
                if truth is None
                else f" (ground truth {100 * truth.rate(c.grouping, c.two_r):.2f} %)"
            )
            ours.append(f"{100 * c.rate:.2f} % {c.label}{gt}")
        notes.append(
            f"Paper R_col for {r.method}: {100 * r.paper_collision:.2f} % (grouping unstated); "
            f"ours: {'; '.join(ours)}. Compare like with like: each of our rates beside the "
            "ground truth's in the same grouping."
        )
    return notes
