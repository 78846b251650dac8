"""`nsp-env benchmark`: policies and predictors on the same scenes and seeds.

Cells are (scene, N, seed, policy, mode), run by `nsp_env.experiments.sweep.run_grid`. Modes:

* ``closed``: the policy drives all N agents of a density-protocol crowd (start and goal in the
  border band, `nsp_env.experiments.density`) for ``duration_s``. Metrics: R_col as in the
  density experiment (the average over the intervals 0-8, 4-12, 8-16 s of the pairs overlapping
  in their last 12 frames, "R_col intervals"), R_col over the whole run (pymunk ledger,
  M / (N (N - 1) / 2), "R_col run"), the smallest distance between any two agents and the
  mean over agents of each one's closest approach (m), goal success, mean time to goal (s), path
  length over straight-line distance (agents that arrived: the path walked until arrival over
  the distance from start to arrival point), the speed distribution (mean, std, 10/50/90 %
  percentiles, m/s, of every alive agent between consecutive frames) and its Wasserstein-1
  distance to the dataset's speeds (`dataset_speeds`; none without data).
* ``open`` (predictors): the density experiment's open-loop protocol: fed the first 8 frames that
  ``crowd`` (NSP) simulated in each interval, the 12 predicted frames are scored (R_col, the
  average of the 3 intervals) and their speeds compared with the data's.
* ``data-closed`` / ``data-open``: ADE / FDE on the dataset's windows of the scene (SDD: the NSP
  test windows of that video; ETH/UCY: the Social-GAN test fold of that scene, in map pixels),
  ground truth = the 12 recorded future frames. Closed loop, window w with A agents becomes A
  environments; in environment b agent b is driven by the policy, warm-started from its 8
  observed frames with its last recorded position as goal (the evaluation's "gt goal"
  diagnostic) and 12 x 0.4 s to get there, and the other A - 1 agents are replayed
  (`policies.ReplayPolicy`); walls are soft so that replayed tracks are reproduced exactly, and
  nobody leaves at the goal (a standing pedestrian starts on it): an agent that arrives keeps
  its goal and deadline and walks on for all 12 frames.
  Open loop the predictor sees the 8 observed frames. Errors in px and m.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import time

import numpy as np
import torch

from nsp_env.experiments.density import (
    DensityProtocol,
    _density_simulator,
    open_loop_futures,
    run_open_loop_cell,
)
from nsp_env.experiments.drivers import (
    as_policy,
    build_driver,
    is_force_model,
    open_loop_predict,
    predictor_policy,
)
from nsp_env.metrics import collision_rate, window_collision_pairs
from nsp_env.routes.config import RouteConfig, StuckConfig

MODES = ("closed", "open", "data-closed", "data-open")
PREDICTOR_NAMES = ("cv", "lstm")


def is_predictor(name: str) -> bool:
    """Names that have an open-loop predictor (cv, lstm[:ckpt], module:callable)."""
    return (
        name in PREDICTOR_NAMES
        or name.startswith("lstm:")
        or (":" in name and not is_force_model(name))
    )


# -- data ----------------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def dataset_windows(scene_name: str, data_root: str | None = None):
    """The dataset's 20-frame windows recorded on ``scene_name``, px (None if there are none or
    no data): SDD test windows of the video / the Social-GAN test fold of an ETH/UCY scene."""
    from nsp_env.datasets import DatasetError, load_nsp_split, load_sgan, sgan_to_pixels
    from nsp_env.paths import DataNotFoundError

    family, _, name = scene_name.partition("/")
    try:
        if family == "sdd":
            batch = load_nsp_split(data_root, "test", with_goals=False)
        elif family == "eth_ucy":
            batch = sgan_to_pixels(load_sgan(data_root, fold=name, split="test"), data_root)
        else:
            return None
    except (DatasetError, DataNotFoundError, FileNotFoundError, ValueError):
        return None
    if name not in batch.scene_names:
        return None
    rows = (batch.scene_index == batch.scene_names.index(name)).nonzero(as_tuple=True)[0]
    return batch.select(rows) if rows.numel() else None


@functools.lru_cache(maxsize=4)
def dataset_speeds(scene_name: str, data_root: str | None = None) -> np.ndarray | None:
    """Speeds, m/s, of the dataset's pedestrians on the scene (consecutive frames of its
    windows, 0.4 s apart; None without data)."""
    from nsp_env.scenes import load_scene

    batch = dataset_windows(scene_name, data_root)
    if batch is None:
        return None
    mpp = load_scene(scene_name, root=data_root).metres_per_pixel
    step = torch.linalg.vector_norm(batch.positions[:, 1:] - batch.positions[:, :-1], dim=-1)
    ok = batch.valid[:, 1:] & batch.valid[:, :-1]
    return (step[ok] * mpp / batch.dt).double().numpy()


def wasserstein1(a: np.ndarray, b: np.ndarray, quantiles: int = 2001) -> float:
    """W1 between two 1-D samples: the mean |quantile difference| over a fine quantile grid."""
    u = np.linspace(0.0, 1.0, quantiles)
    return float(np.abs(np.quantile(a, u) - np.quantile(b, u)).mean())


def speed_summary(speeds: np.ndarray, reference: np.ndarray | None) -> dict:
    """Mean, std, percentiles of ``speeds`` (m/s) and their W1 distance to ``reference``."""
    if speeds.size == 0:
        return {"speed_mean": None, "speed_std": None}
    p10, p50, p90 = np.percentile(speeds, [10, 50, 90])
    out = {
        "speed_mean": float(speeds.mean()),
        "speed_std": float(speeds.std()),
        "speed_p10": float(p10),
        "speed_p50": float(p50),
        "speed_p90": float(p90),
        "speed_w1": None if reference is None else wasserstein1(speeds, reference),
    }
    if reference is not None:
        out["data_speed_mean"] = float(reference.mean())
        out["data_speed_std"] = float(reference.std())
    return out


def _speeds(positions: torch.Tensor, alive: torch.Tensor, dt: float, mpp: float) -> np.ndarray:
    """``positions`` ``[T, N, 2]`` px, ``alive`` ``[T, N]`` -> speeds m/s of alive steps."""
    step = torch.linalg.vector_norm(positions[1:] - positions[:-1], dim=-1)
    ok = alive[1:] & alive[:-1]
    return (step[ok].double() * mpp / dt).numpy()


def _closest(positions: torch.Tensor, alive: torch.Tensor) -> tuple[float, float]:
    """(smallest distance between any two alive agents, mean over agents of their closest
    approach), px, over frames ``[T, N, 2]``."""
    p = positions.to(torch.float64)
    n = p.shape[1]
    if n < 2:
        return math.inf, math.inf
    d = torch.cdist(p, p)
    valid = alive[:, :, None] & alive[:, None, :] & ~torch.eye(n, dtype=torch.bool)
    d = torch.where(valid, d, math.inf).amin(0).amin(-1)  # [N] closest approach of each agent
    finite = torch.isfinite(d)
    if not bool(finite.any()):
        return math.inf, math.inf
    return float(d[finite].min()), float(d[finite].mean())


# -- modes ---------------------------------------------------------------------------------
def closed_loop_metrics(
    scene_name: str,
    n_agents: int,
    policy: str,
    seed: int,
    duration_s: float,
    data_root: str | None,
) -> dict:
    """Mode ``closed`` (module docstring)."""
    from nsp_env.experiments.rollout import run_rollout

    protocol = DensityProtocol(duration_s=duration_s)
    sim = _density_simulator(scene_name, n_agents, policy, protocol, data_root)
    mpp, dt = sim.metres_per_pixel, sim.config.dt
    steps = int(round(duration_s / dt))
    rollout = run_rollout(sim, steps, seed=seed)
    pos, alive = rollout.positions[:, 0], rollout.alive[:, 0]
    arrived = rollout.arrived_step[0]
    # An agent that arrives at step k leaves; its frame k is its arrival point.
    present = alive.clone()
    for i in (arrived >= 0).nonzero(as_tuple=True)[0].tolist():
        present[int(arrived[i]), i] = True
    smallest, closest = _closest(pos, present)
    intervals = []  # the density experiment's intervals, scored on the recorded frames
    for start_s in protocol.intervals_s:
        s = int(round(start_s / dt)) + protocol.interval_frames - protocol.scored_frames
        # The rollout stops once everyone has left; the missing frames hold nobody.
        frames = slice(min(s, pos.shape[0]), min(s + protocol.scored_frames, pos.shape[0]))
        m = int(window_collision_pairs(pos[frames], present[frames], 2 * sim.radius_px).sum())
        scored = int(present[frames].any(0).sum())
        intervals.append(100.0 * float(collision_rate(m, scored)))
    ratios = []
    for i in (arrived >= 0).nonzero(as_tuple=True)[0].tolist():
        k = int(arrived[i])
        path = torch.linalg.vector_norm(pos[1 : k + 1, i] - pos[:k, i], dim=-1).sum()
        line = torch.linalg.vector_norm(pos[k, i] - pos[0, i])
        if float(line) > 0:
            ratios.append(float(path / line))
    out = {
        "collision_rate_percent": float(np.mean(intervals)) if intervals else None,
        "interval_rates_percent": intervals,
        "run_collision_rate_percent": 100.0 * float(rollout.episode_collision_rate()[0]),
        "colliding_pairs": int(rollout.pair_counts[0]),
        "min_distance_m": smallest * mpp,
        "mean_closest_m": closest * mpp,
        "goal_success": float(rollout.goal_success()[0]),
        "time_to_goal_s": float(rollout.time_to_goal()[0]),
        "path_ratio": float(np.mean(ratios)) if ratios else None,
        "stuck_events": int(sim.stuck_total.sum()),
    }
    out.update(speed_summary(_speeds(pos, present, dt, mpp), dataset_speeds(scene_name, data_root)))
    return out


def open_loop_metrics(
    scene_name: str, n_agents: int, predictor: str, seed: int, crowd: str, data_root: str | None
) -> dict:
    """Mode ``open``: the density experiment's open-loop scoring and the predicted speeds."""
    protocol = DensityProtocol()
    args = (scene_name, n_agents, predictor, seed, protocol, data_root, crowd)
    futures = open_loop_futures(*args)
    cell = run_open_loop_cell(*args, futures=futures)
    run, intervals = futures
    speeds, smallest, closest = [], [], []
    mpp = run["scene"].metres_per_pixel
    for history, future in intervals:
        if future.shape[0] == 0:
            continue
        track = torch.cat([history[:, -1:], future], 1).transpose(0, 1)  # [13, M, 2]
        ones = torch.ones(track.shape[:2], dtype=torch.bool)
        speeds.append(_speeds(track, ones, run["dt"], mpp))
        a, b = _closest(track[1:], ones[1:])
        smallest.append(a)
        closest.append(b)
    out = {
        "collision_rate_percent": cell["avg_percent"],
        "interval_rates_percent": cell["rates_percent"],
        "colliding_pairs": sum(cell["colliding_pairs"]),
        "min_distance_m": min(smallest) * mpp if smallest else None,
        "mean_closest_m": float(np.mean(closest)) * mpp if closest else None,
    }
    all_speeds = np.concatenate(speeds) if speeds else np.zeros(0)
    out.update(speed_summary(all_speeds, dataset_speeds(scene_name, data_root)))
    return out


