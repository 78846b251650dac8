"""``nsp-env train --stage goals``: the endpoint CVAE goal sampler, resumable, selected on
validation (best-of-K goal error), never on test.

Pedestrians are seen in their own heading-aligned frame (`heading_frames`); each epoch sees
every training pedestrian once, mirrored at random (trajectory and terrain patch together), and
writes ``last.pt`` (weights, optimiser,
epoch, best score, torch's RNG state) and a CSV row, and keeps the epoch with the lowest
validation best-of-20 goal error as ``best.safetensors``. After the last epoch the sampling
sigma of z and the walkability of best-of-K goals are chosen on validation (`SIGMA_GRID`,
`choose_sampling`) and stored in the checkpoint's config.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from nsp_env.datasets.windows import WindowBatch
from nsp_env.goals.checkpoint import load_goal_sampler, save_goal_sampler
from nsp_env.goals.endpoint_cvae import EndpointCVAE, EndpointCVAEConfig
from nsp_env.goals.sampler import GoalSampler, best_of_k_goal_error
from nsp_env.goals.unet import GoalUNet, GoalUNetConfig
from nsp_env.runs import (
    budget_spent,
    log_epoch,
    resume_state,
    resumed_wall_s,
    save_last_state,
    truncate_csv_log,
)
from nsp_env.scenes import load_scene
from nsp_env.scenes.scene import Scene

#: z standard deviations tried on validation after training.
SIGMA_GRID = (0.6, 0.8, 1.0, 1.3, 1.6, 2.0, 2.5, 3.0)
#: Largest gradient norm of one update.
GRAD_CLIP = 5.0
#: Goals per pedestrian of the validation / test protocol (the paper's best of 20).
K_GOALS = 20
#: Seed of the validation draws (the same z for every epoch, so epochs compare fairly).
VALIDATION_SEED = 1234


@dataclasses.dataclass(frozen=True)
class GoalTrainConfig:
    """Optimisation settings of the goal-sampler stage."""

    epochs: int = 100
    lr: float = 3e-4
    batch_size: int = 256
    seed: int = 0
    max_minutes: float = 20.0


#: Training defaults per goal model: the U-Net costs ~100x the CVAE per pedestrian.
GOAL_TRAIN_DEFAULTS = {
    "cvae": GoalTrainConfig(),
    "unet": GoalTrainConfig(epochs=40, lr=1e-3, batch_size=64, max_minutes=80.0),
}


def goal_model_config(
    name: str, frame_m_per_px: float | None = None, recon_sigma_px: float | None = None
) -> EndpointCVAEConfig | GoalUNetConfig:
    """The default config of a goal model by its CLI name ("cvae" or "unet"); the CVAE in a
    common metric frame of ``frame_m_per_px`` metres per model pixel when given (an experiment
    that did not help on ETH/UCY, docs/goals.md), else in scene pixels, with the likelihood's
    sigma ``recon_sigma_px`` when given."""
    if name == "cvae":
        config = EndpointCVAEConfig(frame_m_per_px=frame_m_per_px)
        if recon_sigma_px is not None:
            config = dataclasses.replace(config, recon_sigma_px=recon_sigma_px)
        return config
    if name == "unet":
        if frame_m_per_px is not None or recon_sigma_px is not None:
            raise ValueError("frame_m_per_px and recon_sigma_px are options of the endpoint CVAE")
        return GoalUNetConfig()
    raise ValueError(f"unknown goal model {name!r}; choose cvae or unet")


def scenes_of(batch: WindowBatch, prefix: str, root: str | os.PathLike | None) -> list[Scene]:
    """The scenes ``<prefix>/<name>`` of ``batch.scene_names``, in ``scene_index`` order."""
    return [load_scene(f"{prefix}/{name}", root=root) for name in batch.scene_names]


def protocol_goals(
    sampler: GoalSampler,
    batch: WindowBatch,
    seed: int = VALIDATION_SEED,
    sigma: float | None = None,
    walkable: bool | None = None,
) -> torch.Tensor:
    """``[20, A, 2]`` the best-of-20 protocol's goals for ``batch``: condensed (test-time
    sampling), kept to walkable cells or not as the sampler's config says (``walkable``
    overrides it; `choose_sampling` picks it on validation)."""
    generator = torch.Generator().manual_seed(seed)
    config = sampler.model.config
    walkable = config.best_of_k_walkable if walkable is None else walkable
    history = batch.positions[:, : config.obs_len]
    return sampler.sample(
        history, batch.scene_index, K_GOALS, generator, sigma, walkable_only=walkable
    )


def goal_error(
    sampler: GoalSampler,
    batch: WindowBatch,
    seed: int = VALIDATION_SEED,
    sigma: float | None = None,
    walkable: bool | None = None,
) -> float:
    """Mean best-of-20 goal error of ``sampler`` on ``batch`` (`protocol_goals`), px."""
    goals = protocol_goals(sampler, batch, seed, sigma, walkable)
    return float(best_of_k_goal_error(goals, batch.goals_oracle).mean())


def train_goal_sampler(
    out_dir: Path,
    train: WindowBatch,
    val: WindowBatch,
    train_scenes: list[Scene],
    val_scenes: list[Scene],
    config: GoalTrainConfig = GoalTrainConfig(),
    model_config: EndpointCVAEConfig | GoalUNetConfig | None = None,
    resume: bool = True,
    card: dict | None = None,
) -> dict:
    """Train into ``out_dir`` (``last.pt``, ``log.csv``, ``best.safetensors``); returns the
    summary of the selected checkpoint. The model type follows ``model_config``: the endpoint
    CVAE (default) or the U-Net (`GoalUNetConfig`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    last, best_path, log_path = (
        out_dir / "last.pt",
        out_dir / "best.safetensors",
        out_dir / "log.csv",
    )
    torch.manual_seed(config.seed)
    model_config = model_config or EndpointCVAEConfig()
    if isinstance(model_config, GoalUNetConfig):
        model: EndpointCVAE | GoalUNet = GoalUNet(model_config)
    else:
        model = EndpointCVAE(model_config)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    start, best = 0, {"val_goal_error_px": math.inf, "epoch": -1}
    if resume and last.exists():
        # Before resume_state restores the RNG: loading a model draws from it.
        refuse_other_model(best_path, model.config)
    state = resume_state(last) if resume else None
    if state is not None:
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        start, best = int(state["epoch"]) + 1, json.loads(state["best"])
        print(f"resuming goal sampler at epoch {start} (best so far {best})")
    truncate_csv_log(log_path, start)
    wall_before = resumed_wall_s(state, log_path)
    train_sampler, val_sampler = GoalSampler(model, train_scenes), GoalSampler(model, val_scenes)
    history = train.positions[:, : model.config.obs_len]
    goal_px = train.goals_oracle
    started = time.perf_counter()
    for epoch in range(start, config.epochs):
        model.train()
        generator = torch.Generator().manual_seed(config.seed + epoch)
        order = torch.randperm(train.num_agents, generator=generator)
        mirror = torch.rand(train.num_agents, generator=generator) < 0.5
        losses = []
        bar = tqdm(order.split(config.batch_size), desc=f"goals epoch {epoch + 1}/{config.epochs}")
        for rows in bar:
            loss = model.batch_loss(
                train_sampler, history[rows], goal_px[rows], train.scene_index[rows], mirror[rows]
            )
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            # Rare huge gradients (a pedestrian turning back; l_recon with a px-scale sigma)
            # would otherwise undo an epoch's progress.
            torch.nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP)
            optimiser.step()
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{losses[-1]:.2f}")
        val_error = goal_error(val_sampler, val)
        row = {
            "epoch": epoch,
            "train_loss": sum(losses) / len(losses),
            "val_goal_error_px": val_error,
            "wall_s": round(wall := wall_before + time.perf_counter() - started, 1),
        }
        log_epoch(log_path, row)
        if val_error < best["val_goal_error_px"]:
            best = {"val_goal_error_px": val_error, "epoch": epoch}
            save_goal_sampler(best_path, model, card={**(card or {}), **best})
        save_last_state(last, epoch, best, optimiser, wall_s=wall, model=model.state_dict())
        if budget_spent(started, config.max_minutes, epoch):
            break
    if isinstance(model, EndpointCVAE):
        return choose_sampling(best_path, val, val_scenes)
    return load_goal_sampler(best_path)[1]


