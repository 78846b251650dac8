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

Two modes (``mode``):

* ``"closed"``: the named policy drives every agent for the whole run (crowd models ``nsp``,
  ``sf25``, ``sf50``; or a policy, ``cv``, ``lstm``, ``orca``, ``module:callable``, see
  `nsp_env.experiments.drivers`), scored from the pymunk contact ledger as above.
* ``"open"`` (the paper's protocol for the other predictors, Y-net and S-CSR): the crowd is
  simulated by ``crowd`` (NSP), and in every interval a predictor is fed the first 8 simulated
  frames of each agent present at the 8th frame and predicts the next 12; those 12 predicted
  frames are scored with the same predicate (discs overlap, d^2 < (2r)^2 in float64) and
  R_col = M / (N (N - 1) / 2), N = agents predicted.

Every rate is also scored with discs of half the radius (``small_disc``): the paper's main text
gives r = 15 px on SDD, but the supplement, where this experiment is, draws 7.5 px discs (spec 7
#24, spec 8 asks for both).

Cells run through `nsp_env.experiments.sweep` (worker processes or Ray, cached per cell).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time

import numpy as np
import torch

from nsp_env.env.config import CrowdConfig
from nsp_env.env.simulator import CrowdSimulator
from nsp_env.experiments.drivers import build_driver, open_loop_predict
from nsp_env.metrics import collision_rate, window_collision_pairs
from nsp_env.physics.contacts import ContactLedger
from nsp_env.routes.config import RouteConfig, StuckConfig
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

PAPER_COLUMNS = ("1", "2", "3", "avg")


@dataclasses.dataclass(frozen=True)
class DensityProtocol:
    """The open choices of the paper's protocol (module docstring).

    Attributes:
        duration_s: simulated time, s.
        intervals_s: start of each 8 s interval, s.
        interval_frames: frames per interval at 2.5 fps (8 observed + 12 scored).
        scored_frames: the last frames of each interval that are scored.
        band_m: start and goal region: walkable cells within this distance of the border, m.
        small_disc_scale: the rates are also scored with discs of this fraction of the agent
            radius r (0.5: the 7.5 px discs the supplement draws for SDD, against r = 15 px in
            its main text, spec 7 #24); 0 skips this second score.
        routes: "straight", the paper's straight-line goals and sampling (with stuck
            pedestrians counted, not replanned), or "geodesic": sub-goals on geodesic routes,
            reachable starts and goals, stuck pedestrians replanned (`nsp_env.routes`).
    """

    duration_s: float = 30.0
    intervals_s: tuple[float, ...] = (0.0, 4.0, 8.0)
    interval_frames: int = 20
    scored_frames: int = 12
    band_m: float = 4.0
    small_disc_scale: float = 0.5
    routes: str = "straight"

    def __post_init__(self) -> None:
        if self.routes not in ("straight", "geodesic"):
            raise ValueError(
                f"DensityProtocol.routes must be 'straight' or 'geodesic', got {self.routes!r}"
            )


@functools.lru_cache(maxsize=8)
def density_scene(scene: Scene, band_m: float) -> Scene:
    """The scene with start and goal regions widened to a border band of ``band_m`` metres
    (cached, so that the physics tables of the scene are built once per sweep)."""
    band = boundary_band(scene.labels.shape, int(round(band_m / scene.metres_per_pixel)))
    return dataclasses.replace(scene, spawn_mask=band, goal_mask=band)


@functools.lru_cache(maxsize=8)
def density_scene_by_name(scene_name: str, band_m: float, data_root: str | None = None) -> Scene:
    """`density_scene` of a scene name, cached by name: `load_scene` returns a new `Scene` each
    call, which would miss `density_scene`'s cache and the physics' per-scene tables (about 1.5 s
    of a 200-agent coupa_0 cell)."""
    return density_scene(load_scene(scene_name, root=data_root), band_m)


def _density_simulator(
    scene_name: str, n_agents: int, model: str, protocol: DensityProtocol, data_root: str | None
) -> CrowdSimulator:
    scene = density_scene_by_name(scene_name, protocol.band_m, data_root)
    config = CrowdConfig(
        n_agents=n_agents,
        max_steps=10**6,
        walls="solid",
        routes=RouteConfig(mode=protocol.routes),
        stuck=StuckConfig(replan="goal" if protocol.routes == "geodesic" else "none"),
    )
    return CrowdSimulator(scene, config, **build_driver(model, scene, config).simulator_kwargs())


def run_density_cell(
    scene_name: str,
    n_agents: int,
    model: str,
    seed: int,
    protocol: DensityProtocol = DensityProtocol(),
    data_root: str | None = None,
    mode: str = "closed",
    crowd: str = "nsp",
) -> dict:
    """One (scene, N, policy, seed, mode) cell: collision rate per interval, %, and timings.

    ``mode="open"``: ``model`` is a predictor scored open loop on the frames ``crowd`` simulates.
    """
    if mode == "open":
        return run_open_loop_cell(scene_name, n_agents, model, seed, protocol, data_root, crowd)
    if mode != "closed":
        raise ValueError(f"mode must be 'closed' or 'open', got {mode!r}")
    started = time.perf_counter()
    sim = _density_simulator(scene_name, n_agents, model, protocol, data_root)
    config = sim.config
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
    frames_px: list[list[torch.Tensor]] = [[] for _ in scored]  # scored frames, px
    frames_present: list[list[torch.Tensor]] = [[] for _ in scored]
    sim.reset(seed=seed)
    for frame in range(1, steps + 1):
        outcome = sim.step()
        for k, frames in enumerate(scored):
            if frame in frames:
                ledgers[k].record(outcome.contacts)
                # An agent that arrives in this step is still scored at its arrival point.
                frames_px[k].append(sim.state.position[0].clone())
                frames_present[k].append(sim.state.alive[0] | outcome.arrived[0])
    intervals = [
        (torch.stack(p), torch.stack(a)) for p, a in zip(frames_px, frames_present, strict=True)
    ]
    present = [a.any(0) for _, a in intervals]  # [N]: scored in some frame of the interval
    rates = []
    for ledger, alive in zip(ledgers, present, strict=True):
        rates.append(100.0 * float(ledger.collision_rate(int(alive.sum()))[0]))
    return {
        "scene": scene_name,
        "agents": n_agents,
        "model": model,
        "mode": "closed",
        "routes": protocol.routes,
        "seed": seed,
        "stuck_events": int(sim.stuck_total.sum()),
        "rates_percent": rates,
        "avg_percent": float(np.mean(rates)),
        "colliding_pairs": [int(ledger.pair_counts[0]) for ledger in ledgers],
        "agents_scored": [int(p.sum()) for p in present],
        **small_disc_score(intervals, float(sim.radius_px), protocol.small_disc_scale),
        "wall_s": round(time.perf_counter() - started, 3),
    }


def small_disc_score(
    intervals: list[tuple[torch.Tensor, torch.Tensor | None]], radius_px: float, scale: float
) -> dict:
    """The rates again with discs of ``scale`` r (`DensityProtocol.small_disc_scale`), from the
    scored frames ``[T, N, 2]`` px and who is present ``[T, N]`` (None: everyone) of each
    interval; {} when ``scale`` is 0."""
    if scale <= 0:
        return {}
    rates, pairs = [], []
    for positions, present in intervals:
        scored = positions.shape[1] if present is None else int(present.any(0).sum())
        count = int(window_collision_pairs(positions, present, 2.0 * scale * radius_px).sum())
        pairs.append(count)
        rates.append(100.0 * float(collision_rate(count, scored)))
    return {
        "small_disc": {
            "scale": scale,
            "radius_px": scale * radius_px,
            "rates_percent": rates,
            "avg_percent": float(np.mean(rates)),
            "colliding_pairs": pairs,
        }
    }


@functools.lru_cache(maxsize=4)
def simulated_frames(
    scene_name: str,
    n_agents: int,
    crowd: str,
    seed: int,
    frames: int,
    band_m: float,
    data_root: str | None = None,
) -> dict:
    """Frames 0..``frames`` of a density run of ``crowd`` (cached: the open-loop cells of several
    predictors share one simulation per worker). Tensors are CPU, px."""
    protocol = DensityProtocol(band_m=band_m)
    sim = _density_simulator(scene_name, n_agents, crowd, protocol, data_root)
    state = sim.reset(seed=seed)
    positions, alive = [state.position[0].clone()], [state.alive[0].clone()]
    time_left = [state.time_left[0].clone()]
    for _ in range(frames):
        sim.step()
        positions.append(sim.state.position[0].clone())
        alive.append(sim.state.alive[0].clone())
        time_left.append(sim.state.time_left[0].clone())
    return {
        "scene": sim.scene,
        "positions": torch.stack(positions),  # [F + 1, N, 2]
        "alive": torch.stack(alive),  # [F + 1, N]
        "time_left": torch.stack(time_left),
        "goal": state.goal[0].clone(),
        "radius_px": float(sim.radius_px),
        "dt": sim.config.dt,
    }


def open_loop_futures(
    scene_name: str,
    n_agents: int,
    predictor: str,
    seed: int,
    protocol: DensityProtocol = DensityProtocol(),
    data_root: str | None = None,
    crowd: str = "nsp",
) -> tuple[dict, list[tuple[torch.Tensor, torch.Tensor]]]:
    """The open-loop protocol's inputs and outputs: the ``crowd`` run (`simulated_frames`) and,
    per interval, (the first 8 simulated frames ``[M, 8, 2]`` of the M agents present at the 8th,
    the ``predictor``'s next ``scored_frames`` frames ``[M, 12, 2]``), px."""
    from nsp_env.experiments.drivers import predictor_policy

    dt = CrowdConfig().dt
    starts = [int(round(s / dt)) for s in protocol.intervals_s]
    observed = protocol.interval_frames - protocol.scored_frames
    run = simulated_frames(
        scene_name,
        n_agents,
        crowd,
        seed,
        max(starts) + protocol.interval_frames - 1,
        protocol.band_m,
        data_root,
    )
    policy = predictor_policy(predictor)
    generator = torch.Generator().manual_seed(int(seed))
    intervals = []
    for s in starts:
        last = s + observed - 1  # the 8th observed frame
        who = run["alive"][last]
        history = run["positions"][s : last + 1, who].transpose(0, 1)  # [M, 8, 2]
        future = history.new_zeros(0, protocol.scored_frames, 2)
        if int(who.sum()):
            future = open_loop_predict(
                policy,
                history,
                run["scene"],
                run["dt"],
                generator,
                goals_px=run["goal"][who],
                time_left=run["time_left"][last, who],
            )[:, : protocol.scored_frames]
            if future.shape[1] < protocol.scored_frames:
                raise ValueError(
                    f"predictor {predictor!r} predicts {future.shape[1]} frames; the density "
                    f"experiment scores {protocol.scored_frames}"
                )
        intervals.append((history, future))
    return run, intervals


def run_open_loop_cell(
    scene_name: str,
    n_agents: int,
    predictor: str,
    seed: int,
    protocol: DensityProtocol = DensityProtocol(),
    data_root: str | None = None,
    crowd: str = "nsp",
    futures: tuple[dict, list[tuple[torch.Tensor, torch.Tensor]]] | None = None,
) -> dict:
    """One open-loop cell: ``predictor`` fed the first 8 frames ``crowd`` simulated in each
    interval, its 12 predicted frames scored (module docstring). ``futures``: the
    `open_loop_futures` of these arguments, if already computed."""
    started = time.perf_counter()
    run, intervals = futures or open_loop_futures(
        scene_name, n_agents, predictor, seed, protocol, data_root, crowd
    )
    rates, pairs, scored = [], [], []
    for _, future in intervals:
        m = future.shape[0]
        hits = window_collision_pairs(future.transpose(0, 1), None, 2 * run["radius_px"])
        count = int(hits.sum())
        pairs.append(count)
        scored.append(m)
        rates.append(100.0 * float(collision_rate(count, m)))
    return {
        "scene": scene_name,
        "agents": n_agents,
        "model": predictor,
        "mode": "open",
        "crowd": crowd,
        "seed": seed,
        "rates_percent": rates,
        "avg_percent": float(np.mean(rates)),
        "colliding_pairs": pairs,
        "agents_scored": scored,
        **small_disc_score(
            [(future.transpose(0, 1), None) for _, future in intervals],
            run["radius_px"],
            protocol.small_disc_scale,
        ),
        "wall_s": round(time.perf_counter() - started, 3),
    }


def density_cell(config: dict) -> dict:
    """Sweep entry point (`nsp_env.experiments.sweep`): a cell config -> its result."""
    protocol = DensityProtocol(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in config.get("protocol", {}).items()}
    )
    return run_density_cell(
        config["scene"],
        int(config["agents"]),
        config["policy"],
        int(config["seed"]),
        protocol,
        config.get("data_root"),
        mode=config.get("mode", "closed"),
        crowd=config.get("crowd", "nsp"),
    )


def density_cells(
    scenes: dict[str, list[int]],
    models: list[str],
    seeds: list[int],
    protocol: DensityProtocol = DensityProtocol(),
    data_root: str | None = None,
    open_loop: list[str] = (),
    crowd: str = "nsp",
) -> list[dict]:
    """Cell configs of a density grid: closed-loop ``models`` and open-loop ``open_loop``
    predictors (on ``crowd``'s frames), every scene x N x seed."""
    cells = []
    for scene, ns in scenes.items():
        for n in ns:
            runs = [(m, "closed") for m in models] + [(p, "open") for p in open_loop]
            for policy, mode in runs:
                for seed in seeds:
                    cell = {
                        "kind": "density",
                        "scene": scene,
                        "agents": int(n),
                        "policy": policy,
                        "mode": mode,
                        "seed": int(seed),
                        "protocol": dataclasses.asdict(protocol),
                    }
                    if mode == "open":
                        cell["crowd"] = crowd
                    if data_root is not None:
                        cell["data_root"] = str(data_root)
                    cells.append(cell)
    return cells


def run_density(
    scenes: dict[str, list[int]],
    models: list[str],
    seeds: list[int],
    protocol: DensityProtocol = DensityProtocol(),
    data_root: str | None = None,
    progress: bool = True,
    open_loop: list[str] = (),
    crowd: str = "nsp",
    out: str | os.PathLike | None = None,
    workers: int = 1,
    use_ray: bool = False,
    ray_address: str | None = None,
) -> list[dict]:
    """Every (scene, N, policy, mode, seed) cell, in order, through the grid runner
    (`nsp_env.experiments.sweep.run_grid`: ``workers`` processes or Ray, cached under
    ``out/cells`` when ``out`` is given)."""
    from nsp_env.experiments.sweep import run_grid

    cells = density_cells(scenes, models, seeds, protocol, data_root, list(open_loop), crowd)
    return run_grid(
        cells,
        out=out,
        workers=workers,
        use_ray=use_ray,
        ray_address=ray_address,
        progress=progress,
        desc="density cells",
    ).results


def summarise(results: list[dict]) -> list[dict]:
    """Mean and standard deviation over seeds per (scene, N, model, mode): rates % per interval
    and their average, colliding pairs per interval, and the same at the small discs."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        key = (r["scene"], r["agents"], r["model"], r.get("mode", "closed"))
        groups.setdefault((*key, r.get("routes", "straight")), []).append(r)
    rows = []
    for (scene, n, model, mode, routes), rs in groups.items():
        rates = np.array([r["rates_percent"] + [r["avg_percent"]] for r in rs])
        row = {
            "scene": scene,
            "agents": n,
            "model": model,
            "mode": mode,
            "crowd": rs[0].get("crowd") if mode == "open" else None,
            "routes": routes,
            "seeds": len(rs),
            "mean_percent": rates.mean(0).tolist(),
            "std_percent": rates.std(0).tolist(),
            "paper_nsp_percent": PAPER_NSP.get((scene, n)),
        }
        if all("colliding_pairs" in r for r in rs):
            pairs = np.array([r["colliding_pairs"] for r in rs], dtype=np.float64)
            pairs = np.concatenate([pairs, pairs.mean(1, keepdims=True)], 1)  # + the average
            row["mean_colliding_pairs"] = pairs.mean(0).tolist()
            row["std_colliding_pairs"] = pairs.std(0).tolist()
        if all("stuck_events" in r for r in rs):
            row["mean_stuck_events"] = float(np.mean([r["stuck_events"] for r in rs]))
        if all("small_disc" in r for r in rs):
            small = np.array(
                [r["small_disc"]["rates_percent"] + [r["small_disc"]["avg_percent"]] for r in rs]
            )
            row["small_disc"] = {
                "scale": rs[0]["small_disc"]["scale"],
                "radius_px": rs[0]["small_disc"]["radius_px"],
                "mean_percent": small.mean(0).tolist(),
                "std_percent": small.std(0).tolist(),
            }
        rows.append(row)
    return rows


def _mode_label(row: dict) -> str:
    mode = row.get("mode", "closed")
    label = f"open ({row['crowd']} crowd)" if mode == "open" and row.get("crowd") else mode
    return label + (", routes" if row.get("routes") == "geodesic" else "")


def format_density_table(rows: list[dict]) -> str:
    """The paper's layout: intervals (1), (2), (3), avg, with the paper's NSP numbers beside,
    then the average at the small discs (`DensityProtocol.small_disc_scale` r) when scored.

    ``mode``: closed (the policy drives the crowd) or open (the predictor is fed 8 frames of the
    simulated crowd and its 12 predicted frames are scored)."""
    scales = {r["small_disc"]["scale"] for r in rows if "small_disc" in r}
    small = f" | avg % at discs {'/'.join(f'{v:g}' for v in sorted(scales))} r" if scales else ""
    intervals = len(rows[0]["mean_percent"]) - 1 if rows else 3
    columns = ["scene", "N", "model", "mode", *(f"({k + 1}) %" for k in range(intervals))]
    header = " | ".join(columns) + f" | avg %{small} | paper NSP (1)/(2)/(3)/avg %"
    lines = [f"| {header} |", "| --- " * (len(columns) + 2 + bool(scales)) + "|"]
    for r in rows:
        m, s = r["mean_percent"], r["std_percent"]
        cells = " | ".join(f"{a:.2f} +- {b:.2f}" for a, b in zip(m, s, strict=True))
        if scales:
            sd = r.get("small_disc")
            cells += (
                f" | {sd['mean_percent'][-1]:.2f} +- {sd['std_percent'][-1]:.2f}" if sd else " | -"
            )
        paper = (
            "/".join(f"{v:g}" for v in r["paper_nsp_percent"]) if r["paper_nsp_percent"] else "-"
        )
        lines.append(
            f"| {r['scene']} | {r['agents']} | {r['model']} | {_mode_label(r)} | {cells} "
            f"| {paper} |"
        )
    return "\n".join(lines)


def density_csv(rows: list[dict]) -> str:
    """CSV text of `summarise` rows: one line per (scene, N, model, mode), rates % (mean and std
    over seeds) per interval and averaged, colliding pairs, the small-disc average and the
    paper's NSP numbers (empty cells: not scored / not in the paper)."""
    import csv
    import io

    intervals = len(rows[0]["mean_percent"]) - 1 if rows else 3
    names = (*(str(k + 1) for k in range(intervals)), "avg")
    keys = ["scene", "agents", "model", "mode", "crowd", "seeds"]
    keys += [f"rate_{k}_percent" for k in names] + [f"rate_{k}_std" for k in names]
    keys += [f"colliding_pairs_{k}" for k in names]
    keys += ["small_disc_radius_px", "small_disc_rate_avg_percent", "small_disc_rate_avg_std"]
    keys += [f"paper_nsp_{k}_percent" for k in PAPER_COLUMNS]
    keys += ["routes", "mean_stuck_events"]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        line = {k: r.get(k) for k in (*keys[:6], *keys[-2:])}
        for name, mean, std in zip(names, r["mean_percent"], r["std_percent"], strict=True):
            line[f"rate_{name}_percent"], line[f"rate_{name}_std"] = mean, std
        if r.get("mean_colliding_pairs"):
            for name, pairs in zip(names, r["mean_colliding_pairs"], strict=True):
                line[f"colliding_pairs_{name}"] = pairs
        if "small_disc" in r:
            sd = r["small_disc"]
            line["small_disc_radius_px"] = sd["radius_px"]
            line["small_disc_rate_avg_percent"] = sd["mean_percent"][-1]
            line["small_disc_rate_avg_std"] = sd["std_percent"][-1]
        if r["paper_nsp_percent"]:
            for name, paper in zip(PAPER_COLUMNS, r["paper_nsp_percent"], strict=True):
                line[f"paper_nsp_{name}_percent"] = paper
        writer.writerow({k: "" if v is None else v for k, v in line.items()})
    return buf.getvalue()