def data_metrics(
    scene_name: str,
    policy: str,
    seed: int,
    mode: str,
    data_root: str | None,
    max_windows: int | None = 200,
):
    """Modes ``data-closed`` / ``data-open``: ADE / FDE on the dataset windows of the scene (the
    first ``max_windows`` of them, in dataset order)."""
    from nsp_env.env.config import CrowdConfig
    from nsp_env.env.simulator import CrowdSimulator
    from nsp_env.scenes import load_scene
    from policies import MixedPolicy, ReplayPolicy, reset_from_histories

    batch = dataset_windows(scene_name, data_root)
    if batch is None:
        return {"ade_px": None, "fde_px": None, "note": "no dataset windows for this scene"}
    scene = load_scene(scene_name, root=data_root)
    mpp = scene.metres_per_pixel
    pos = batch.positions  # [A, 20, 2] px
    obs, horizon = 8, 12
    windows: dict[int, list[int]] = {}
    for row, w in enumerate(batch.window_id.tolist()):
        if w in windows or max_windows is None or len(windows) < max_windows:
            windows.setdefault(w, []).append(row)
    if max_windows is not None:
        keep = torch.tensor([r for rows in windows.values() for r in rows])
        index = {old: new for new, old in enumerate(keep.tolist())}
        windows = {w: [index[r] for r in rows] for w, rows in windows.items()}
        pos = pos[keep]
    errors, finals, speeds = [], [], []
    generator = torch.Generator().manual_seed(int(seed))
    if mode == "data-open":
        pp = predictor_policy(policy)
        future = open_loop_predict(
            pp,
            pos[:, :obs],
            scene,
            batch.dt,
            generator,
            pos[:, -1],
            torch.full((pos.shape[0],), horizon * batch.dt),
        )[:, :horizon]
        truth = pos[:, obs : obs + horizon]
        dist = torch.linalg.vector_norm(future - truth, dim=-1)
        errors.append(dist.mean(1))
        finals.append(dist[:, -1])
        track = torch.cat([pos[:, obs - 1 : obs], future], 1).transpose(0, 1)
        speeds.append(_speeds(track, torch.ones(track.shape[:2], dtype=torch.bool), batch.dt, mpp))
    else:
        by_size: dict[int, list[list[int]]] = {}
        for rows in windows.values():
            by_size.setdefault(len(rows), []).append(rows)
        for size, groups in sorted(by_size.items()):
            # Every window of `size` agents gives `size` environments; env (w, b): agent b is
            # the policy's, the others are replayed.
            rows = torch.tensor(groups)  # [W, A]
            w = rows.shape[0]
            tracks = pos[rows]  # [W, A, 20, 2]
            env_tracks = tracks[:, None].expand(w, size, size, *tracks.shape[2:]).clone()
            me = torch.eye(size, dtype=torch.bool).expand(w, size, size)
            env_tracks = env_tracks.reshape(w * size, size, *tracks.shape[2:])
            me = me.reshape(w * size, size)
            replay_tracks = torch.where(me[..., None, None], float("nan"), env_tracks)
            # Nobody leaves: an agent at its goal (standing pedestrians) gets it back at once.
            # Goals are the windows' true endpoints 4.8 s ahead: the paper's straight-line
            # goals, taken as given, no replanning (ADE / FDE as published).
            config = CrowdConfig(
                n_agents=size,
                max_steps=10**6,
                walls="none",
                on_goal="respawn",
                routes=RouteConfig(mode="straight"),
                stuck=StuckConfig(replan="none"),
            )
            driver = build_driver(policy, scene, config)
            replay = ReplayPolicy(replay_tracks, start_frame=obs - 1)
            mixed = MixedPolicy([(~me, replay)], default=as_policy(driver))
            sim = CrowdSimulator(
                scene,
                config,
                n_envs=w * size,
                force_config=driver.force_config,
                background_policy=mixed,
            )
            reset_from_histories(
                sim,
                env_tracks[:, :, :obs],
                goals_px=env_tracks[:, :, -1],
                time_left=horizon * batch.dt,
                seed=seed,
            )
            goals = sim.state.goal.clone()
            mine = [sim.state.position[me].clone()]
            for k in range(horizon):
                sim.step()
                left = torch.full_like(sim.state.time_left, (horizon - k - 1) * batch.dt)
                sim.state = sim.state.replace(goal=goals, time_left=left)
                mine.append(sim.state.position[me].clone())
            track = torch.stack(mine)  # [13, W * A, 2]; rows in (window, agent) order
            truth = env_tracks[me][:, obs - 1 :].transpose(0, 1)
            dist = torch.linalg.vector_norm(track[1:] - truth[1:], dim=-1)
            errors.append(dist.mean(0))
            finals.append(dist[-1])
            ones = torch.ones(track.shape[:2], dtype=torch.bool)
            speeds.append(_speeds(track, ones, batch.dt, mpp))
    ade = torch.cat(errors).double()
    fde = torch.cat(finals).double()
    out = {
        "dataset_agents": int(ade.numel()),
        "dataset_windows": len(windows),
        "ade_px": float(ade.mean()),
        "fde_px": float(fde.mean()),
        "ade_m": float(ade.mean()) * mpp,
        "fde_m": float(fde.mean()) * mpp,
    }
    out.update(speed_summary(np.concatenate(speeds), dataset_speeds(scene_name, data_root)))
    return out