#: Config fields `choose_sampling` sets after training (not part of what was trained).
TUNED_FIELDS = ("sample_sigma", "best_of_k_walkable")


def refuse_other_model(best_path: Path, config: EndpointCVAEConfig | GoalUNetConfig) -> None:
    """Raise ValueError when the run in ``best_path``'s folder trained another model config
    (resuming would continue its weights under the new settings)."""
    if not best_path.exists():
        return
    saved, _ = load_goal_sampler(best_path)
    old, new = saved.config.to_dict(), config.to_dict()
    differ = sorted(
        k for k in old.keys() | new.keys() if k not in TUNED_FIELDS and old.get(k) != new.get(k)
    )
    if type(saved.config) is not type(config) or differ:
        changes = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in differ)
        raise ValueError(
            f"{best_path.parent} holds a goal sampler trained with another config ({changes}); "
            "pass --no-resume to start over there, or a new --out"
        )


def choose_sampling(best_path: Path, val: WindowBatch, val_scenes: list[Scene]) -> dict:
    """Pick the z sigma (`SIGMA_GRID`) and whether best-of-K goals stay on walkable cells, by
    the validation goal error, and store both in the checkpoint's config.

    Walkability is a choice because the maps fit the data unevenly: 14 % of the SDD validation
    endpoints lie on cells its masks call trees or structure, while the ETH/UCY maps mark
    97-99.9 % of all trajectory points walkable."""
    model, card = load_goal_sampler(best_path)
    sampler = GoalSampler(model, val_scenes)
    errors = {
        (s, w): goal_error(sampler, val, sigma=s, walkable=w)
        for w in (False, True)
        for s in SIGMA_GRID
    }
    sigma, walkable = min(errors, key=errors.get)
    tuned = EndpointCVAE(
        dataclasses.replace(model.config, sample_sigma=sigma, best_of_k_walkable=walkable)
    )
    tuned.load_state_dict(model.state_dict())
    summary = {
        **card,
        "sample_sigma": sigma,
        "best_of_k_walkable": walkable,
        "val_goal_error_px": errors[sigma, walkable],
        "val_goal_error_by_sigma": {str(s): errors[s, walkable] for s in SIGMA_GRID},
        "val_goal_error_by_sigma_other_walkability": {
            str(s): errors[s, not walkable] for s in SIGMA_GRID
        },
    }
    save_goal_sampler(best_path, tuned, card=summary)
    where = "kept on walkable cells" if walkable else "anywhere on the map"
    print(
        f"sampling sigma {sigma}, best-of-{K_GOALS} goals {where}: validation goal error "
        f"{errors[sigma, walkable]:.2f} px"
    )
    return summary
