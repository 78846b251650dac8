"""Experiments as grids of cells, run in worker processes or on Ray, cached one file per cell.

A *cell* is a JSON-able dict, e.g. ``{"kind": "density", "scene": "sdd/coupa_0", "agents": 100,
"seed": 0, "policy": "nsp", "mode": "closed", ...}``. ``kind`` names the function that computes
it: a key of `CELL_KINDS` or ``"module:function"``; the function takes the cell dict and returns a
JSON-able dict of results. The same cell always gives the same numbers (every worker runs torch
with one thread), whether it ran in this process, in a local worker process or on Ray.

`run_grid` runs the cells that are not cached yet and returns every cell's result in order:

* local (default): ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` context and
  ``workers`` processes (``workers=1``: in this process, no pool);
* Ray (``use_ray=True``): one ``@ray.remote(num_cpus=1)`` task per cell, joining the cluster at
  ``ray_address`` or starting a local one (``ray.init()``) unless Ray is already initialised.

Worker processes die with the process that started them, also when it is killed with SIGKILL
(`nsp_env.experiments.fate`): pool workers watch their parent, and a local Ray instance started
here is guarded by a reaper process. A cluster joined at ``ray_address`` is not ours to stop.

Scripts that call `run_grid` with ``workers > 1`` need the usual ``if __name__ == "__main__":``
guard (the ``spawn`` workers import the main module).

Cache: with an output folder, every finished cell is written to ``<out>/cells/<hash>.json``
(``{"config", "result", "versions"}``), the hash being that of the cell's full config
(`cell_key`), atomically (temporary file in the same folder, then ``os.replace``), as soon as it
finishes. An interrupted sweep run again recomputes only the missing cells. The key is the config
alone, so a cell cached by other code (another git commit, other torch / numpy / pymunk) is
reused with a warning (`GridRun.other_versions`); delete the folder to recompute everything.
``<out>/manifest.json`` records the latest run's grid (every cell config), its settings and the
versions (python, torch, numpy, pymunk, nsp_env, git commit) that made it; each cell file also
records the versions of the process that computed it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

#: Cell kinds by name -> "module:function".
CELL_KINDS = {
    "density": "nsp_env.experiments.density:density_cell",
    "benchmark": "nsp_env.experiments.benchmark:benchmark_cell",
    "realism": "nsp_env.experiments.realism:realism_cell",
}

_REPO_ROOT = Path(__file__).resolve().parents[2]


def cell_key(config: dict) -> str:
    """A stable hash of a cell's full config (sorted-key JSON), 20 hex digits."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def resolve_kind(kind: str) -> Callable[[dict], dict]:
    """The cell function of ``kind`` (a `CELL_KINDS` name or ``"module:function"``)."""
    target = CELL_KINDS.get(kind, kind)
    module, sep, name = target.partition(":")
    if not sep or not module or not name:
        raise ValueError(
            f"unknown cell kind {kind!r}; choose one of {', '.join(CELL_KINDS)} or module:function"
        )
    fn = getattr(importlib.import_module(module), name, None)
    if not callable(fn):
        raise ValueError(f"{target!r} is not a callable")
    return fn


def execute_cell(config: dict) -> dict:
    """Compute one cell with torch on one thread (what every worker runs)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return resolve_kind(config["kind"])(dict(config))
    finally:
        torch.set_num_threads(threads)


def _execute_stamped(config: dict) -> tuple[dict, dict]:
    """(result, versions of the process that computed it): what the workers send back."""
    return execute_cell(config), versions()


def _import_ray():
    try:
        import ray
    except ImportError as err:
        raise RuntimeError(
            'running cells on Ray needs ray: pip install -e ".[ray]" (ray core)'
        ) from err
    return ray


def _init_worker(parent_pid: int) -> None:
    import torch

    from nsp_env.experiments.fate import die_with_parent

    die_with_parent(parent_pid)  # a killed sweep leaves no worker behind
    torch.set_num_threads(1)


def git_commit(root: Path = _REPO_ROOT) -> str | None:
    """The checkout's commit, read from ``.git`` files (git itself is not run); None if unknown."""
    git = root / ".git"
    try:
        if git.is_file():  # a worktree or submodule: "gitdir: <path>"
            git = (root / git.read_text().split(":", 1)[1].strip()).resolve()
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref:"):
            return head or None
        ref = head.split(":", 1)[1].strip()
        common = git
        if (git / "commondir").is_file():
            common = (git / (git / "commondir").read_text().strip()).resolve()
        for base in (git, common):
            if (base / ref).is_file():
                return (base / ref).read_text().strip()
            packed = base / "packed-refs"
            if packed.is_file():
                for line in packed.read_text().splitlines():
                    if line.endswith(" " + ref):
                        return line.split()[0]
    except (OSError, IndexError):
        return None
    return None