# -- cells -----------------------------------------------------------------------------------
def benchmark_cell(config: dict) -> dict:
    """Sweep entry point: one (scene, N, seed, policy, mode) cell -> its metrics."""
    started = time.perf_counter()
    scene, n, seed = config["scene"], int(config["agents"]), int(config["seed"])
    policy, mode = config["policy"], config["mode"]
    root = config.get("data_root")
    if mode == "closed":
        metrics = closed_loop_metrics(scene, n, policy, seed, config.get("duration_s", 30.0), root)
    elif mode == "open":
        metrics = open_loop_metrics(scene, n, policy, seed, config.get("crowd", "nsp"), root)
    elif mode in ("data-closed", "data-open"):
        metrics = data_metrics(scene, policy, seed, mode, root, config.get("max_windows", 200))
    else:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    return {
        "scene": scene,
        "agents": n,
        "seed": seed,
        "policy": policy,
        "mode": mode,
        **metrics,
        "wall_s": round(time.perf_counter() - started, 3),
    }


def benchmark_cells(
    scenes: dict[str, list[int]],
    policies: list[str],
    seeds: list[int],
    modes: list[str] = MODES,
    duration_s: float = 30.0,
    crowd: str = "nsp",
    data_root: str | None = None,
    max_windows: int | None = 200,
) -> list[dict]:
    """The grid: every scene x N x policy x applicable mode x seed (open modes for predictors
    only; the data modes once per scene and policy, not per N)."""
    cells = []
    for scene, ns in scenes.items():
        for policy in policies:
            for mode in modes:
                if mode.endswith("open") and not is_predictor(policy):
                    continue
                for n in ns[:1] if mode.startswith("data") else ns:
                    for seed in seeds[:1] if mode.startswith("data") else seeds:
                        cell = {
                            "kind": "benchmark",
                            "scene": scene,
                            "agents": int(n),
                            "seed": int(seed),
                            "policy": policy,
                            "mode": mode,
                        }
                        if mode == "closed":
                            cell["duration_s"] = float(duration_s)
                        if mode == "open":
                            cell["crowd"] = crowd
                        if mode.startswith("data"):
                            cell["max_windows"] = max_windows
                        if data_root is not None:
                            cell["data_root"] = str(data_root)
                        cells.append(cell)
    return cells


