"""The paper's density-generalisation experiment (supplement A.1, spec 8), closed loop.

Protocol, with every choice the paper leaves open made explicit (`DensityProtocol`):

* N agents start at random walkable cells within ``band_px`` of the map border, at least 2r apart,
  walking towards a random goal in the same band at least half the map diagonal away (in line of
  sight of large obstacles), at a speed drawn around 1.3 m/s.
* dt = 0.4 s (NSP's training step; the paper's "FPS = 10" conflicts with it), 30 s simulated
  (75 steps). The arrival deadline T is the straight-line distance over the start speed.
* LSTM warm-up: a straight-line history at the start velocity (`NSPCrowdModel`); no CVAE (the
  deterministic model, as the paper cannot select CVAE samples without ground truth).
* At the goal an agent leaves the scene.
* Intervals (1) 0-8 s, (2) 4-12 s, (3) 8-16 s, each 20 frames at 2.5 fps; the collision rate of
  an interval is M / (N (N - 1) / 2) over its last 12 frames, from the pymunk contact ledger,
  N = agents present in those frames; a pair collides when its discs overlap (distance < 2r).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np
import torch

from nsp_env.crowd_models import make_crowd_model
from nsp_env.env.config import CrowdConfig
from nsp_env.env.simulator import CrowdSimulator
from nsp_env.physics.contacts import ContactLedger
from nsp_env.scenes import Scene, boundary_band, load_scene

#: Paper numbers, NSP, collision rate % per interval (1), (2), (3), avg (spec 9.4).
PAPER_NSP = {
    ("sdd/coupa_0", 50): (0.6, 0.6, 0.6, 0.6),
    ("sdd/coupa_0", 74): (0.2, 0.3, 0.5, 0.3),
    ("sdd/coupa_0", 100): (0.3, 0.7, 0.4, 0.5),
    ("sdd/coupa_0", 150): (0.2, 0.5, 1.0, 0.6),
    ("sdd/coupa_0", 200): (0.2, 0.5, 0.8, 0.5),
    ("eth_ucy/zara2", 32): (0.2, 0.2, 0.0, 0.1),
}


@dataclasses.dataclass(frozen=True)
class DensityProtocol:
    """The open choices of the paper's protocol (module docstring).

    Attributes:
        duration_s: simulated time, s.
        intervals_s: start of each 8 s interval, s.
        interval_frames: frames per interval at 2.5 fps (8 observed + 12 scored).
        scored_frames: the last frames of each interval that are scored.
        band_m: start and goal region: walkable cells within this distance of the border, m.
    """

    duration_s: float = 30.0
    intervals_s: tuple[float, ...] = (0.0, 4.0, 8.0)
    interval_frames: int = 20
    scored_frames: int = 12
    band_m: float = 4.0


@functools.lru_cache(maxsize=8)
def density_scene(scene: Scene, band_m: float) -> Scene:
    """The scene with start and goal regions widened to a border band of ``band_m`` metres
    (cached, so that the physics tables of the scene are built once per sweep)."""
    band = boundary_band(scene.labels.shape, int(round(band_m / scene.metres_per_pixel)))
    return dataclasses.replace(scene, spawn_mask=band, goal_mask=band)


def run_density_cell(
    scene_name: str,
    n_agents: int,
    model: str,
    seed: int,
    protocol: DensityProtocol = DensityProtocol(),
    data_root: str | None = None,
) -> dict:
    """One (scene, N, crowd model, seed) cell: collision rate per interval, %, and timings."""
    started = time.perf_counter()
    scene = density_scene(load_scene(scene_name, root=data_root), protocol.band_m)
    config = CrowdConfig(n_agents=n_agents, max_steps=10**6, walls="solid")
    crowd_model, force_config = make_crowd_model(model, scene, config)
    sim = CrowdSimulator(scene, config, crowd_model=crowd_model, force_config=force_config)
    dt = config.dt
    steps = int(round(protocol.duration_s / dt))
    starts = [int(round(s / dt)) for s in protocol.intervals_s]
    # Frame f of the run is the state after f steps; interval k scores frames
    # [start + interval_frames - scored_frames, start + interval_frames).
    scored = [
        range(s + protocol.interval_frames - protocol.scored_frames, s + protocol.interval_frames)
        for s in starts
    ]
    ledgers = [ContactLedger(1, n_agents) for _ in scored]
    present = [torch.zeros(n_agents, dtype=torch.bool) for _ in scored]
    sim.reset(seed=seed)
    for frame in range(1, steps + 1):
        outcome = sim.step()
        for k, frames in enumerate(scored):
            if frame in frames:
                ledgers[k].record(outcome.contacts)
                present[k] |= sim.state.alive[0] | outcome.arrived[0]
    rates = []
    for ledger, alive in zip(ledgers, present, strict=True):
        rates.append(100.0 * float(ledger.collision_rate(int(alive.sum()))[0]))
    return {
        "scene": scene_name,
        "agents": n_agents,
        "model": model,
        "seed": seed,
        "rates_percent": rates,
        "avg_percent": float(np.mean(rates)),
        "colliding_pairs": [int(ledger.pair_counts[0]) for ledger in ledgers],
        "agents_scored": [int(p.sum()) for p in present],
        "wall_s": round(time.perf_counter() - started, 3),
    }


def run_density(
    scenes: dict[str, list[int]],
    models: list[str],
    seeds: list[int],
    protocol: DensityProtocol = DensityProtocol(),
    data_root: str | None = None,
    progress: bool = True,
) -> list[dict]:
    """Every (scene, N, model, seed) cell, in order."""
    from tqdm.auto import tqdm

    cells = [
        (s, n, m, seed) for s, ns in scenes.items() for n in ns for m in models for seed in seeds
    ]
    return [
        run_density_cell(s, n, m, seed, protocol, data_root)
        for s, n, m, seed in tqdm(cells, desc="density cells", disable=not progress)
    ]


def summarise(results: list[dict]) -> list[dict]:
    """Mean and standard deviation over seeds per (scene, N, model)."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["scene"], r["agents"], r["model"]), []).append(r)
    rows = []
    for (scene, n, model), rs in groups.items():
        rates = np.array([r["rates_percent"] + [r["avg_percent"]] for r in rs])
        rows.append(
            {
                "scene": scene,
                "agents": n,
                "model": model,
                "seeds": len(rs),
                "mean_percent": rates.mean(0).tolist(),
                "std_percent": rates.std(0).tolist(),
                "paper_nsp_percent": PAPER_NSP.get((scene, n)),
            }
        )
    return rows


def format_density_table(rows: list[dict]) -> str:
    """The paper's layout: intervals (1), (2), (3), avg, with the paper's NSP numbers beside."""
    lines = [
        "| scene | N | model | (1) % | (2) % | (3) % | avg % | paper NSP (1)/(2)/(3)/avg % |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        m, s = r["mean_percent"], r["std_percent"]
        cells = " | ".join(f"{a:.2f} +- {b:.2f}" for a, b in zip(m, s, strict=True))
        paper = (
            "/".join(f"{v:g}" for v in r["paper_nsp_percent"]) if r["paper_nsp_percent"] else "-"
        )
        lines.append(f"| {r['scene']} | {r['agents']} | {r['model']} | {cells} | {paper} |")
    return "\n".join(lines)
