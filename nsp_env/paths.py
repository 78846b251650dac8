"""Where the real datasets live.

The project never ships data. It reads it from a root folder given explicitly, or by the
``NSP_DATA`` environment variable, or else ``../shared/data`` relative to the working directory or
to the repository checkout when that folder exists. A ``NSP_DATA`` that names no folder is an
error, not a reason to look elsewhere: the user asked for that folder.
"""

from __future__ import annotations

import os
from pathlib import Path

from nsp_env.errors import NSPEnvError

DATA_ENV_VAR = "NSP_DATA"
_REPO_ROOT = Path(__file__).resolve().parent.parent


class DataNotFoundError(NSPEnvError, FileNotFoundError):
    """The dataset root (or a file inside it) does not exist (also a ``FileNotFoundError``)."""


def _candidates() -> list[Path]:
    if os.environ.get(DATA_ENV_VAR):
        return [Path(os.environ[DATA_ENV_VAR]).expanduser()]
    return [Path.cwd() / ".." / "shared" / "data", _REPO_ROOT / ".." / "shared" / "data"]


def find_data_root() -> Path | None:
    """Return the dataset root if one is configured and exists, else ``None``."""
    for path in _candidates():
        if path.is_dir():
            return path.resolve()
    return None


def data_root(root: str | os.PathLike | None = None) -> Path:
    """Return the dataset root, raising a helpful error when it cannot be found."""
    if root is not None:
        path = Path(root).expanduser()
        if not path.is_dir():
            raise DataNotFoundError(f"data root {path} does not exist or is not a folder")
        return path.resolve()
    found = find_data_root()
    if found is None and os.environ.get(DATA_ENV_VAR):
        raise DataNotFoundError(
            f"{DATA_ENV_VAR}={os.environ[DATA_ENV_VAR]} is not a folder: point it at the folder "
            "that holds sdd/ and eth_ucy/, or unset it to use ../shared/data"
        )
    if found is None:
        raise DataNotFoundError(
            "no dataset folder found: set the NSP_DATA environment variable to the folder that "
            "holds sdd/ and eth_ucy/ (see README.md, 'Datasets', for where to download them)"
        )
    return found
