"""Shipped checkpoints, by name (``nsp_env/checkpoints/<name>.safetensors``)."""

from __future__ import annotations

import os
from pathlib import Path

from nsp_env.models.checkpoint import CheckpointError

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints"


def shipped_checkpoints() -> list[str]:
    """Names of the checkpoints inside the package."""
    return sorted(p.stem for p in CHECKPOINT_DIR.glob("*.safetensors"))


def resolve_checkpoint(name_or_path: str | os.PathLike) -> Path:
    """A shipped checkpoint's path by name ("sdd"), or the given file path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".safetensors" or candidate.exists():
        if not candidate.is_file():
            raise CheckpointError(f"checkpoint file {candidate} does not exist")
        return candidate
    shipped = CHECKPOINT_DIR / f"{name_or_path}.safetensors"
    if shipped.is_file():
        return shipped
    names = ", ".join(shipped_checkpoints()) or "none yet"
    raise CheckpointError(
        f"no shipped checkpoint named {name_or_path!r} (shipped: {names}); pass a path to a "
        ".safetensors file written by `nsp-env train`"
    )
