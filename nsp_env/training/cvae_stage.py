"""Stage 3: the CVAE on the frozen NSP model's one-step residuals (spec 4, 6).

For every window and step i = 0..11 the frozen model, fed the ground-truth state of frame 7 + i
(LSTMs and neighbours too), predicts p-bar of frame 8 + i; alpha = p_GT - p-bar is the target and
the 8 ground-truth positions i..7+i are the condition. These residuals are computed once, so the
CVAE then trains as a plain conditional density model on (history, alpha) pairs.

Loss: the paper's l_cvae, ||alpha~ - alpha||^2 (scaled by 0.005) + lambda KL, both averaged over
samples (the NSP code sums the KL over a whole scene, which makes its weight depend on the scene's
size). Selection: the lowest validation loss, on held-out training videos.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from nsp_env.datasets.windows import WindowBatch
from nsp_env.models.checkpoint import load_nsp, save_nsp
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel
from nsp_env.models.window_rollout import rollout_windows
from nsp_env.runs import (
    budget_spent,
    log_epoch,
    resume_state,
    resumed_wall_s,
    save_last_state,
    truncate_csv_log,
)


@torch.no_grad()
def residual_samples(
    model: NSPModel, batch: WindowBatch, fields: dict
) -> tuple[torch.Tensor, torch.Tensor]:
    """(history ``[A * 12, 8, 2]`` absolute px, alpha ``[A * 12, 2]`` px) of the frozen model."""
    model.eval()
    p_bar = rollout_windows(model, batch, fields=fields, teacher_forced=True, one_step=True)
    truth = batch.positions[:, 8:]
    alpha = truth - p_bar  # [A, 12, 2]
    history = batch.positions.unfold(1, 8, 1)[:, :12].permute(0, 1, 3, 2)  # [A, 12, 8, 2]
    return history.reshape(-1, 8, 2), alpha.reshape(-1, 2)


def _loss(cvae: AlphaCVAE, history, alpha, kl_weight: float = 1.0) -> torch.Tensor:
    alpha_hat, mu, logvar = cvae(history, alpha)
    scale = cvae.config.cvae_data_scale
    recon = ((alpha_hat - alpha) * scale).pow(2).sum(-1).mean()
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(-1)).mean()
    return recon + kl_weight * kl


def train_cvae(
    out: Path,
    data: dict,
    epochs: int | None = None,
    lr: float | None = None,
    seed: int = 0,
    resume: bool = True,
    batch_size: int = 1024,
    max_minutes: float = 20.0,
    kl_weight: float = 1.0,
    command: str | None = None,
) -> dict:
    """Train the CVAE on top of ``out/collision/best.safetensors``; writes ``out/cvae/``.

    ``command``: the command line that runs this stage, for the model card.

    ``kl_weight`` is lambda of l_cvae (the paper: 1). With the 0.005 position scale the
    reconstruction term is ~1e-4 per sample, so at lambda = 1 the KL term wins and the posterior
    collapses (alpha-tilde barely depends on z); docs/nsp.md gives the measured effect.
    """
    if kl_weight < 0:
        raise ValueError(f"kl_weight must be >= 0, got {kl_weight}")
    source = out / "collision" / "best.safetensors"
    if not source.exists():
        raise FileNotFoundError(f"{source} is missing: run `nsp-env train --stage collision` first")
    model, _, card = load_nsp(source)
    stage_dir = out / "cvae"
    stage_dir.mkdir(parents=True, exist_ok=True)
    (train, train_fields), (val, val_fields) = data["train"], data["val"]
    h_train, a_train = residual_samples(model, train, train_fields)
    h_val, a_val = residual_samples(model, val, val_fields)
    print(
        f"alpha residuals: train {len(a_train)}, val {len(a_val)}, "
        f"train |alpha| mean {float(a_train.norm(dim=-1).mean()):.2f} px"
    )
    torch.manual_seed(seed)  # the CVAE's reparameterisation noise during training
    cvae = AlphaCVAE(model.config)
    optimiser = torch.optim.Adam(cvae.parameters(), lr=lr or 1e-4)
    epochs = epochs or 60
    last, best_path, log_path = (
        stage_dir / "last.pt",
        stage_dir / "best.safetensors",
        stage_dir / "log.csv",
    )
    start, best = 0, {"val_loss": math.inf, "epoch": -1}
    # The training noise comes from torch's global RNG, which validation re-seeds every epoch;
    # last.pt carries its state so that a resumed run draws the same noise.
    state = resume_state(last) if resume else None
    if state is not None:
        cvae.load_state_dict(state["cvae"])
        optimiser.load_state_dict(state["optimiser"])
        start, best = int(state["epoch"]) + 1, json.loads(state["best"])
    truncate_csv_log(log_path, start)
    wall_before = resumed_wall_s(state, log_path)
    started = time.perf_counter()
    for epoch in range(start, epochs):
        cvae.train()
        generator = torch.Generator().manual_seed(seed + epoch)
        order = torch.randperm(len(a_train), generator=generator)
        losses = []
        for rows in tqdm(order.split(batch_size), desc=f"cvae epoch {epoch + 1}/{epochs}"):
            loss = _loss(cvae, h_train[rows], a_train[rows], kl_weight)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            losses.append(float(loss.detach()))
        cvae.eval()
        with torch.no_grad():
            torch.manual_seed(seed)
            val_loss = float(_loss(cvae, h_val, a_val, kl_weight))
        row = {
            "epoch": epoch,
            "train_loss": sum(losses) / len(losses),
            "val_loss": val_loss,
            "wall_s": round(wall := wall_before + time.perf_counter() - started, 1),
        }
        log_epoch(log_path, row)
        if val_loss < best["val_loss"]:
            best = {"val_loss": val_loss, "epoch": epoch}
            save_nsp(
                best_path,
                model,
                cvae,
                card={
                    **card,
                    "stage": "cvae",
                    "cvae": {
                        **best,
                        "kl_weight": kl_weight,
                        **({"command": command} if command else {}),
                    },
                },
            )
        save_last_state(last, epoch, best, optimiser, wall_s=wall, cvae=cvae.state_dict())
        if budget_spent(started, max_minutes, epoch):
            break
    return best
