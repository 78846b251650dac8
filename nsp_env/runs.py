"""Bookkeeping of a resumable training run: its per-epoch CSV log, ``last.pt``, wall time, budget.

Shared by every training loop (NSP's stages in `nsp_env.training`, the goal samplers of
`nsp_env.goals`), below all of them.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import torch

from nsp_env.io import atomic_write, write_csv_rows


def append_csv_row(path: Path, row: dict) -> None:
    """Append one row to a CSV log, writing the header first for a new file."""
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


def truncate_csv_log(path: Path, first_epoch: int) -> None:
    """Keep only the rows of epochs before ``first_epoch`` (atomically): a resumed run redoes
    the epochs after its ``last.pt`` and must not log them twice. Rows cut short by a crash
    are dropped too; without any row left the file is removed."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames or []
        rows = []
        for row in reader:
            try:
                complete = None not in row and all(row.get(k) not in (None, "") for k in fields)
                if complete and int(row["epoch"]) < first_epoch:
                    rows.append(row)
            except (KeyError, ValueError):
                continue
    if rows:
        write_csv_rows(path, rows, fields)
    else:
        path.unlink()


def log_epoch(path: Path, row: dict) -> None:
    """Print an epoch's row as JSON and append it to the CSV log."""
    print(json.dumps(row))
    append_csv_row(path, row)


def save_last_state(
    last: Path,
    epoch: int,
    best: dict,
    optimiser: torch.optim.Optimizer,
    *,
    wall_s: float = 0.0,
    **weights: dict,
) -> None:
    """Write ``last.pt`` atomically: the ``weights`` state dicts by name, the optimiser, the
    epoch, the best score so far, the stage's wall time so far (s, see `resumed_wall_s`) and
    torch's global RNG state (see `resume_state`)."""
    state = {
        **weights,
        "optimiser": optimiser.state_dict(),
        "epoch": epoch,
        "best": json.dumps(best),
        "wall_s": float(wall_s),
        "torch_rng": torch.get_rng_state(),
    }
    atomic_write(last, lambda tmp: torch.save(state, tmp))


def resumed_wall_s(state: dict | None, log_path: Path) -> float:
    """Wall time already spent on the epochs a resumed run keeps, s, so that log.csv's
    ``wall_s`` goes on from there instead of restarting at 0 (the epoch a kill cut short is
    not counted). From ``last.pt``; for one written before it held the time, the last row of
    the (already truncated) log; 0 for a fresh run."""
    if state is None:
        return 0.0
    if "wall_s" in state:
        return float(state["wall_s"])
    if not log_path.exists():
        return 0.0
    with open(log_path, newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        return float(rows[-1]["wall_s"]) if rows else 0.0
    except (KeyError, ValueError):
        return 0.0


def budget_spent(started: float, max_minutes: float, epoch: int) -> bool:
    """True (and say so) once more than ``max_minutes`` have passed since ``started``."""
    if (time.perf_counter() - started) / 60 > max_minutes:
        print(f"stopping after epoch {epoch}: {max_minutes} min budget spent")
        return True
    return False


def resume_state(last: Path) -> dict | None:
    """The contents of ``last.pt`` with torch's global RNG state restored from it (None if the
    file does not exist)."""
    if not last.exists():
        return None
    state = torch.load(last, weights_only=True)
    if "torch_rng" in state:  # absent in checkpoints written before it was saved
        torch.set_rng_state(state["torch_rng"])
    return state
