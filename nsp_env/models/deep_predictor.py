"""A black-box deep trajectory predictor: an LSTM encoder-decoder on relative displacements.

The contrast to NSP that the paper draws: no forces, no goal, no map, no neighbours; the network
sees one pedestrian's 8 observed positions and regresses its 12 future ones. It is trained by this
project on the same NSP SDD windows as NSP (`nsp_env.training.deep_predictor`) and shipped as
``nsp_env/checkpoints/lstm_predictor.safetensors`` (model card: ``lstm_predictor.md``).

Architecture (all sizes in `LSTMPredictorConfig`):

* inputs: the 7 displacements d_t = p_t - p_{t-1} of the observed frames, divided by ``scale``;
* encoder: Linear(2, E) -> ReLU -> LSTM(E, H) over the 7 displacements;
* decoder: an LSTMCell(E, H) started from the encoder's (h, c) and fed its own previous output
  (first input: the last observed displacement), Linear(H, 2) -> the next displacement;
* output: p_7 + cumulative sum of the 12 predicted displacements x ``scale``, absolute.

Positions are in the units the checkpoint was trained on (``units``: SDD image pixels for the
shipped one) at dt = 0.4 s. The model is deterministic and translation invariant by construction.
Use it as a closed-loop policy with `policies.predictor.PredictorPolicy` (or
`policies.predictor.lstm_predictor_policy`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from nsp_env.models.checkpoint import (
    CheckpointError,
    atomic_write,
    check_shapes_first,
    read_header,
)
from nsp_env.models.dict_config import DictConfig

FORMAT = "nsp-env/lstm-predictor"
SCHEMA_VERSION = 1


@dataclasses.dataclass(frozen=True)
class LSTMPredictorConfig(DictConfig):
    """Architecture and units of an `LSTMPredictor`.

    Attributes:
        obs_len: observed frames (8).
        pred_len: predicted frames (12).
        embed_dim: E, width of the displacement embedding.
        hidden_dim: H, LSTM width.
        scale: displacements are divided by this before entering the network (units per step).
        units: length unit of positions ("px": image pixels).
        dt: seconds between frames.
    """

    obs_len: int = 8
    pred_len: int = 12
    embed_dim: int = 64
    hidden_dim: int = 128
    scale: float = 10.0
    units: str = "px"
    dt: float = 0.4


class LSTMPredictor(nn.Module):
    """LSTM encoder-decoder: ``[N, 8, 2]`` observed positions -> ``[N, 12, 2]`` future positions."""

    def __init__(self, config: LSTMPredictorConfig | None = None):
        super().__init__()
        self.config = config or LSTMPredictorConfig()
        e, h = self.config.embed_dim, self.config.hidden_dim
        self.embed = nn.Sequential(nn.Linear(2, e), nn.ReLU())
        self.encoder = nn.LSTM(e, h, batch_first=True)
        self.decoder = nn.LSTMCell(e, h)
        self.head = nn.Linear(h, 2)

    def forward(self, history: Tensor) -> Tensor:
        """Predict the future of every trajectory in ``history`` (absolute positions)."""
        cfg = self.config
        if history.ndim != 3 or history.shape[1:] != (cfg.obs_len, 2):
            raise ValueError(
                f"history must be [N, {cfg.obs_len}, 2] positions, got {list(history.shape)}"
            )
        if history.shape[0] == 0:
            return history.new_zeros(0, cfg.pred_len, 2)
        steps = (history[:, 1:] - history[:, :-1]) / cfg.scale  # [N, 7, 2]
        _, (h, c) = self.encoder(self.embed(steps))
        h, c = h[0], c[0]
        step = steps[:, -1]
        out = []
        for _ in range(cfg.pred_len):
            h, c = self.decoder(self.embed(step), (h, c))
            step = self.head(h)
            out.append(step)
        displacement = torch.stack(out, 1) * cfg.scale
        return history[:, -1:] + displacement.cumsum(1)

    @torch.no_grad()
    def predict(self, history: Tensor) -> Tensor:
        """`forward` without gradients, in eval mode (what a policy calls)."""
        was_training = self.training
        self.eval()
        try:
            return self(history.to(next(self.parameters()).dtype))
        finally:
            self.train(was_training)

    @property
    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def save_lstm_predictor(
    path: str | os.PathLike, model: LSTMPredictor, card: dict[str, Any] | None = None
) -> Path:
    """Write weights, config and model card to a safetensors file, atomically."""
    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    metadata = {
        "format": FORMAT,
        "schema_version": str(SCHEMA_VERSION),
        "config": json.dumps(model.config.to_dict()),
        "card": json.dumps(card or {}),
    }
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
    path.chmod(0o644)  # a shipped package file, readable by everyone
    return path


def load_lstm_predictor(
    name_or_path: str | os.PathLike = "lstm_predictor", device: str | torch.device = "cpu"
) -> tuple[LSTMPredictor, dict[str, Any]]:
    """(model in eval mode, model card) from a shipped name or a ``.safetensors`` path."""
    from nsp_env.models.registry import resolve_checkpoint

    path = resolve_checkpoint(name_or_path)
    meta = read_header(path)
    if meta.get("format") != FORMAT:
        raise CheckpointError(
            f"{path} is not an LSTM predictor checkpoint (format {meta.get('format')!r}); "
            "write one with `python -m nsp_env.training.deep_predictor`"
        )
    if int(meta.get("schema_version", -1)) != SCHEMA_VERSION:
        raise CheckpointError(
            f"{path} has LSTM predictor schema version {meta.get('schema_version')}; this "
            f"nsp-env reads version {SCHEMA_VERSION}"
        )
    try:
        config = LSTMPredictorConfig.from_dict(json.loads(meta["config"]))
    except (KeyError, ValueError, TypeError) as err:
        raise CheckpointError(f"{path}: unreadable LSTM predictor checkpoint: {err}") from None
    check_shapes_first(
        path, lambda: LSTMPredictor(config), mismatch="weights do not match its config"
    )  # before allocating the real model
    try:
        tensors = load_file(str(path), device=str(device))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path}: unreadable LSTM predictor checkpoint: {err}") from None
    model = LSTMPredictor(config).to(device)
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not match its config ({err})") from None
    return model.eval(), json.loads(meta.get("card", "{}"))
