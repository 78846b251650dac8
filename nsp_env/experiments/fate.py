"""Worker processes that die with the process that started them.

A sweep killed with ``kill -9`` (or by the OOM killer) cannot clean up after itself, so the
processes it started must notice on their own:

* local pool workers call `die_with_parent` first: on Linux the kernel sends them SIGKILL when
  their parent dies (``prctl(PR_SET_PDEATHSIG)``), and on every OS a daemon thread polls
  ``os.getppid()`` every `POLL_S` s. Once the workers are gone, multiprocessing's resource
  tracker sees its pipe close and exits too.
* a local Ray instance (raylet, GCS, its agents and task workers) is not ours to patch, so
  `start_reaper` starts a small watcher process (this file run as a script, stdlib only) that
  keeps a list of what the parent started after it, and kills those processes once the parent
  is gone (Linux: it reads ``/proc``; elsewhere no reaper is started).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

#: How often the watchdog thread and the reaper look for their parent, s.
POLL_S = 0.5
#: prctl option: the signal this process gets when its parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Make this (worker) process exit as soon as ``parent_pid``, its parent, is gone.

    PR_SET_PDEATHSIG fires when the *thread* that started this process exits; the pools here
    are started and joined by one call in one thread, which outlives them."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
    threading.Thread(
        target=_exit_when_orphaned, args=(parent_pid,), daemon=True, name="parent-watchdog"
    ).start()


def _exit_when_orphaned(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(POLL_S)
    os._exit(1)


def _proc_table() -> dict[int, tuple[int, int]]:
    """``{pid: (parent pid, start time in clock ticks since boot)}`` from ``/proc``."""
    table = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text()
        except OSError:
            continue  # exited meanwhile
        # "pid (comm) state ppid ...": comm may hold spaces and parentheses.
        fields = stat[stat.rindex(")") + 2 :].split()
        table[int(entry.name)] = (int(fields[1]), int(fields[19]))
    return table


def _descendants(table: dict[int, tuple[int, int]], roots: set[int]) -> set[int]:
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    found, stack = set(), list(roots)
    while stack:
        for child in children.get(stack.pop(), []):
            if child not in found:
                found.add(child)
                stack.append(child)
    return found


def reap(parent_pid: int) -> None:
    """The reaper's loop: while ``parent_pid`` lives, note every process descended from it
    that started after this reaper; once it is gone, SIGKILL those still running."""
    me = os.getpid()
    table = _proc_table()
    since = table[me][1]
    seen: dict[int, int] = {}  # pid -> start time (a reused pid has another one)
    while os.getppid() == parent_pid:
        table = _proc_table()
        for pid in _descendants(table, {parent_pid}) - {me}:
            if table[pid][1] >= since:
                seen[pid] = table[pid][1]
        time.sleep(POLL_S)
    table = _proc_table()
    # Also what the noted processes started since the last look.
    for pid in _descendants(table, set(seen)):
        seen.setdefault(pid, table[pid][1])
    for pid, started in seen.items():
        if pid != me and table.get(pid, (0, -1))[1] == started:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)


def start_reaper() -> subprocess.Popen | None:
    """Start the reaper of this process (see the module docstring); None off Linux. Stop it
    with `stop_reaper` once what it guards has shut down normally."""
    if not sys.platform.startswith("linux"):
        return None
    return subprocess.Popen(
        # The file as a script: the reaper imports only the standard library, not nsp_env.
        [sys.executable, str(Path(__file__).resolve()), str(os.getpid())],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
    )


def stop_reaper(reaper: subprocess.Popen | None) -> None:
    """Stop a reaper whose parent is alive (it then kills nothing)."""
    if reaper is not None:
        reaper.terminate()
        reaper.wait()


if __name__ == "__main__":
    reap(int(sys.argv[1]))