#: (column, key, format) of the summary table / CSV.
COLUMNS = (
    ("R_col intervals %", "collision_rate_percent", "{:.2f}"),
    ("R_col run %", "run_collision_rate_percent", "{:.2f}"),
    ("min dist m", "min_distance_m", "{:.3f}"),
    ("mean closest m", "mean_closest_m", "{:.3f}"),
    ("success %", "goal_success", "{:.1%}"),
    ("time to goal s", "time_to_goal_s", "{:.1f}"),
    ("path / line", "path_ratio", "{:.3f}"),
    ("stuck", "stuck_events", "{:.1f}"),
    ("speed mean m/s", "speed_mean", "{:.2f}"),
    ("speed std", "speed_std", "{:.2f}"),
    ("speed p10/p50/p90", None, None),
    ("W1 to data m/s", "speed_w1", "{:.3f}"),
    ("ADE px (m)", None, None),
    ("FDE px (m)", None, None),
)
NUMERIC = (
    "collision_rate_percent",
    "run_collision_rate_percent",
    "min_distance_m",
    "mean_closest_m",
    "goal_success",
    "time_to_goal_s",
    "path_ratio",
    "stuck_events",
    "speed_mean",
    "speed_std",
    "speed_p10",
    "speed_p50",
    "speed_p90",
    "speed_w1",
    "data_speed_mean",
    "ade_px",
    "fde_px",
    "ade_m",
    "fde_m",
    "wall_s",
)


