"""Progressive training of NSP-SFM (paper section 3.3, spec 6), resumable, selected on validation.

Stage "goal" (1): the Goal-Network alone, F = F_goal, l_traj on the 12-step rollout, the 8 dihedral
augmentations. Stage "collision" (2): the Collision-Network and k_env with the Goal-Network frozen,
all three forces, teacher-forced neighbours. Stage "cvae" (3): the CVAE on the frozen model's
one-step residuals alpha (`nsp_env.training.cvae_stage`).

Every epoch writes ``last.pt`` (weights, optimiser, epoch, best score, torch's global RNG state;
loadable with ``weights_only``) and a CSV row; the checkpoint with the best validation ADE
(ground-truth goals, held-out training videos, never the test set) is kept as
``best.safetensors``. Every file is written atomically (`nsp_env.io`). A resumed run continues
bit for bit: epoch e shuffles with seed + e, the RNG state is restored, and the log rows of the
epochs it redoes (those after ``last.pt``) are dropped first, so none is duplicated.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import torch
from tqdm.auto import tqdm

from nsp_env.datasets.windows import WindowBatch
from nsp_env.models.checkpoint import save_nsp
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import Forces, rollout_windows
from nsp_env.physics.environment import ObstacleField
from nsp_env.runs import (
    budget_spent,
    log_epoch,
    resume_state,
    resumed_wall_s,
    save_last_state,
    truncate_csv_log,
)
from nsp_env.training.augment import augment_dihedral
from nsp_env.training.data import scene_distances

STAGES = ("goal", "collision")


@dataclasses.dataclass(frozen=True)
class StageConfig:
    """Optimisation settings of one stage.

    Attributes:
        stage: "goal" or "collision".
        epochs: passes over the (augmented) training windows.
        lr: Adam learning rate (paper range 3e-5 .. 3e-4).
        batch_agents: at most this many agents per update (whole windows stay together).
        seed: seeds the shuffling; epoch e uses seed + e, so a resumed run repeats the order.
        max_minutes: stop (after a complete epoch) once this much wall time has passed.
        k_env_lr: Adam learning rate of the scalar k_env in stage 2, px^2/s^2 per update.
        collision_weight: lambda_col, weight of the intrusion loss (`intrusion_loss`) beside
            l_traj in stage 2, and of the mean intrusion beside ADE in model selection. 0 is
            the paper's objective, whose optimum on SDD is k_nj -> 0 (docs/nsp.md).
        crowd_weight: lambda_crowd, weight of the overlap loss on crossing windows
            (`nsp_env.training.crossings`) beside l_traj in stage 2, and of their mean overlap
            depth beside ADE in model selection. 0 is the paper's objective.
        crowd_agents: pedestrians per crossing window.
        crowd_windows: crossing windows per update (and 8x that many for validation).
        select: "validation" keeps the epoch with the best validation score; "last" keeps the
            last epoch (a refit on training + validation videos for a fixed epoch count).
    """

    stage: str = "goal"
    epochs: int = 30
    lr: float = 3e-4
    batch_agents: int = 512
    seed: int = 0
    max_minutes: float = math.inf
    k_env_lr: float = 0.5
    collision_weight: float = 0.0
    crowd_weight: float = 0.0
    crowd_agents: int = 3
    crowd_windows: int = 64
    select: str = "validation"


def window_batches(
    batch: WindowBatch, max_agents: int, generator: torch.Generator
) -> Iterator[WindowBatch]:
    """Shuffled mini-batches of whole windows, about ``max_agents`` agents each (a window that
    straddles the boundary joins the earlier batch)."""
    windows, inverse = torch.unique(batch.window_id, return_inverse=True)
    order = torch.randperm(len(windows), generator=generator)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(len(order))
    sizes = torch.bincount(inverse, minlength=len(windows))[order]
    group = torch.cumsum(sizes, 0).sub(1).div(max_agents, rounding_mode="floor")  # per window
    agent_group = group[rank[inverse]]
    agent_order = torch.argsort(
        rank[inverse] * 0 + agent_group * len(windows) + rank[inverse], stable=True
    )
    counts = torch.bincount(agent_group)
    for rows in torch.split(agent_order, counts[counts > 0].tolist()):
        yield batch.select(rows)


def displacement_errors(pred: torch.Tensor, truth: torch.Tensor) -> tuple[float, float]:
    """(ADE, FDE) in the units of the inputs, over agents, for ``[A, 12, 2]`` trajectories."""
    err = torch.linalg.vector_norm(pred - truth, dim=-1)
    return float(err.mean()), float(err[:, -1].mean())


def _intrusion(
    pred: torch.Tensor, batch: WindowBatch, collision_distance: torch.Tensor, obs_len: int
) -> torch.Tensor:
    """Per-edge intrusion depth relu(min(d_gt, 2r) - d_pred), px, over the neighbour edges of
    the predicted frames (see `intrusion_loss`)."""
    e = (batch.neighbour_frame >= obs_len).nonzero(as_tuple=True)[0]
    agent, frame = batch.neighbour_agent[e], batch.neighbour_frame[e]
    neighbour = batch.neighbour_positions[e]
    # +1e-6 px^2 keeps the gradient of the distance finite for coincident points.
    d_pred = ((pred[agent, frame - obs_len] - neighbour).square().sum(-1) + 1e-6).sqrt()
    d_true = torch.linalg.vector_norm(batch.positions[agent, frame] - neighbour, dim=-1)
    target = torch.minimum(d_true, collision_distance[batch.scene_index[agent]])
    return torch.relu(target - d_pred)


def intrusion_loss(
    pred: torch.Tensor, batch: WindowBatch, collision_distance: torch.Tensor, obs_len: int = 8
) -> torch.Tensor:
    """l_col, px^2: how much closer than the ground truth the predicted pedestrians come to
    their neighbours, inside the collision distance 2r.

    For every neighbour edge (n, j) at a predicted frame t: relu(min(d*_nj, 2r) - d_nj)^2, with
    d* the ground-truth distance and d the predicted one, summed and divided by the number of
    predicted coordinates, so that it is in the units of l_traj (a mean squared error, px^2).
    The ground truth scores 0, so the loss never pulls a prediction away from the data: it only
    penalises coming closer than the real pedestrian did, e.g. walking into a neighbour that
    the real one avoided. ``collision_distance`` holds 2r per ``batch.scene_names`` entry, px.
    """
    return _intrusion(pred, batch, collision_distance, obs_len).square().sum() / pred.numel()


def mean_intrusion(
    pred: torch.Tensor, batch: WindowBatch, collision_distance: torch.Tensor, obs_len: int = 8
) -> float:
    """Summed intrusion depth per predicted frame of an agent, px (the selection counterpart
    of `intrusion_loss`, in the units of ADE)."""
    return float(_intrusion(pred, batch, collision_distance, obs_len).sum()) / pred[..., 0].numel()


def stage_forces(stage: str) -> Forces:
    """Forces active in a stage."""
    return Forces(collision=False, environment=False) if stage == "goal" else Forces()


@torch.no_grad()
def validate(model: NSPModel, batch: WindowBatch, stage: str, fields) -> tuple[float, float]:
    """Deterministic rollout with ground-truth goals and test-time neighbour rules."""
    ade, fde, _ = validate_with_intrusion(model, batch, stage, fields, None)
    return ade, fde


@torch.no_grad()
def validate_with_intrusion(
    model: NSPModel,
    batch: WindowBatch,
    stage: str,
    fields,
    collision_distance: torch.Tensor | None,
) -> tuple[float, float, float]:
    """(ADE, FDE, mean intrusion) of a deterministic rollout with ground-truth goals and
    test-time neighbour rules; the intrusion is 0 without ``collision_distance``."""
    model.eval()
    pred = rollout_windows(model, batch, forces=stage_forces(stage), fields=fields)
    obs = model.config.obs_len
    ade, fde = displacement_errors(pred, batch.positions[:, obs:])
    if collision_distance is None:
        return ade, fde, 0.0
    return ade, fde, mean_intrusion(pred, batch, collision_distance, obs)


def train_stage(
    model: NSPModel,
    train: WindowBatch,
    val: WindowBatch,
    fields: dict[int, ObstacleField],
    config: StageConfig,
    out_dir: Path,
    resume: bool = True,
    card: dict | None = None,
    val_fields: dict[int, ObstacleField] | None = None,
    collision_distance: dict[str, float] | None = None,
) -> dict:
    """Run one stage; returns its summary (best epoch and validation ADE/FDE).

    ``collision_distance`` maps scene names to 2r in px; it is needed when
    ``config.collision_weight`` or ``config.crowd_weight`` is > 0 (stage 2). The best epoch
    minimises validation ADE + collision_weight x mean intrusion + crowd_weight x mean overlap
    depth on the validation crossing windows (plain validation ADE at the default weights 0).
    """
    if config.stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {config.stage!r}")
    if config.select not in ("validation", "last"):
        raise ValueError(f"select must be 'validation' or 'last', got {config.select!r}")
    weight = config.collision_weight if config.stage == "collision" else 0.0
    crowd_weight = config.crowd_weight if config.stage == "collision" else 0.0
    if weight < 0 or crowd_weight < 0:
        raise ValueError(
            f"collision_weight and crowd_weight must be >= 0, got {weight}, {crowd_weight}"
        )
    if (weight > 0 or crowd_weight > 0) and collision_distance is None:
        raise ValueError(
            "collision_weight or crowd_weight > 0 needs collision_distance (2r per scene, px)"
        )
    crossings = None
    if crowd_weight > 0:
        from nsp_env.training.crossings import CrossingObjective

        crossings = CrossingObjective(
            train, val, collision_distance, config.crowd_agents, config.crowd_windows, config.seed
        )

    def distances(batch: WindowBatch) -> torch.Tensor | None:
        return None if weight == 0 else scene_distances(collision_distance, batch)

    train_distance, val_distance = distances(train), distances(val)
    out_dir.mkdir(parents=True, exist_ok=True)
    last, best_path, log_path = (
        out_dir / "last.pt",
        out_dir / "best.safetensors",
        out_dir / "log.csv",
    )
    trainable = (
        list(model.goal.parameters())
        if config.stage == "goal"
        else [*model.collision.parameters(), model.k_env]
    )
    for p in model.parameters():
        p.requires_grad_(False)
    for p in trainable:
        p.requires_grad_(True)
    if config.stage == "goal":
        optimiser = torch.optim.Adam(trainable, lr=config.lr)
    else:
        # k_env is one scalar of order 65: at the networks' learning rate Adam would move it by
        # ~1e-4 per update, i.e. never; it gets its own rate (and stays >= 0, see below).
        optimiser = torch.optim.Adam(
            [
                {"params": list(model.collision.parameters()), "lr": config.lr},
                {"params": [model.k_env], "lr": config.k_env_lr},
            ]
        )
    start_epoch = 0
    best = {"val_ade": math.inf, "val_fde": math.inf, "val_score": math.inf, "epoch": -1}
    state = resume_state(last) if resume else None
    if state is not None:
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        start_epoch, best = int(state["epoch"]) + 1, json.loads(state["best"])
        print(f"resuming {config.stage} stage at epoch {start_epoch} (best so far {best})")
    truncate_csv_log(log_path, start_epoch)
    wall_before = resumed_wall_s(state, log_path)
    forces = stage_forces(config.stage)
    started = time.perf_counter()
    for epoch in range(start_epoch, config.epochs):
        model.train()
        generator = torch.Generator().manual_seed(config.seed + epoch)
        # Stage 1 sees every window once per epoch under a random dihedral transform.
        data = augment_dihedral(train, generator) if config.stage == "goal" else train
        batches = list(window_batches(data, config.batch_agents, generator))
        crowd = crossings.epoch_batches(epoch, len(batches)) if crossings else [None] * len(batches)
        losses = []
        bar = tqdm(
            list(zip(batches, crowd, strict=True)),
            desc=f"{config.stage} epoch {epoch + 1}/{config.epochs}",
            unit="batch",
        )
        for batch, crossing in bar:
            pred = rollout_windows(model, batch, forces=forces, fields=fields, teacher_forced=True)
            loss = torch.nn.functional.mse_loss(pred, batch.positions[:, model.config.obs_len :])
            if weight > 0:
                loss = loss + weight * intrusion_loss(
                    pred, batch, train_distance, model.config.obs_len
                )
            if crossing is not None:
                loss = loss + crowd_weight * crossings.loss(model, crossing)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            with torch.no_grad():
                model.k_env.clamp_(min=0.0)  # a repulsion strength: project onto k_env >= 0
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{losses[-1]:.2f}")
        val_ade, val_fde, val_intrusion = validate_with_intrusion(
            model, val, config.stage, val_fields or fields, val_distance
        )
        score = val_ade + weight * val_intrusion
        crowd_row = {}
        if crossings is not None:
            overlap, crossing_rate = crossings.validate(model)
            score += crowd_weight * overlap
            crowd_row = {"val_crossing_overlap_px": overlap, "val_crossing_rcol": crossing_rate}
        row = {
            "epoch": epoch,
            "train_loss": sum(losses) / len(losses),
            "val_ade_px": val_ade,
            "val_fde_px": val_fde,
            **({"val_intrusion_px": val_intrusion} if weight > 0 else {}),
            **crowd_row,
            "k_env": float(model.k_env),
            "wall_s": round(wall := wall_before + time.perf_counter() - started, 1),
        }
        log_epoch(log_path, row)
        if config.select == "last" or score < best.get("val_score", best["val_ade"]):
            best = {"val_ade": val_ade, "val_fde": val_fde, "val_score": score, "epoch": epoch}
            save_nsp(best_path, model, card={**(card or {}), "stage": config.stage, **best})
        save_last_state(last, epoch, best, optimiser, wall_s=wall, model=model.state_dict())
        if budget_spent(started, config.max_minutes, epoch):
            break
    return best