def versions() -> dict[str, Any]:
    """Versions of what computes the cells (python, torch, numpy, pymunk, nsp_env, git commit)."""
    import numpy
    import pymunk
    import torch

    import nsp_env

    out: dict[str, Any] = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "pymunk": pymunk.version,
        "nsp_env": nsp_env.__version__,
        "git_commit": git_commit(),
    }
    if "ray" in sys.modules:
        out["ray"] = sys.modules["ray"].__version__
    return out


def _atomic_json(path: Path, payload: Any) -> None:
    from nsp_env.models.checkpoint import atomic_write

    text = json.dumps(payload, indent=2, default=str)
    atomic_write(path, lambda tmp: tmp.write_text(text))


def write_manifest(out: Path, cells: Sequence[dict], settings: dict | None = None) -> Path:
    """``<out>/manifest.json``: the grid, the run's settings, the versions and the time."""
    path = Path(out) / "manifest.json"
    _atomic_json(
        path,
        {
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "command": sys.argv,
            "settings": settings or {},
            "versions": versions(),
            "cells": [{"key": cell_key(c), "config": c} for c in cells],
        },
    )
    return path


@dataclasses.dataclass
class GridRun:
    """What `run_grid` did.

    Attributes:
        results: every cell's result, in the order of the cells.
        computed: keys of the cells computed by this run; cached: keys read from the cache.
        wall_s: wall time of the run, s.
        other_versions: keys of cached cells made by other code (`CODE_VERSIONS` differ, e.g.
            another git commit): the cache is keyed by config only, so delete those files (or
            the folder) to recompute them with the current code.
    """

    results: list[dict]
    computed: list[str]
    cached: list[str]
    wall_s: float
    other_versions: list[str] = dataclasses.field(default_factory=list)


def _cell_path(out: Path, key: str) -> Path:
    return out / "cells" / f"{key}.json"


#: Versions that must match for a cached cell to count as made by the current code.
CODE_VERSIONS = ("torch", "numpy", "pymunk", "nsp_env", "git_commit")


def _load_cached(out: Path | None, config: dict, key: str) -> dict | None:
    """The cached payload of a cell (config, result, versions), or None."""
    if out is None:
        return None
    path = _cell_path(out, key)
    if not path.is_file():
        return None
    try:
        payload = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # a damaged file is recomputed
    if payload.get("config") != json.loads(json.dumps(config, default=str)):
        return None  # a hash collision or a hand-edited file
    return payload


