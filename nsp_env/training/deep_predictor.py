"""Train the black-box LSTM predictor (`nsp_env.models.deep_predictor`) on the NSP SDD windows.

Same data as NSP (`nsp_env.datasets.sdd_nsp_splits`): train on the NSP training windows minus the
held-out validation videos, select the epoch with the lowest validation ADE, report test ADE / FDE
once with that epoch. Loss: the mean Euclidean error over the 12 predicted positions (ADE), with a
random dihedral transform of every trajectory each epoch (the 8 augmentations NSP's stage 1 uses).
Deterministic: single thread, every random draw from seeded generators.

    python -m nsp_env.training.deep_predictor --out nsp_env/checkpoints/lstm_predictor.safetensors

writes the checkpoint and a model card next to it (``.md``, with the data, the command, the wall
time and the validation / test ADE / FDE, and the constant-velocity baseline for reference).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import torch
from torch import Tensor

from nsp_env.io import atomic_write_text
from nsp_env.models.deep_predictor import (
    LSTMPredictor,
    LSTMPredictorConfig,
    save_lstm_predictor,
)
from nsp_env.training.augment import dihedral_matrices


@dataclasses.dataclass(frozen=True)
class PredictorTrainConfig:
    """Optimisation settings.

    Attributes:
        epochs: passes over the training windows.
        batch_size: trajectories per update.
        lr: Adam learning rate (cosine decay to ``lr / 20`` over ``epochs``).
        weight_decay: Adam weight decay.
        seed: seeds initialisation, shuffling and augmentation.
        max_minutes: stop after the epoch that passes this wall time (then the run is no longer
            reproducible by epoch count alone; the card records the epochs actually run).
        augment: apply a random dihedral transform per trajectory per epoch.
    """

    epochs: int = 200
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 0.0
    seed: int = 0
    max_minutes: float = 9.0
    augment: bool = True


def displacement_errors(pred: Tensor, truth: Tensor) -> tuple[float, float]:
    """(ADE, FDE): mean L2 error over all frames, and at the last frame."""
    err = torch.linalg.vector_norm(pred - truth, dim=-1)
    return float(err.mean()), float(err[:, -1].mean())


@torch.no_grad()
def evaluate(model: LSTMPredictor, positions: Tensor, chunk: int = 4096) -> tuple[float, float]:
    """ADE / FDE of ``model`` on ``[A, 20, 2]`` windows (frames 0..7 in, 8..19 scored)."""
    model.eval()
    obs = model.config.obs_len
    pred = torch.cat(
        [model(positions[i : i + chunk, :obs]) for i in range(0, len(positions), chunk)]
    )
    return displacement_errors(pred, positions[:, obs:])


def constant_velocity(positions: Tensor, obs: int = 8, pred: int = 12) -> Tensor:
    """The constant-velocity baseline of `nsp_env.evaluation.sdd`."""
    last, prev = positions[:, obs - 1 : obs], positions[:, obs - 2 : obs - 1]
    return last + (last - prev) * torch.arange(1, pred + 1, dtype=positions.dtype).view(1, pred, 1)


def train_predictor(
    train: Tensor,
    val: Tensor,
    model_config: LSTMPredictorConfig | None = None,
    config: PredictorTrainConfig | None = None,
    log=print,
) -> tuple[LSTMPredictor, dict]:
    """Train on ``train`` ``[A, 20, 2]`` windows, select on ``val``; returns (best model, log)."""
    config = config or PredictorTrainConfig()
    torch.manual_seed(config.seed)
    model = LSTMPredictor(model_config)
    obs = model.config.obs_len
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimiser, T_max=max(1, config.epochs), eta_min=config.lr / 20
    )
    mats = dihedral_matrices().to(train)
    shuffle = torch.Generator().manual_seed(config.seed + 1)
    start = time.perf_counter()
    best = (math.inf, math.inf)
    best_state, best_epoch, history = None, -1, []
    for epoch in range(config.epochs):
        model.train()
        data = train
        if config.augment:
            pick = torch.randint(len(mats), (len(train),), generator=shuffle)
            data = torch.einsum("aij,atj->ati", mats[pick], train - train[:, :1]) + train[:, :1]
        order = torch.randperm(len(data), generator=shuffle)
        total, count = 0.0, 0
        for i in range(0, len(order), config.batch_size):
            batch = data[order[i : i + config.batch_size]]
            pred = model(batch[:, :obs])
            loss = torch.linalg.vector_norm(pred - batch[:, obs:], dim=-1).mean()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimiser.step()
            total += loss.item() * len(batch)
            count += len(batch)
        schedule.step()
        val_ade, val_fde = evaluate(model, val)
        wall = time.perf_counter() - start
        history.append(
            {
                "epoch": epoch,
                "train_ade": total / count,
                "val_ade": val_ade,
                "val_fde": val_fde,
                "wall_s": round(wall, 1),
            }
        )
        if val_ade < best[0]:
            best, best_epoch = (val_ade, val_fde), epoch
            best_state = copy.deepcopy(model.state_dict())
        log(
            f"epoch {epoch:3d}  train ADE {total / count:6.2f}  val ADE {val_ade:6.2f} "
            f"FDE {val_fde:6.2f}  best {best[0]:6.2f} (epoch {best_epoch})  {wall:5.0f} s"
        )
        if wall > 60 * config.max_minutes:
            log(f"stopping: {wall / 60:.1f} min > max_minutes = {config.max_minutes}")
            break
    model.load_state_dict(best_state)
    model.eval()
    info = {
        "best_epoch": best_epoch,
        "epochs_run": len(history),
        "val_ade_px": best[0],
        "val_fde_px": best[1],
        "wall_s": round(time.perf_counter() - start, 1),
        "log": history,
    }
    return model, info


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m nsp_env.training.deep_predictor", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", type=Path, required=True, help="checkpoint .safetensors path")
    parser.add_argument("--data", default=None, help="dataset root (else NSP_DATA)")
    parser.add_argument("--epochs", type=int, default=PredictorTrainConfig.epochs)
    parser.add_argument("--batch-size", type=int, default=PredictorTrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=PredictorTrainConfig.lr)
    parser.add_argument("--seed", type=int, default=PredictorTrainConfig.seed)
    parser.add_argument("--max-minutes", type=float, default=PredictorTrainConfig.max_minutes)
    parser.add_argument("--hidden", type=int, default=LSTMPredictorConfig.hidden_dim)
    parser.add_argument("--embed", type=int, default=LSTMPredictorConfig.embed_dim)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)

    from nsp_env.datasets import sdd_nsp_splits

    splits = sdd_nsp_splits(args.data)
    train, val, test = (splits[k].positions.to(torch.float32) for k in ("train", "val", "test"))
    model_config = LSTMPredictorConfig(hidden_dim=args.hidden, embed_dim=args.embed)
    config = PredictorTrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        max_minutes=args.max_minutes,
    )
    model, info = train_predictor(train, val, model_config, config)
    test_ade, test_fde = evaluate(model, test)  # reported once, with the selected epoch
    cv_ade, cv_fde = displacement_errors(constant_velocity(test), test[:, 8:])
    command = "python -m nsp_env.training.deep_predictor " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    card = {
        "name": args.out.stem,
        "model": "LSTM encoder-decoder on relative displacements (obs 8 -> 12 future), no "
        "neighbours, no map, no goal",
        "parameters": model.n_parameters,
        "data": "SDD, the NSP paper's 20-frame windows (sdd/nsp/*.pickle), image pixels",
        "split": {
            "train": f"NSP train windows minus the validation videos ({len(train)} trajectories)",
            "validation": list(splits["val"].scene_names) + [f"{len(val)} trajectories"],
            "test": f"NSP test windows ({len(test)} trajectories)",
        },
        "train_config": dataclasses.asdict(config),
        "command": command,
        "threads": args.threads,
        "wall_s": info["wall_s"],
        "best_epoch": info["best_epoch"],
        "epochs_run": info["epochs_run"],
        "validation": {"ade_px": info["val_ade_px"], "fde_px": info["val_fde_px"]},
        "test": {"ade_px": test_ade, "fde_px": test_fde},
        "test_constant_velocity": {"ade_px": cv_ade, "fde_px": cv_fde},
        "trained": time.strftime("%Y-%m-%d"),
    }
    path = save_lstm_predictor(args.out, model, card)
    size_kb = os.path.getsize(path) / 1024
    card_text = _model_card(card, info["log"], size_kb)
    atomic_write_text(path.with_suffix(".md"), card_text)
    print(f"wrote {path} ({size_kb:.0f} KiB): test ADE {test_ade:.2f} px, FDE {test_fde:.2f} px")
    return 0


def _model_card(card: dict, log: list[dict], size_kb: float) -> str:
    test, val, cv = card["test"], card["validation"], card["test_constant_velocity"]
    rows = "\n".join(
        f"| {r['epoch']} | {r['train_ade']:.2f} | {r['val_ade']:.2f} | {r['val_fde']:.2f} | "
        f"{r['wall_s']:.0f} |"
        for r in log
    )
    return f"""# Model card: `{card["name"]}`

