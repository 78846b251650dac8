"""The single error type every dataset loader raises for bad or missing input."""

from __future__ import annotations

import os
from pathlib import Path

from nsp_env.errors import NSPEnvError
from nsp_env.paths import DataNotFoundError, data_root


class DatasetError(NSPEnvError):
    """A dataset file is missing, empty or malformed.

    The message names the file, the 1-based line number where known, what is wrong and how to fix
    it. ``path`` and ``line`` carry the same facts for programs.
    """

    def __init__(
        self,
        message: str,
        path: str | os.PathLike | None = None,
        line: int | None = None,
        fix: str | None = None,
    ) -> None:
        where = ""
        if path is not None:
            where = f"{os.fspath(path)}" + (f", line {line}" if line is not None else "") + ": "
        text = where + message
        if fix:
            text += f" (fix: {fix})"
        super().__init__(text)
        self.path = None if path is None else os.fspath(path)
        self.line = line


class DatasetMissingError(DatasetError, DataNotFoundError):
    """A data root, folder or file is missing: both a `DatasetError` and a ``FileNotFoundError``
    (`nsp_env.paths.DataNotFoundError`), so either kind of handler catches it."""


def dataset_root(root: str | os.PathLike | None = None) -> Path:
    """`nsp_env.paths.data_root`, raising `DatasetMissingError` when there is none."""
    try:
        return data_root(root)
    except DataNotFoundError as exc:
        raise DatasetMissingError(
            str(exc), fix="pass the data root or set NSP_DATA (README, 'Datasets')"
        ) from None


def require_file(path: str | os.PathLike, what: str) -> None:
    """Raise `DatasetError` unless ``path`` is an existing file."""
    if not os.path.isfile(path):
        raise DatasetMissingError(
            f"{what} not found",
            path,
            fix="check the data root (argument or NSP_DATA) and that the dataset is complete; "
            "see the README section 'Datasets' for the expected layout",
        )


def require_dir(path: str | os.PathLike, what: str) -> None:
    """Raise `DatasetError` unless ``path`` is an existing folder."""
    if not os.path.isdir(path):
        raise DatasetMissingError(
            f"{what} folder not found",
            path,
            fix="check the data root (argument or NSP_DATA) and that the dataset is complete",
        )
