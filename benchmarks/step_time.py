"""Step time of the crowd with fixed (social force) parameters, CPU, median of repeated steps.

    python benchmarks/step_time.py [--threads 2] [--repeats 200]

Columns: physics = `nsp_env.physics.step` alone (neighbours, three forces, Euler);
simulator = `CrowdSimulator.step` (physics + solid walls + pymunk contacts + ledger + rewards);
+obs = simulator step plus the observations of every agent.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.physics import step
from nsp_env.scenes import load_scene


def _median_ms(fn, repeats: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def measure(n_agents: int, n_envs: int, repeats: int, scene_name: str = "plaza") -> dict:
    scene = load_scene(scene_name)
    config = CrowdConfig(n_agents=n_agents, max_steps=10**9, on_goal="respawn")
    sim = CrowdSimulator(scene, config, n_envs=n_envs)
    if n_agents > 500:
        # Large crowds do not fit the plaza's border band; start them anywhere walkable.
        import numpy as np

        free = ~scene.obstacle_mask
        rows, cols = np.nonzero(free)
        g = np.random.default_rng(0)
        pick = g.choice(len(rows), size=(n_envs, n_agents), replace=n_envs > 1)
        pos = np.stack([cols[pick], rows[pick]], -1) + 0.5
        sim.reset(seed=0, positions_px=torch.tensor(pos, dtype=torch.float32))
    else:
        sim.reset(seed=0)
    for _ in range(5):
        sim.step()
    state = sim.state

    def physics():
        step(state, sim.field, sim.crowd_model, sim.force_config)

    def simulator():
        sim.step()

    def with_obs():
        sim.step()
        sim.observe()

    return {
        "N": n_agents,
        "B": n_envs,
        "physics_ms": _median_ms(physics, repeats),
        "simulator_ms": _median_ms(simulator, repeats),
        "simulator_obs_ms": _median_ms(with_obs, repeats),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--agents", type=int, nargs="+", default=[50, 100, 200, 500, 1000])
    parser.add_argument("--json", type=str, default=None, help="also write the rows as JSON")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = [measure(n, 1, args.repeats) for n in args.agents]
    print(
        f"torch {torch.__version__}, {args.threads} threads, plaza, B = 1, "
        "median ms per 0.4 s step"
    )
    print(f"| {'N':>5} | {'physics':>8} | {'simulator':>9} | {'+obs':>8} |")
    print(f"|{'-' * 7}|{'-' * 10}|{'-' * 11}|{'-' * 10}|")
    for r in rows:
        print(
            f"| {r['N']:>5} | {r['physics_ms']:>8.3f} | {r['simulator_ms']:>9.3f} |"
            f" {r['simulator_obs_ms']:>8.3f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
