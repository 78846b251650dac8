"""The arithmetic floor of a step: the NSP networks' multiply-adds at this host's matmul peak.

A step cannot run faster than its matrix products at the best rate the BLAS reaches here, with
the threads the benchmark uses. Every step row is reported as a multiple of that floor, so the
table reads the same on any host (issue 24: the 2-core guest has been an Intel AMX CPU and an
AMD AVX2 one, 2-2.4x apart in absolute time).
"""

from __future__ import annotations

import statistics
import time

import torch
from torch import nn


def linear_macs(layers: nn.Module) -> int:
    """Multiply-adds of one row through every `nn.Linear` in ``layers``."""
    return sum(m.in_features * m.out_features for m in layers.modules() if isinstance(m, nn.Linear))


def lstm_macs(cell: nn.LSTMCell) -> int:
    """Multiply-adds of one row through one LSTM cell step (input and hidden gate products)."""
    return (cell.input_size + cell.hidden_size) * 4 * cell.hidden_size


def nsp_macs(model, rows: int, pairs: int, lstm_steps: float = 1.0) -> int:
    """Multiply-adds of one NSP step: per agent both encoders (embedding, ``lstm_steps`` LSTM
    steps, code layer) and the tau decoder; per real pair the neighbour MLP and k decoder.

    ``lstm_steps`` = 1 for an ordinary step; (window - 1 + obs_len - 1) / window on average
    with the receding-window warm-up (1.5 for window 12, 8 observed frames).
    """
    per_agent = 0.0
    for encoder in (model.goal.encoder, model.collision.encoder):
        per_agent += lstm_steps * (linear_macs(encoder.embed) + lstm_macs(encoder.cell))
        per_agent += linear_macs(encoder.out)
    per_agent += linear_macs(model.goal.destination) + linear_macs(model.goal.decoder)
    per_pair = linear_macs(model.collision.neighbour) + linear_macs(model.collision.decoder)
    return round(rows * per_agent + pairs * per_pair)


def _best_gflops(fn, flop: float, repeats: int) -> float:
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    # The median of the fastest half: a peak, but not one lucky call.
    fastest = sorted(times)[: max(1, repeats // 2)]
    return flop / statistics.median(fastest) / 1e9


def matmul_peak_gflops(repeats: int = 20) -> dict[str, float]:
    """float32 GFLOP/s of this host's BLAS on the networks' largest product (the LSTM gates of
    both encoders, [2, 400, 321] x [2, 321, 1024]) and on a 1024^3 square, with the current
    ``torch.get_num_threads()``; ``peak`` is the better of the two."""
    g = torch.Generator().manual_seed(0)
    a = torch.randn(2, 400, 321, generator=g)
    w = torch.randn(2, 321, 1024, generator=g)
    x = torch.randn(1024, 1024, generator=g)
    y = torch.randn(1024, 1024, generator=g)
    gates = _best_gflops(lambda: torch.bmm(a, w), 2 * 2 * 400 * 321 * 1024, repeats)
    square = _best_gflops(lambda: torch.mm(x, y), 2 * 1024**3, max(5, repeats // 2))
    return {
        "gates_gflops": round(gates, 1),
        "square_gflops": round(square, 1),
        "peak_gflops": round(max(gates, square), 1),
    }


def floor_ms(macs: float, peak_gflops: float) -> float:
    """Milliseconds of ``macs`` multiply-adds (2 FLOP each) at ``peak_gflops``."""
    return 2.0 * macs / (peak_gflops * 1e9) * 1e3
