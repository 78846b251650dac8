"""Soak run: a long respawning crowd per scene, checked for NaN / inf, wall leaks and memory growth.

    python benchmarks/soak.py [--steps 10000] [--agents 200] [--scenes plaza corridor crossing]
                              [--model nsp] [--json runs/soak.json] [--threads 2]

Each scene runs one `CrowdSimulator` with ``on_goal="respawn"`` (agents that arrive get a new
goal and walk on) and no truncation. Per scene it reports: steps, agents, the number of steps whose
positions / velocities / forces / rewards held a NaN or inf, the fraction of agent positions that
lie on obstacle pixels (``scene.obstacle_mask``, x = column, y = row) and outside the map (the
map edge is not a wall), the process RSS at the
start, after the warm-up (step ``--warmup``), at the end and its peak, and the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from nsp_env.crowd_models import make_crowd_model
from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.scenes import BUILTIN_SCENES, load_scene

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_mb() -> float:
    """Current resident set size of this process, MiB (Linux /proc; peak RSS elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE / 2**20
    except OSError:
        return peak_rss_mb()


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10  # bytes on macOS, KiB else


def on_obstacle(
    mask: np.ndarray, position: torch.Tensor, alive: torch.Tensor
) -> tuple[int, int, int]:
    """(centres on obstacle pixels, centres outside the map, centres checked) of alive agents.

    Non-finite positions count as outside the map.
    """
    p = position[alive].detach().cpu().numpy().astype(np.float64)
    h, w = mask.shape
    finite = np.isfinite(p).all(1)
    col = np.floor(np.where(finite, p[:, 0], -1.0)).astype(np.int64)
    row = np.floor(np.where(finite, p[:, 1], -1.0)).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    on = mask[row[inside], col[inside]]
    return int(on.sum()), int((~inside).sum()), len(p)


def soak_scene(
    scene_name: str,
    steps: int,
    agents: int,
    model: str = "nsp",
    seed: int = 0,
    warmup: int = 500,
    progress: bool = True,
) -> dict:
    """Run one scene for ``steps`` steps; returns its row of the report."""
    rss_start = rss_mb()
    scene = load_scene(scene_name)
    config = CrowdConfig(n_agents=agents, on_goal="respawn", max_steps=2**62)
    crowd_model, force_config = make_crowd_model(model, scene, config)
    sim = CrowdSimulator(scene, config, crowd_model=crowd_model, force_config=force_config)
    sim.reset(seed=seed)
    mask = scene.obstacle_mask
    nonfinite_steps, first_nonfinite = 0, None
    bad, outside, checked, arrivals = 0, 0, 0, 0
    rss_warm = rss_start
    started = time.perf_counter()
    for t in tqdm(range(steps), desc=scene_name, unit="step", disable=not progress):
        out = sim.step()
        s = sim.state
        tensors = (
            s.position,
            s.velocity,
            s.goal,
            s.time_left,
            out.reward,
            out.forces.goal,
            out.forces.pedestrian,
            out.forces.environment,
        )
        if not all(bool(torch.isfinite(x).all()) for x in tensors):
            nonfinite_steps += 1
            if first_nonfinite is None:
                first_nonfinite = t
        b, o, c = on_obstacle(mask, s.position, s.alive)
        bad, outside, checked = bad + b, outside + o, checked + c
        arrivals += int(out.arrived.sum())
        if t + 1 == min(warmup, steps):
            rss_warm = rss_mb()
    wall = time.perf_counter() - started
    return {
        "scene": scene_name,
        "model": model,
        "steps": steps,
        "agents": agents,
        "arrivals": arrivals,
        "nonfinite_steps": nonfinite_steps,
        "first_nonfinite_step": first_nonfinite,
        "obstacle_positions": bad,
        "positions_checked": checked,
        "obstacle_fraction": bad / max(checked, 1),
        "outside_positions": outside,
        "outside_fraction": outside / max(checked, 1),
        "rss_start_mb": round(rss_start, 1),
        "rss_warm_mb": round(rss_warm, 1),
        "rss_end_mb": round(rss_mb(), 1),
        "rss_peak_mb": round(peak_rss_mb(), 1),
        "warmup_step": min(warmup, steps),
        "wall_s": round(wall, 1),
        "ms_per_step": round(1e3 * wall / max(steps, 1), 2),
    }


def markdown_table(rows: list[dict]) -> str:
    head = (
        "| scene | steps | agents | arrivals | NaN/inf steps | on obstacle | outside map | "
        "RSS start / warm / end / peak (MiB) | wall (s) |\n|---|---|---|---|---|---|---|---|---|"
    )
    lines = [
        f"| {r['scene']} | {r['steps']} | {r['agents']} | {r['arrivals']} | "
        f"{r['nonfinite_steps']} | {100 * r['obstacle_fraction']:.4f} % "
        f"({r['obstacle_positions']}/{r['positions_checked']}) | "
        f"{100 * r['outside_fraction']:.4f} % ({r['outside_positions']}) | "
        f"{r['rss_start_mb']:.0f} / {r['rss_warm_mb']:.0f} / {r['rss_end_mb']:.0f} / "
        f"{r['rss_peak_mb']:.0f} | {r['wall_s']:.1f} |"
        for r in rows
    ]
    return "\n".join([head, *lines])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--agents", type=int, default=200)
    parser.add_argument("--scenes", nargs="+", default=list(BUILTIN_SCENES))
    parser.add_argument("--model", default="nsp", help="crowd model: nsp, nsp:<ckpt>, sf25, sf50")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warmup", type=int, default=500, help="step of the 'warm' RSS sample")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = []
    for name in args.scenes:
        rows.append(
            soak_scene(
                name,
                args.steps,
                args.agents,
                args.model,
                args.seed,
                args.warmup,
                progress=not args.no_progress,
            )
        )
        print(json.dumps(rows[-1]), flush=True)
    print(markdown_table(rows))
    if args.json is not None:
        from nsp_env.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(rows, indent=2) + "\n")
    return 0 if all(r["nonfinite_steps"] == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