A black-box deep trajectory predictor, so that benchmarks can contrast NSP with a pure
deep-learning model as the paper does: {card["model"]}.
`nsp_env.models.deep_predictor.LSTMPredictor`, {card["parameters"]:,} parameters, {size_kb:.0f} KiB.
Use it as a closed-loop policy with `policies.predictor.lstm_predictor_policy()`.

* **Data**: {card["data"]}.
* **Split**: train = {card["split"]["train"]}; validation = held-out training videos
  {", ".join(card["split"]["validation"])}; test = {card["split"]["test"]}.
* **Command**: `{card["command"]}` ({card["threads"]} CPU thread).
* **Wall time**: {card["wall_s"] / 60:.1f} min for {card["epochs_run"]} epochs; selected
  epoch {card["best_epoch"]} (lowest validation ADE).
* **Loss**: mean L2 error over the 12 future positions; one random dihedral transform per
  trajectory per epoch; Adam, cosine learning-rate decay.

| split | ADE (px) | FDE (px) |
| --- | --- | --- |
| validation (selected epoch) | {val["ade_px"]:.2f} | {val["fde_px"]:.2f} |
| **test** (reported once) | **{test["ade_px"]:.2f}** | **{test["fde_px"]:.2f}** |
| test, constant velocity (reference) | {cv["ade_px"]:.2f} | {cv["fde_px"]:.2f} |

Deterministic single-sample prediction (no goal, best-of-1), so compare it with NSP's
deterministic rows evaluated the same way, not with best-of-20 numbers.

```json
{json.dumps({k: v for k, v in card.items() if k not in ("split",)}, indent=2)}
```

## Training log

| epoch | train ADE | val ADE | val FDE | wall (s) |
| --- | --- | --- | --- | --- |
{rows}
"""


if __name__ == "__main__":
    raise SystemExit(main())
