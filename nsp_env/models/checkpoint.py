"""NSP checkpoints: safetensors weights plus a JSON header (schema version, config, model card).

Loading never unpickles anything (safetensors holds only tensors), so a checkpoint cannot run code.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel

SCHEMA_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupt, or incompatible with this version of nsp-env."""


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp_path)`` then rename over ``path``, so a crash never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_nsp(
    path: str | os.PathLike,
    model: NSPModel,
    cvae: AlphaCVAE | None = None,
    card: dict[str, Any] | None = None,
) -> Path:
    """Write the model (and optional CVAE) with its config and model card, atomically."""
    path = Path(path)
    tensors = {f"nsp.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if cvae is not None:
        tensors.update(
            {f"cvae.{k}": v.detach().cpu().contiguous() for k, v in cvae.state_dict().items()}
        )
    metadata = {
        "format": "nsp-env/nsp",
        "schema_version": str(SCHEMA_VERSION),
        "config": json.dumps(model.config.to_dict()),
        "has_cvae": str(cvae is not None),
        "card": json.dumps(card or {}),
    }
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
    return path


def read_header(path: str | os.PathLike) -> dict[str, str]:
    """The JSON header of a safetensors checkpoint, with a clear error if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with open(path, "rb") as f:
            size = int.from_bytes(f.read(8), "little")
            if size <= 0 or size > 100_000_000:
                raise ValueError("bad header size")
            header = json.loads(f.read(size))
    except (ValueError, OSError, UnicodeDecodeError) as err:
        raise CheckpointError(
            f"{path} is not a safetensors checkpoint (truncated or corrupt: {err}); "
            "re-download it or re-run `nsp-env train`"
        ) from None
    return header.get("__metadata__", {})


def load_nsp(
    path: str | os.PathLike, device: str | torch.device = "cpu"
) -> tuple[NSPModel, AlphaCVAE | None, dict[str, Any]]:
    """Load (model, cvae or None, model card). Raises `CheckpointError` naming the problem."""
    path = Path(path)
    meta = read_header(path)
    if meta.get("format") != "nsp-env/nsp":
        raise CheckpointError(
            f"{path} is not an nsp-env NSP checkpoint (format {meta.get('format')!r})"
        )
    version = int(meta.get("schema_version", -1))
    if version != SCHEMA_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint schema version {version}; this nsp-env reads version "
            f"{SCHEMA_VERSION}. Upgrade nsp-env or retrain the checkpoint"
        )
    try:
        config = NSPConfig.from_dict(json.loads(meta["config"]))
    except (KeyError, ValueError, TypeError) as err:
        raise CheckpointError(
            f"{path}: its model config is unreadable or incompatible: {err}"
        ) from None
    try:
        tensors = load_file(str(path), device=str(device))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path} is corrupt or truncated: {err}") from None
    model = NSPModel(config).to(device)
    cvae = AlphaCVAE(config).to(device) if meta.get("has_cvae") == "True" else None
    for prefix, module in (("nsp.", model), ("cvae.", cvae)):
        if module is None:
            continue
        state = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        try:
            module.load_state_dict(state, strict=True)
        except RuntimeError as err:
            raise CheckpointError(
                f"{path}: weights do not match the architecture in its own config ({err}); "
                "the file was edited or written by an incompatible version"
            ) from None
    model.eval()
    if cvae is not None:
        cvae.eval()
    return model, cvae, json.loads(meta.get("card", "{}"))
