"""Goal-sampler checkpoints: one safetensors file per model (weights, config, model card),
the model type named by the header's ``format``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from nsp_env.goals import endpoint_cvae, unet
from nsp_env.io import atomic_write
from nsp_env.models.checkpoint import (
    CheckpointError,
    _state_mismatch,
    check_shapes_first,
    read_header,
)

SCHEMA_VERSION = 1

#: format -> (config class, model class)
GOAL_MODELS = {
    endpoint_cvae.FORMAT: (endpoint_cvae.EndpointCVAEConfig, endpoint_cvae.EndpointCVAE),
    unet.FORMAT: (unet.GoalUNetConfig, unet.GoalUNet),
}

GoalModel = endpoint_cvae.EndpointCVAE | unet.GoalUNet


def _format_of(model: GoalModel) -> str:
    for name, (_, cls) in GOAL_MODELS.items():
        if type(model) is cls:
            return name
    raise TypeError(f"not a goal-sampler model: {type(model).__name__}")


def save_goal_sampler(
    path: str | os.PathLike, model: GoalModel, card: dict[str, Any] | None = None
) -> Path:
    """Weights, config and model card in one safetensors file, written atomically."""
    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    metadata = {
        "format": _format_of(model),
        "schema_version": str(SCHEMA_VERSION),
        "config": json.dumps(model.config.to_dict()),
        "card": json.dumps(card or {}),
    }
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
    return path


def load_goal_sampler(
    path: str | os.PathLike, expected_format: str | None = None
) -> tuple[GoalModel, dict[str, Any]]:
    """(model in eval mode, model card). Raises `CheckpointError` naming the problem."""
    path = Path(path)
    meta = read_header(path)
    fmt = meta.get("format")
    if fmt not in GOAL_MODELS or (expected_format is not None and fmt != expected_format):
        wanted = expected_format or " or ".join(GOAL_MODELS)
        raise CheckpointError(
            f"{path} is not a goal-sampler checkpoint of format {wanted} (its format is "
            f"{fmt!r}); write one with `nsp-env train --stage goals`"
        )
    if meta.get("schema_version") != str(SCHEMA_VERSION):
        raise CheckpointError(
            f"{path} has goal-sampler schema version {meta.get('schema_version')}; this "
            f"nsp-env reads version {SCHEMA_VERSION}: retrain it with `nsp-env train --stage goals`"
        )
    config_cls, model_cls = GOAL_MODELS[fmt]
    try:
        config = config_cls.from_dict(json.loads(meta["config"]))
    except (KeyError, ValueError, TypeError) as err:
        raise CheckpointError(f"{path}: unreadable goal-sampler checkpoint ({err})") from None
    check_shapes_first(
        path, lambda: model_cls(config), mismatch="weights do not match its config"
    )  # before allocating the real model
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path}: unreadable goal-sampler checkpoint ({err})") from None
    model = model_cls(config)
    mismatch = _state_mismatch(model.state_dict(), tensors, "")
    if mismatch:
        raise CheckpointError(f"{path}: weights do not match its config: {mismatch}")
    model.load_state_dict(tensors, strict=True)
    return model.eval(), json.loads(meta.get("card", "{}"))


def save_endpoint_cvae(
    path: str | os.PathLike, model: endpoint_cvae.EndpointCVAE, card: dict[str, Any] | None = None
) -> Path:
    """Weights, config and model card in one safetensors file, written atomically."""
    return save_goal_sampler(path, model, card)


def load_endpoint_cvae(
    path: str | os.PathLike,
) -> tuple[endpoint_cvae.EndpointCVAE, dict[str, Any]]:
    """(model in eval mode, model card). Raises `CheckpointError` naming the problem."""
    return load_goal_sampler(path, expected_format=endpoint_cvae.FORMAT)
