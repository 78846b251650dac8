"""A sweep killed with SIGKILL leaves no process behind: its pool workers, multiprocessing's
resource tracker and a local Ray instance go within seconds (issue 23, item 4)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from nsp_env.experiments.fate import _descendants, _proc_table

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="reads the process table from /proc (Linux)"
)

REPO = Path(__file__).resolve().parents[1]

PARENT = """
import sys, time
from pathlib import Path
from nsp_env.experiments.sweep import run_grid

def slow_cell(config):
    (Path(config["flags"]) / f"{config['x']}").write_text("started")
    time.sleep(300)
    return {}

if __name__ == "__main__":
    flags, mode = sys.argv[1], sys.argv[2]
    cells = [{"kind": "sweep_parent:slow_cell", "x": i, "flags": flags} for i in range(4)]
    run_grid(cells, workers=2, use_ray=mode == "ray", progress=False)
"""


def wait_for(condition, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def alive(processes: dict[int, int]) -> dict[int, int]:
    """The ``{pid: start time}`` entries still running (same pid and start time)."""
    table = _proc_table()
    return {p: t for p, t in processes.items() if table.get(p, (0, -1))[1] == t}


def kill_parent_and_check(tmp_path: Path, mode: str, started: int, start_timeout_s: float):
    (tmp_path / "sweep_parent.py").write_text(textwrap.dedent(PARENT))
    flags = tmp_path / "flags"
    flags.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(tmp_path)])}
    parent = subprocess.Popen(
        [sys.executable, str(tmp_path / "sweep_parent.py"), str(flags), mode],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_for(lambda: len(list(flags.iterdir())) >= started, start_timeout_s, "the cells")
        table = _proc_table()
        children = {p: table[p][1] for p in _descendants(table, {parent.pid})}
        assert len(children) >= started  # workers (and tracker / Ray's processes)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        try:
            wait_for(lambda: not alive(children), 15.0, "the parent's processes to exit")
        except AssertionError:
            pytest.fail(f"still running 15 s after the parent was killed: {alive(children)}")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        table = _proc_table()
        for pid in _descendants(table, {parent.pid}):
            os.kill(pid, signal.SIGKILL)  # only if the test failed early


def test_killed_local_pool_leaves_no_worker_nor_tracker(tmp_path) -> None:
    kill_parent_and_check(tmp_path, "local", started=2, start_timeout_s=120)


@pytest.mark.slow
def test_killed_ray_sweep_leaves_no_ray_process(tmp_path) -> None:
    pytest.importorskip("ray", reason='ray is not installed (pip install -e ".[ray]")')
    kill_parent_and_check(tmp_path, "ray", started=1, start_timeout_s=240)
