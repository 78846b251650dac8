"""Fast, line-validated reading of whitespace-separated numeric tables.

Parsing uses ``numpy.loadtxt`` (C speed). Only when it fails, or a later check finds a bad row, do
we re-scan the text line by line to name the exact line in the `DatasetError`; correct files never
pay for a Python loop over their rows.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from nsp_env.datasets.errors import DatasetError, require_file
from nsp_env.errors import excerpt


def _nonblank_line_numbers(text: str) -> np.ndarray:
    """1-based line numbers of the non-blank lines (row i of the parsed table is on line [i])."""
    return np.array(
        [i for i, line in enumerate(text.splitlines(), 1) if line.strip()], dtype=np.int64
    )


def _find_bad_line(text: str, ncols: int) -> tuple[int, str, str]:
    """Slow path: the first line that is not exactly ``ncols`` finite numbers."""
    for i, line in enumerate(text.splitlines(), 1):
        cells = line.split()
        if not cells:
            continue
        if len(cells) != ncols:
            return i, line, f"expected {ncols} columns, found {len(cells)}"
        for c in cells:
            try:
                float(c)
            except ValueError:
                return i, line, f"{excerpt(c)} is not a number"
    return 0, "", "unparseable content"


def read_table(
    path: str | os.PathLike,
    ncols: int,
    what: str,
    fix: str,
    replacements: dict[str, str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Read a file of ``ncols`` numbers per line into ``float64 [N, ncols]``.

    Args:
        path: the text file.
        ncols: numbers expected per non-blank line.
        what: a short description for messages (e.g. ``"TrajNet SDD file"``).
        fix: how to repair a malformed file, appended to every message.
        replacements: literal substrings replaced before parsing (e.g. quoted class names by
            their integer codes), so that the fast numeric path still applies.

    Returns:
        ``(table, line_numbers)``: the values and the 1-based source line of every row.

    Raises:
        DatasetError: missing or empty file, a line with the wrong number of columns, a
            non-numeric or non-finite value; the message names the file and line.
    """
    path = Path(path)
    require_file(path, what)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise DatasetError(
            f"{what} cannot be read ({exc.strerror or exc})",
            path,
            fix="check the file's permissions",
        ) from None
    for old, new in (replacements or {}).items():
        text = text.replace(old, new)
    if not text.strip():
        raise DatasetError(f"{what} is empty", path, line=1, fix=fix)
    try:
        table = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2)
    except ValueError:
        line, content, why = _find_bad_line(text, ncols)
        raise DatasetError(
            f"malformed {what} line ({why}): {excerpt(content.strip(), 200)}",
            path,
            line=line,
            fix=fix,
        ) from None
    lines = _nonblank_line_numbers(text)
    if table.shape[1] != ncols:
        # loadtxt accepts a consistent but wrong column count; report the first line.
        raise DatasetError(
            f"malformed {what}: expected {ncols} columns per line, found {table.shape[1]}",
            path,
            line=int(lines[0]),
            fix=fix,
        )
    finite = np.isfinite(table).all(axis=1)
    if not finite.all():
        row = int(np.argmin(finite))
        raise DatasetError(f"non-finite value in {what} line", path, line=int(lines[row]), fix=fix)
    return table, lines


def check_integer(
    values: np.ndarray, lines: np.ndarray, path: Path, what: str, column: str, fix: str
) -> np.ndarray:
    """``values`` as int64, or a `DatasetError` at the first non-integer or negative one."""
    bad = (values != np.round(values)) | (values < 0)
    if bad.any():
        row = int(np.argmax(bad))
        raise DatasetError(
            f"{column} {values[row]!r} in {what} is not a non-negative integer",
            path,
            line=int(lines[row]),
            fix=fix,
        )
    return values.astype(np.int64)


def check_unique_and_ordered(
    frame: np.ndarray,
    ident: np.ndarray,
    lines: np.ndarray,
    path: Path,
    what: str,
    fix: str,
    order: str = "per_id",
) -> None:
    """Reject duplicate ``(frame, id)`` rows and frames out of order.

    ``order="per_id"``: every id's rows must have strictly increasing frames in file order
    (TrajNet and raw SDD files list each track's rows in time order). ``order="global"``: the
    frame column must be non-decreasing over the whole file (the Social-GAN files are sorted by
    frame). The first offending line is named.
    """
    # Stable sort by id, then frame within id keeps file order for equal keys: a duplicate shows
    # as equal neighbours, and ``lines`` tells which of the two comes later in the file.
    idx = np.lexsort((frame, ident))
    f, i, ln = frame[idx], ident[idx], lines[idx]
    dup = (f[1:] == f[:-1]) & (i[1:] == i[:-1])
    if dup.any():
        k = int(np.argmax(dup))
        first, second = sorted((int(ln[k]), int(ln[k + 1])))
        raise DatasetError(
            f"duplicate row in {what}: frame {f[k]} id {i[k]} already appears on line {first}",
            path,
            line=second,
            fix=fix,
        )
    if order == "global":
        dec = np.diff(frame) < 0
        if dec.any():
            k = int(np.argmax(dec)) + 1
            raise DatasetError(
                f"frames out of order in {what}: frame {frame[k]} after frame {frame[k - 1]}",
                path,
                line=int(lines[k]),
                fix=fix,
            )
        return
    # per id: in file order (stable sort by id only), frames must increase.
    idx = np.argsort(ident, kind="stable")
    f, i, ln = frame[idx], ident[idx], lines[idx]
    bad = (i[1:] == i[:-1]) & (f[1:] <= f[:-1])
    if bad.any():
        k = int(np.argmax(bad)) + 1
        raise DatasetError(
            f"frames out of order in {what}: id {i[k]} has frame {f[k]} after frame {f[k - 1]}",
            path,
            line=int(ln[k]),
            fix=fix,
        )
