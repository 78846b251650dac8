"""Routes check: N pedestrians of the default crowd for a number of steps on each scene; goal
success and stuck pedestrians, with geodesic routes and with the paper's straight-line goals.

    python -m benchmarks.routes                              # built-ins, SDD masks, ETH/UCY maps
    python -m benchmarks.routes --scenes plaza sdd/coupa_0 --routes geodesic straight \\
        --json runs/routes.json

A pedestrian is *stuck at the end* when it is alive, has not arrived and moved under 0.5 m over
the last 10 s of the run (measured on the trajectory, independent of the simulator's own
detector); *stuck events* are the simulator's detections during the run (each one replanned).
Goal success is the share of pedestrians that arrived (at their last goal, after replans).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from nsp_env.crowd_models import default_crowd_model, make_crowd_model
from nsp_env.env import CrowdConfig, CrowdSimulator
from nsp_env.routes import RouteConfig, StuckConfig
from nsp_env.scenes import list_scenes, load_scene


def check_scene(
    name: str, mode: str, n_agents: int = 100, steps: int = 300, seed: int = 0, model=None
) -> dict:
    """One run of ``n_agents`` on scene ``name``; goal success and stuck counts."""
    scene = load_scene(name)
    config = CrowdConfig(
        n_agents=n_agents,
        max_steps=steps,
        routes=RouteConfig(mode=mode),
        stuck=StuckConfig(replan="goal"),  # both modes replan (docs/routes.md's table)
    )
    model = model or default_crowd_model()
    source, force = make_crowd_model(model, scene, config)
    start = time.perf_counter()
    sim = CrowdSimulator(scene, config, crowd_model=source, force_config=force)
    sim.reset(seed=seed)
    build_s = time.perf_counter() - start
    window = round(config.stuck.window_s / config.dt)
    track = [sim.state.position.clone()]
    arrived = torch.zeros_like(sim.state.alive)
    for _ in range(steps):
        arrived |= sim.step().arrived
        track.append(sim.state.position.clone())
    moved = torch.linalg.vector_norm(track[-1] - track[-1 - window], dim=-1)
    stuck_end = sim.state.alive & ~arrived & (moved * scene.metres_per_pixel < 0.5)
    row = {
        "scene": name,
        "routes": mode,
        "model": model,
        "agents": n_agents,
        "steps": steps,
        "goal_success": float(arrived.float().mean()),
        "stuck_at_end": int(stuck_end.sum()),
        "stuck_events": int(sim.stuck_total.sum()),
        "collision_rate": float(sim.ledger.collision_rate(n_agents)[0]),
        "setup_s": round(build_s, 2),
        "wall_s": round(time.perf_counter() - start, 1),
    }
    if sim.routes is not None:
        row["fields"] = sim.routes.fields_built
        row["field_pool_mb"] = round(sim.routes.memory_bytes / 2**20, 1)
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", nargs="*", help="scene names (default: every listed scene)")
    parser.add_argument(
        "--routes", nargs="+", default=["geodesic"], choices=["geodesic", "straight"]
    )
    parser.add_argument("--agents", type=int, default=100)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", default=None, help="crowd model (default: nsp when shipped)")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args(argv)
    scenes = args.scenes or list_scenes()
    rows = []
    print("| scene | routes | goal success | stuck at end | stuck events | R_col | wall s |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in scenes:
        for mode in args.routes:
            row = check_scene(name, mode, args.agents, args.steps, args.seed, args.model)
            rows.append(row)
            print(
                f"| {name} | {mode} | {100 * row['goal_success']:.0f} % | {row['stuck_at_end']} "
                f"| {row['stuck_events']} | {100 * row['collision_rate']:.2f} % "
                f"| {row['wall_s']} |",
                flush=True,
            )
            if args.json is not None:
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
