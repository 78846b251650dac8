"""Timing and memory helpers shared by the benchmarks: medians, isolated child processes."""

from __future__ import annotations

import multiprocessing
import resource
import statistics
import time
from collections.abc import Callable
from typing import Any


def median_ms(
    fn: Callable[[], Any], min_repeats: int = 10, min_seconds: float = 1.0
) -> tuple[float, float]:
    """(median, mean) wall time of ``fn()`` in ms, after a warm-up, over >= min_repeats calls
    and >= min_seconds."""
    for _ in range(3):
        fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_repeats or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if len(times) >= 2000:
            break
    return 1e3 * statistics.median(times), 1e3 * statistics.fmean(times)


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _child(fn: Callable[..., dict], kwargs: dict, threads: int, queue) -> None:
    import torch

    torch.set_num_threads(threads)
    try:
        row = fn(**kwargs)
        row["peak_rss_mb"] = round(peak_rss_mb(), 1)
        queue.put(row)
    except Exception as error:  # reported as a row, so one failing config does not stop a run
        queue.put({**kwargs, "error": f"{type(error).__name__}: {error}"})


def run_isolated(fn: Callable[..., dict], threads: int = 2, **kwargs: Any) -> dict:
    """``fn(**kwargs)`` in a fresh process (own peak memory, no warm caches); its result row."""
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=_child, args=(fn, kwargs, threads, queue))
    process.start()
    row = queue.get()
    process.join()
    return row
