"""The single error type every dataset loader raises for bad or missing input."""

from __future__ import annotations

import os


class DatasetError(ValueError):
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


def require_file(path: str | os.PathLike, what: str) -> None:
    """Raise `DatasetError` unless ``path`` is an existing file."""
    if not os.path.isfile(path):
        raise DatasetError(
            f"{what} not found",
            path,
            fix="check the data root (argument or NSP_DATA) and that the dataset is complete; "
            "see the README section 'Datasets' for the expected layout",
        )


def require_dir(path: str | os.PathLike, what: str) -> None:
    """Raise `DatasetError` unless ``path`` is an existing folder."""
    if not os.path.isdir(path):
        raise DatasetError(
            f"{what} folder not found",
            path,
            fix="check the data root (argument or NSP_DATA) and that the dataset is complete",
        )
