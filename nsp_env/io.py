"""Crash-safe file writes: write a temporary file in the target's folder, then ``os.replace``.

A reader (or a resumed run) therefore sees either the old file or the complete new one, never
half a file. Used for checkpoints, training logs, dataset caches and benchmark reports.
"""

from __future__ import annotations

import csv
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_text", "write_csv_rows"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp_path)`` then rename over ``path``, so a crash never leaves half a file.

    The temporary file lies in ``path``'s folder (``os.replace`` is atomic only within one file
    system); it is removed again if ``write`` fails. The result gets the usual permissions
    (0o666 minus the umask) rather than ``mkstemp``'s private 0o600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """``Path(path).write_text(text)``, atomically."""
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding=encoding))


def write_csv_rows(
    path: str | os.PathLike, rows: Sequence[dict], fieldnames: Sequence[str]
) -> None:
    """Write a whole CSV file (header and ``rows``) atomically."""

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(fieldnames))
            writer.writeheader()
            writer.writerows(rows)

    atomic_write(path, write)