def run_grid(
    cells: Sequence[dict],
    out: str | os.PathLike | None = None,
    workers: int = 1,
    use_ray: bool = False,
    ray_address: str | None = None,
    progress: bool = True,
    desc: str = "cells",
    settings: dict | None = None,
) -> GridRun:
    """Run every cell not cached in ``out`` and return all results in order (module docstring).

    Args:
        cells: cell configs (each with a ``kind``).
        out: output folder for the cache and the manifest; None: no cache.
        workers: local worker processes (1: run in this process); with Ray, the CPUs of a local
            Ray instance started here.
        use_ray: run the cells as Ray tasks.
        ray_address: join this Ray cluster (``"auto"``, ``"ray://host:10001"``, ...).
        progress: show a tqdm progress bar.
        settings: extra run settings recorded in the manifest.
    """
    from tqdm.auto import tqdm

    started = time.perf_counter()
    cells = [dict(c) for c in cells]
    for c in cells:
        if "kind" not in c:
            raise ValueError(f"a cell needs a 'kind': {c}")
    out = None if out is None else Path(out)
    if use_ray:
        _import_ray()  # fail early, and the manifest records ray's version
    keys = [cell_key(c) for c in cells]
    if out is not None:
        (out / "cells").mkdir(parents=True, exist_ok=True)
        run_settings = {"workers": workers, "ray": use_ray, "ray_address": ray_address}
        write_manifest(out, cells, {**run_settings, **(settings or {})})
    results: list[dict | None] = [None] * len(cells)
    cached: list[str] = []
    other: list[str] = []
    now = versions() if out is not None else {}
    todo: dict[str, list[int]] = {}  # duplicate cells are computed once
    for i, (config, key) in enumerate(zip(cells, keys, strict=True)):
        hit = _load_cached(out, config, key)
        if hit is not None:
            results[i] = hit["result"]
            cached.append(key)
            made_by = hit.get("versions") or {}
            if any(made_by.get(k) != now.get(k) for k in CODE_VERSIONS):
                other.append(key)
        else:
            todo.setdefault(key, []).append(i)
    bar = tqdm(
        total=len(cells),
        initial=len(cells) - sum(map(len, todo.values())),
        desc=desc,
        disable=not progress,
    )

    def finish(key: str, stamped: tuple[dict, dict]) -> None:
        result, stamp = stamped
        for i in todo[key]:
            results[i] = result
        if out is not None:
            config = cells[todo[key][0]]
            _atomic_json(
                _cell_path(out, key), {"config": config, "result": result, "versions": stamp}
            )
        bar.update(len(todo[key]))

    if other:
        warnings.warn(
            f"{len(other)} cached cells in {out} were computed by other code (versions differ "
            f"from {', '.join(f'{k}={now.get(k)}' for k in CODE_VERSIONS)}); the cache is keyed "
            "by config only: delete them or the folder to recompute",
            stacklevel=2,
        )
    pending = {key: cells[idx[0]] for key, idx in todo.items()}
    try:
        if not pending:
            pass
        elif use_ray:
            _run_on_ray(pending, finish, workers, ray_address)
        elif workers <= 1 or len(pending) == 1:
            for key, config in pending.items():
                finish(key, _execute_stamped(config))
        else:
            _run_in_processes(pending, finish, workers)
    finally:
        bar.close()
    return GridRun(
        results=results,  # type: ignore[arg-type]
        computed=list(pending),
        cached=cached,
        wall_s=time.perf_counter() - started,
        other_versions=other,
    )


def _run_in_processes(pending: dict[str, dict], finish, workers: int) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=min(workers, len(pending)),
        mp_context=context,
        initializer=_init_worker,
        initargs=(os.getpid(),),
    ) as pool:
        futures = {pool.submit(_execute_stamped, c): key for key, c in pending.items()}
        try:
            for future in as_completed(futures):
                finish(futures[future], future.result())
        except BaseException:
            # Interrupted (Ctrl-C) or a cell failed: finished cells are already in the cache;
            # drop the queued ones and stop the running ones instead of waiting for them.
            pool.shutdown(wait=False, cancel_futures=True)
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            raise


def _run_on_ray(pending: dict[str, dict], finish, workers: int, address: str | None) -> None:
    from nsp_env.experiments.fate import start_reaper, stop_reaper

    ray = _import_ray()
    started_here, reaper = False, None
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # Ray's raylet and workers share this process's fate, its agents do not: the
            # reaper kills what is left of the local instance if this process is killed.
            reaper = start_reaper()
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
        started_here = True
    try:
        remote = ray.remote(num_cpus=1)(_execute_stamped)
        refs = {remote.remote(config): key for key, config in pending.items()}
        left = list(refs)
        try:
            while left:
                done, left = ray.wait(left, num_returns=1)
                for ref in done:
                    finish(refs[ref], ray.get(ref))
        except BaseException:
            for ref in left:  # finished cells are cached; stop the rest
                ray.cancel(ref, force=True)
            raise
    finally:
        if started_here:
            ray.shutdown()
        stop_reaper(reaper)
