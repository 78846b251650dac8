"""NSP checkpoints: safetensors weights plus a JSON header (schema version, config, model card).

Loading never unpickles anything (safetensors holds only tensors), so a checkpoint cannot run code.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from nsp_env.errors import NSPEnvError, excerpt
from nsp_env.io import atomic_write  # re-exported: `nsp_env.models.checkpoint.atomic_write`
from nsp_env.models.config import NSPConfig, check_config
from nsp_env.models.cvae import AlphaCVAE
from nsp_env.models.networks import NSPModel

SCHEMA_VERSION = 1
#: Largest safetensors header read, bytes (the shipped ones are 2-21 KB).
MAX_HEADER_BYTES = 1 << 20
#: Deepest JSON nesting in a header or in its config / card strings (real ones: 3).
MAX_JSON_DEPTH = 32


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


def json_depth(text: str | bytes) -> int:
    """Deepest bracket nesting of a JSON text, strings skipped (linear, no recursion)."""
    raw = text.encode("utf-8", "replace") if isinstance(text, str) else text
    depth = deepest = 0
    in_string = escaped = False
    for byte in raw:
        if in_string:
            if escaped:
                escaped = False
            elif byte == 0x5C:  # backslash
                escaped = True
            elif byte == 0x22:  # closing quote
                in_string = False
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):  # [ {
            depth += 1
            deepest = max(deepest, depth)
        elif byte in (0x5D, 0x7D):
            depth -= 1
    return deepest


def _bounded_json(raw: str | bytes, what: str) -> Any:
    """``json.loads`` refusing (as ValueError) what nests deeper than `MAX_JSON_DEPTH`."""
    if json_depth(raw) > MAX_JSON_DEPTH:
        raise ValueError(f"{what} nests deeper than {MAX_JSON_DEPTH} levels")
    return json.loads(raw)


def read_header(path: str | os.PathLike) -> dict[str, str]:
    """The ``__metadata__`` of a safetensors checkpoint's header, with a clear error if it is
    not one. Bounded: at most `MAX_HEADER_BYTES`, `MAX_JSON_DEPTH` levels (also inside each
    metadata string, so callers may ``json.loads`` them), string values only."""
    return _read_full_header(path).get("__metadata__", {})


def _read_full_header(path: str | os.PathLike) -> dict[str, Any]:
    """The whole header: ``__metadata__`` plus ``name -> {dtype, shape, data_offsets}``."""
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
            if len(start) < 8 or size <= 1:
                raise ValueError("bad header size")
            if size > MAX_HEADER_BYTES:
                raise ValueError(
                    f"a header of {size:,} bytes, above the {MAX_HEADER_BYTES:,}-byte bound"
                )
            header = _bounded_json(f.read(size), "the header")
            if not isinstance(header, dict):
                raise ValueError("the header is not a JSON object")
            meta = header.get("__metadata__", {})
            if not isinstance(meta, dict):
                raise ValueError("__metadata__ is not a JSON object")
            for key, value in meta.items():
                if not isinstance(value, str):
                    raise ValueError(f"__metadata__ entry {excerpt(key)} is not a string")
                if json_depth(value) > MAX_JSON_DEPTH:
                    raise ValueError(
                        f"__metadata__ entry {excerpt(key)} nests deeper than {MAX_JSON_DEPTH}"
                    )
    except OSError as err:
        raise CheckpointError(
            f"checkpoint {path} cannot be read ({err}); check the file's permissions"
        ) from None
    except (ValueError, UnicodeDecodeError, RecursionError) as err:
        if isinstance(err, CheckpointError):
            raise
        raise CheckpointError(
            f"{path} is not a safetensors checkpoint (truncated or corrupt: "
            f"{str(err)[:200]}); "
            "re-download it or re-run `nsp-env train`"
        ) from None
    return header


def _header_shapes(header: dict[str, Any], prefix: str) -> dict[str, torch.Size]:
    """``name -> shape`` of the header's tensors under ``prefix`` (no tensor is read)."""
    shapes = {}
    for name, info in header.items():
        if name == "__metadata__" or not name.startswith(prefix):
            continue
        shape = info.get("shape") if isinstance(info, dict) else None
        if not isinstance(shape, list) or not all(
            isinstance(d, int) and not isinstance(d, bool) and 0 <= d < 2**31 for d in shape
        ):
            raise ValueError(f"tensor {excerpt(name)} has no valid shape ({excerpt(info)})")
        shapes[name[len(prefix) :]] = torch.Size(shape)
    return shapes


def check_shapes_first(
    path: Path,
    build: Callable[[], torch.nn.Module],
    prefix: str = "",
    mismatch: str = "weights do not match the architecture in its own config",
) -> None:
    """Build the architecture on torch's meta device (no memory) and compare its tensor shapes
    with the header's, before any weight is read or a real module allocated: a small file
    whose header claims a huge model is refused without allocating it."""
    try:
        with torch.device("meta"):
            skeleton = build()
    except (TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(
            f"{path}: its model config cannot build a model ({type(err).__name__}: "
            f"{str(err)[:200]}); the header was edited or written by an incompatible version"
        ) from None
    try:
        shapes = _header_shapes(_read_full_header(path), prefix)
    except ValueError as err:
        raise CheckpointError(f"{path} is corrupt: {err}") from None
    problems = _state_mismatch(skeleton.state_dict(), shapes, prefix)
    if problems:
        raise CheckpointError(
            f"{path}: {mismatch}: {problems}; the file was edited or written by an "
            "incompatible version"
        )


def _shape(value: torch.Tensor | torch.Size) -> torch.Size:
    return value if isinstance(value, torch.Size) else value.shape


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
        k for k, v in expected.items() if k in found and tuple(_shape(found[k])) != tuple(v.shape)
    ]
    if missing:
        parts.append(f"{len(missing)} tensors missing ({some(missing)})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected tensors ({some(unexpected)})")
    if shapes:
        k = shapes[0]
        parts.append(
            f"{len(shapes)} tensors of the wrong shape, e.g. {prefix}{k}: "
            f"{list(_shape(found[k]))} in the file, {list(expected[k].shape)} for the config"
        )
    return "; ".join(parts)


def load_nsp(
    path: str | os.PathLike, device: str | torch.device = "cpu"
) -> tuple[NSPModel, AlphaCVAE | None, dict[str, Any]]:
    """Load (model, cvae or None, model card). Raises `CheckpointError` naming the problem."""
    path = Path(path)
    header = _read_full_header(path)
    meta = header.get("__metadata__", {})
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
        check_config(config)
    except (KeyError, ValueError, TypeError) as err:
        what = f"no {err} entry" if isinstance(err, KeyError) else str(err)[:300]
        raise CheckpointError(
            f"{path}: its model config is unreadable or incompatible ({what}); the header was "
            "edited or written by an incompatible version: retrain or re-export it"
        ) from None
    has_cvae = meta.get("has_cvae") == "True"
    check_shapes_first(path, lambda: NSPModel(config), "nsp.")
    if has_cvae:
        check_shapes_first(path, lambda: AlphaCVAE(config), "cvae.")
    try:
        tensors = load_file(str(path), device=str(device))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{path} is corrupt or truncated: {str(err)[:200]}") from None
    try:
        model = NSPModel(config).to(device)
        cvae = AlphaCVAE(config).to(device) if has_cvae else None
    except (TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(
            f"{path}: its model config cannot build a model ({type(err).__name__}: "
            f"{str(err)[:200]}); the header was edited or written by an incompatible version"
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
