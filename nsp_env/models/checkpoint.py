"""NSP checkpoints: safetensors weights plus a JSON header (schema version, config, model card).

Loading never unpickles anything (safetensors holds only tensors), so a checkpoint cannot run code.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from nsp_env.errors import NSPEnvError
from nsp_env.io import atomic_write  # re-exported: `nsp_env.models.checkpoint.atomic_write`
from nsp_env.models.config import NSPConfig
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel

SCHEMA_VERSION = 1


class CheckpointError(NSPEnvError):
    """A checkpoint file is missing, corrupt, or incompatible with this version of nsp-env."""


#: Leading bytes of a torch ``.pt`` file (a zip archive) or a bare pickle (protocol 2 to 5).
_PICKLE_MAGICS = (b"PK\x03\x04", b"\x80\x02", b"\x80\x03", b"\x80\x04", b"\x80\x05")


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
    if path.is_dir():
        raise CheckpointError(
            f"checkpoint {path} is a folder; give the path to a .safetensors file"
        )
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint {path} does not exist; check the path, or give a shipped name "
            "(nsp_env.models.registry.shipped_checkpoints())"
        )
    try:
        with open(path, "rb") as f:
            start = f.read(8)
            if start.startswith(_PICKLE_MAGICS):
                raise CheckpointError(
                    f"{path} is a torch/pickle file, not a safetensors checkpoint; nsp-env "
                    "never unpickles checkpoints (unpickling can run arbitrary code). Convert "
                    "it in a trusted session: load it there and write it with save_nsp"
                )
            size = int.from_bytes(start, "little")
            if len(start) < 8 or size <= 1 or size > 100_000_000:
                raise ValueError("bad header size")
            header = json.loads(f.read(size))
            if not isinstance(header, dict):
                raise ValueError("the header is not a JSON object")
            meta = header.get("__metadata__", {})
            if not isinstance(meta, dict):
                raise ValueError("__metadata__ is not a JSON object")
    except OSError as err:
        raise CheckpointError(
            f"checkpoint {path} cannot be read ({err}); check the file's permissions"
        ) from None
    except (ValueError, UnicodeDecodeError) as err:
        if isinstance(err, CheckpointError):
            raise
        raise CheckpointError(
            f"{path} is not a safetensors checkpoint (truncated or corrupt: {err}); "
            "re-download it or re-run `nsp-env train`"
        ) from None
    return meta


def _state_mismatch(
    expected: dict[str, torch.Tensor], found: dict[str, torch.Tensor], prefix
) -> str:
    """A one-line summary of missing, unexpected and mis-shaped tensors ("" when they match)."""

    def some(names: list[str]) -> str:
        shown = ", ".join(prefix + n for n in names[:3])
        return shown + (f" and {len(names) - 3} more" if len(names) > 3 else "")

    parts = []
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    shapes = [
        k for k, v in expected.items() if k in found and tuple(found[k].shape) != tuple(v.shape)
    ]
    if missing:
        parts.append(f"{len(missing)} tensors missing ({some(missing)})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected tensors ({some(unexpected)})")
    if shapes:
        k = shapes[0]
        parts.append(
            f"{len(shapes)} tensors of the wrong shape, e.g. {prefix}{k}: "
            f"{list(found[k].shape)} in the file, {list(expected[k].shape)} for the config"
        )
    return "; ".join(parts)


def load_nsp(
    path: str | os.PathLike, device: str | torch.device = "cpu"
) -> tuple[NSPModel, AlphaCVAE | None, dict[str, Any]]:
    """Load (model, cvae or None, model card). Raises `CheckpointError` naming the problem."""
    path = Path(path)
    meta = read_header(path)
    if meta.get("format") != "nsp-env/nsp":
        raise CheckpointError(
            f"{path} is not an nsp-env NSP checkpoint (format {meta.get('format')!r}, expected "
            "'nsp-env/nsp'); give a checkpoint written by `nsp-env train` / `nsp-env export`"
        )
    try:
        version = int(meta.get("schema_version", -1))
    except (TypeError, ValueError):
        version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint schema version {version}; this nsp-env reads version "
            f"{SCHEMA_VERSION}. Upgrade nsp-env or retrain the checkpoint"
        )
    try:
        config = NSPConfig.from_dict(json.loads(meta["config"]))
    except (KeyError, ValueError, TypeError) as err:
        what = f"no {err} entry" if isinstance(err, KeyError) else str(err)
        raise CheckpointError(
            f"{path}: its model config is unreadable or incompatible ({what}); the header was "
            "edited or written by an incompatible version: retrain or re-export it"
        ) from None
    try:
        tensors = load_file(str(path), device=str(device))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path} is corrupt or truncated: {err}") from None
    try:
        model = NSPModel(config).to(device)
        cvae = AlphaCVAE(config).to(device) if meta.get("has_cvae") == "True" else None
    except (TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(
            f"{path}: its model config cannot build a model ({type(err).__name__}: {err}); "
            "the header was edited or written by an incompatible version"
        ) from None
    for prefix, module in (("nsp.", model), ("cvae.", cvae)):
        if module is None:
            continue
        state = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        problems = _state_mismatch(module.state_dict(), state, prefix)
        if problems:
            raise CheckpointError(
                f"{path}: weights do not match the architecture in its own config: {problems}; "
                "the file was edited or written by an incompatible version"
            )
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
    try:
        card = json.loads(meta.get("card", "{}"))
    except ValueError as err:
        raise CheckpointError(f"{path}: its model card is not valid JSON ({err})") from None
    return model, cvae, card