def _mean(values: list) -> float | None:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(vals)) if vals else None


def summarise_benchmark(results: list[dict]) -> list[dict]:
    """Means over seeds per (scene, N, policy, mode), with the seed std of R_col."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["scene"], r["agents"], r["policy"], r["mode"]), []).append(r)
    rows = []
    for (scene, n, policy, mode), rs in groups.items():
        row = {"scene": scene, "agents": n, "policy": policy, "mode": mode, "seeds": len(rs)}
        for key in NUMERIC:
            row[key] = _mean([r.get(key) for r in rs])
        rates = [
            r["collision_rate_percent"] for r in rs if r.get("collision_rate_percent") is not None
        ]
        row["collision_rate_std"] = float(np.std(rates)) if rates else None
        if rs[0].get("dataset_agents") is not None:
            row["agents"] = rs[0]["dataset_agents"]
        rows.append(row)
    return rows


def _fmt(value, spec: str) -> str:
    return "-" if value is None else spec.format(value)


def format_benchmark_table(rows: list[dict]) -> str:
    """Markdown table of `summarise_benchmark` rows (``-``: not applicable / no data)."""
    head = "| scene | N | policy | mode | " + " | ".join(c for c, _, _ in COLUMNS) + " |"
    lines = [head, "|" + " --- |" * (4 + len(COLUMNS))]
    for r in rows:
        cells = []
        for name, key, spec in COLUMNS:
            if key == "collision_rate_percent" and r.get(key) is not None and r["seeds"] > 1:
                cells.append(f"{r[key]:.2f} +- {r['collision_rate_std']:.2f}")
            elif key is not None:
                cells.append(_fmt(r.get(key), spec))
            elif name.startswith("speed p"):
                p = [r.get(k) for k in ("speed_p10", "speed_p50", "speed_p90")]
                cells.append("-" if None in p else "/".join(f"{v:.2f}" for v in p))
            else:
                stem = name[:3].lower()
                px, m = r.get(f"{stem}_px"), r.get(f"{stem}_m")
                cells.append("-" if px is None else f"{px:.1f} ({m:.2f})")
        n = f"{r['agents']} (data)" if r["mode"].startswith("data") else str(r["agents"])
        lines.append(
            f"| {r['scene']} | {n} | {r['policy']} | {r['mode']} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def benchmark_csv(rows: list[dict]) -> str:
    """CSV text of `summarise_benchmark` rows (empty cells: not applicable / no data)."""
    keys = ["scene", "agents", "policy", "mode", "seeds", *NUMERIC, "collision_rate_std"]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r.get(k) is None else r.get(k) for k in keys})
    return buf.getvalue()
