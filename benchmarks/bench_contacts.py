"""Time ContactDetector.detect (pymunk, SENSE mode) against the O(N^2) torch brute force.

Crowds of radius-15 px discs at a constant density (300 agents per 600 x 600 px, as in the
tests), B = 1, torch.set_num_threads(2). Agents random-walk between calls so pymunk's
broadphase tree has real updates to do. Also times a pymunk collision-callback variant, the
alternative to the arbiter batch API that detect() uses.

    python benchmarks/bench_contacts.py [--calls 200]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import pymunk
import pymunk.batch as pmb
import torch

from nsp_env.physics.contacts import ContactDetector, brute_force_contacts

RADIUS_PX = 15.0
SIZES = (50, 100, 200, 500, 1000)


def _median_ms(fn: Callable[[int], object], calls: int) -> float:
    fn(0)  # warm-up
    times = []
    for k in range(calls):
        t0 = time.perf_counter()
        fn(k)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _callback_detector(n: int) -> Callable[[np.ndarray], list[tuple[int, int]]]:
    """Same candidate search through a Python pre_solve callback (one call per pair)."""
    space = pymunk.Space()
    space.collision_persistence = 1
    slot_of: dict[pymunk.Shape, int] = {}
    for k in range(n):
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        shape = pymunk.Circle(body, RADIUS_PX)
        shape.collision_type = 1
        space.add(body, shape)
        slot_of[shape] = k
    found: list[tuple[int, int]] = []

    def pre_solve(arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: object) -> None:
        a, b = arbiter.shapes
        found.append((slot_of[a], slot_of[b]))

    space.on_collision(1, 1, pre_solve=pre_solve)
    rec = np.zeros(2 * n)
    buf = pmb.Buffer()
    buf.set_float_buf(rec)

    def run(pos: np.ndarray) -> list[tuple[int, int]]:
        found.clear()
        rec[:] = pos.reshape(-1)
        pmb.set_space_bodies(space, pmb.BodyFields.POSITION, buf)
        space.step(1.0)
        return found

    return run


def _bench_size(n: int, calls: int) -> tuple[float, int, float, float, float]:
    """(box side, pairs at t=0, detect ms, callback ms, brute-force ms) for N = n."""
    box = 600.0 * np.sqrt(n / 300.0)
    g = torch.Generator().manual_seed(n)
    start = torch.rand(1, n, 2, generator=g) * box
    # Precomputed random walk, 2 px steps, so the timed loop holds only the call itself.
    walk = start + torch.randn(calls + 1, 1, n, 2, generator=g).cumsum(0) * 2.0
    walk_np = walk.double().numpy()
    alive = torch.ones(1, n, dtype=torch.bool)
    det = ContactDetector(1, n, RADIUS_PX)
    cb = _callback_detector(n)

    t_det = _median_ms(lambda k: det.detect(walk[k], alive), calls)
    t_cb = _median_ms(lambda k: cb(walk_np[k, 0]), calls)
    t_bf = _median_ms(lambda k: brute_force_contacts(walk[k], alive, RADIUS_PX), calls)
    pairs = det.detect(walk[0], alive)
    assert torch.equal(pairs, brute_force_contacts(walk[0], alive, RADIUS_PX))
    assert len(cb(walk_np[0, 0])) == pairs.shape[0]
    return box, pairs.shape[0], t_det, t_cb, t_bf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200, help="timed calls per size")
    args = parser.parse_args()
    torch.set_num_threads(2)

    print(f"detect() vs brute force, B=1, r={RADIUS_PX:g} px, median of {args.calls} calls")
    header = (
        f"{'N':>6} {'box px':>7} {'pairs':>6} {'detect ms':>10} {'callback ms':>12} "
        f"{'brute ms':>9} {'brute/detect':>13}"
    )
    print(header)
    print("-" * len(header))
    for n in SIZES:
        box, n_pairs, t_det, t_cb, t_bf = _bench_size(n, args.calls)
        print(
            f"{n:>6} {box:>7.0f} {n_pairs:>6} {t_det:>10.3f} {t_cb:>12.3f} "
            f"{t_bf:>9.3f} {t_bf / t_det:>13.1f}"
        )


if __name__ == "__main__":
    main()
