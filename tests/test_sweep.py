"""The grid runner: cache keys, resumable per-cell cache, manifest, processes and Ray agree."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from nsp_env.experiments.sweep import cell_key, run_grid, versions

CALLS: list[dict] = []


def _counting_cell(config: dict) -> dict:
    CALLS.append(config)
    return {"value": config["x"] ** 2}


def _cells(n: int) -> list[dict]:
    return [{"kind": f"{__name__}:_counting_cell", "x": i} for i in range(n)]


def _tiny_density_cells() -> list[dict]:
    """Closed and open loop, a few agents, two short intervals (frames 0-19 and 4-23)."""
    protocol = {
        "duration_s": 10.0,
        "intervals_s": [0.0, 1.6],
        "interval_frames": 20,
        "scored_frames": 12,
        "band_m": 4.0,
    }
    cells = []
    for policy, mode in (("sf25", "closed"), ("cv", "closed"), ("cv", "open")):
        cell = {"kind": "density", "scene": "corridor", "agents": 12, "policy": policy}
        cell.update({"mode": mode, "seed": 3, "protocol": protocol})
        if mode == "open":
            cell["crowd"] = "sf25"
        cells.append(cell)
    return cells


def _numbers(results: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in results]


def test_cell_key_is_stable_and_sensitive() -> None:
    a = {"kind": "density", "scene": "s", "agents": 10, "seed": 0}
    assert cell_key(a) == cell_key(dict(reversed(list(a.items()))))
    assert cell_key(a) != cell_key({**a, "seed": 1})
    assert len(cell_key(a)) == 20


def test_interrupted_sweep_resumes_only_missing_cells(tmp_path: Path) -> None:
    CALLS.clear()
    cells = _cells(4)
    first = run_grid(cells, out=tmp_path, progress=False)
    assert [r["value"] for r in first.results] == [0, 1, 4, 9]
    assert len(CALLS) == 4 and sorted(first.computed) == sorted(cell_key(c) for c in cells)
    files = sorted((tmp_path / "cells").glob("*.json"))
    assert len(files) == 4
    stamps = {f.name: f.stat().st_mtime_ns for f in files}
    # One cell lost (an interrupted run): only it is recomputed.
    lost = tmp_path / "cells" / f"{cell_key(cells[2])}.json"
    lost.unlink()
    time.sleep(0.01)
    CALLS.clear()
    second = run_grid(cells, out=tmp_path, progress=False)
    assert [cells[2]] == CALLS
    assert second.computed == [cell_key(cells[2])] and len(second.cached) == 3
    assert [r["value"] for r in second.results] == [0, 1, 4, 9]
    for f in (tmp_path / "cells").glob("*.json"):
        if f.name != lost.name:
            assert f.stat().st_mtime_ns == stamps[f.name]
    # No temporary files are left behind; each file records config, result and versions.
    assert sorted(p.name for p in (tmp_path / "cells").iterdir()) == sorted(stamps)
    payload = json.loads(lost.read_text())
    assert payload["config"] == cells[2] and payload["result"] == {"value": 4}
    assert payload["versions"]["torch"]
    # A third run computes nothing.
    CALLS.clear()
    assert run_grid(cells, out=tmp_path, progress=False).computed == [] and CALLS == []


def test_cells_cached_by_other_code_are_reused_with_a_warning(tmp_path: Path) -> None:
    cells = _cells(2)
    run_grid(cells, out=tmp_path, progress=False)
    path = tmp_path / "cells" / f"{cell_key(cells[1])}.json"
    payload = json.loads(path.read_text())
    payload["versions"]["git_commit"] = "0" * 40
    path.write_text(json.dumps(payload))
    CALLS.clear()
    with pytest.warns(UserWarning, match="1 cached cells .* other code"):
        run = run_grid(cells, out=tmp_path, progress=False)
    assert run.other_versions == [cell_key(cells[1])] and run.computed == [] and CALLS == []


def test_manifest_records_config_and_versions(tmp_path: Path) -> None:
    cells = _cells(2)
    run_grid(cells, out=tmp_path, progress=False, settings={"note": "x"})
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [c["config"] for c in manifest["cells"]] == cells
    assert manifest["settings"]["note"] == "x"
    v = manifest["versions"]
    for key in ("python", "torch", "numpy", "pymunk", "nsp_env", "git_commit"):
        assert key in v
    assert v == {**versions(), **{k: v[k] for k in v if k == "ray"}}


def test_unknown_kind_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="unknown cell kind"):
        run_grid([{"kind": "nope"}], progress=False)


def test_worker_processes_match_in_process(tmp_path: Path) -> None:
    cells = _tiny_density_cells()
    serial = run_grid(cells, progress=False)
    pool = run_grid(cells, out=tmp_path, workers=2, progress=False)
    assert _numbers(pool.results) == _numbers(serial.results)
    assert [r["mode"] for r in pool.results] == ["closed", "closed", "open"]


def test_ray_matches_local_processes(tmp_path: Path) -> None:
    """A tiny sweep on a local Ray instance equals the in-process run (about 10 s; Ray's start
    takes longer on a crowded machine)."""
    ray = pytest.importorskip(
        "ray", reason='ray is not installed (pip install -e ".[ray]"); the Ray runner is untested'
    )
    cells = _tiny_density_cells()
    local = run_grid(cells, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray = run_grid(cells, out=tmp_path, use_ray=True, progress=False)
    finally:
        ray.shutdown()
    assert _numbers(on_ray.results) == _numbers(local.results)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["settings"]["ray"] is True and "ray" in manifest["versions"]
