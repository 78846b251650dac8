"""Episodes independent of torch's thread count (``CrowdConfig.deterministic``).

CPU matrix products split their work by the number of threads, and the split changes the order
in which partial sums are added: measured on this project's 2-core CPU, the same seeded episode
(plaza, 50 agents, 4 learned, seeded random actions) under ``torch.set_num_threads(1)`` and
``(2)`` first differed at step 72, in an ``addmm`` of an NSP network layer ([11, 64] x
[64, 256]); from there the trajectories drift apart (the issue's report: 7 cm by step 300).
Pinning the simulator's calls to one thread makes them independent of the caller's setting.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import TypeVar

import torch

F = TypeVar("F", bound=Callable)

#: Threads the simulator runs on when ``CrowdConfig.deterministic`` is set.
DETERMINISTIC_THREADS = 1


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)``, restoring the caller's count after."""
    before = torch.get_num_threads()
    if before == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def pinned_when_deterministic(method: F) -> F:
    """Decorate a simulator method: with ``self.config.deterministic`` it runs on
    `DETERMINISTIC_THREADS` torch threads (nested calls keep the count, at no cost)."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if not self.config.deterministic:
            return method(self, *args, **kwargs)
        with torch_threads(DETERMINISTIC_THREADS):
            return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]
