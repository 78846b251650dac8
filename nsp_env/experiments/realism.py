"""Realism against the data: a real crowd replayed closed loop, compared with what happened.

From the annotated tracks of a video (`nsp_env.datasets.snapshot.scene_table`), the busiest
window of ``steps`` x 0.4 s is taken; every real pedestrian seen in it enters the simulation where
and when it was first seen in the window (those already there start with their observed last
8 frames), heads for its last observed position (its goal) with the time the real one took to
get there, and leaves on arrival. One simulator holds all agents of a snapshot (the scenes of
different videos differ, so snapshots are separate simulators). The simulated frames and the
real ones are scored by the same functions:

* speed: per agent and step, |p(t + dt) - p(t)| / dt, m/s; Wasserstein-1 to the data's, m/s.
* nearest neighbour: per agent and frame, the distance to the nearest other agent present, m;
  W1 to the data's, m.
* collision rate per 4.8 s window (12 frames, as the density experiment scores): colliding pairs
  M over N (N - 1) / 2, N = agents present in the window, pooled over windows and snapshots, %,
  with discs of the scene's agent radius r (d < 2r, the density experiment's radius) and of r/2.
* terrain occupancy: share of agent-frames on walkway / road / lawn / other (obstacle labels,
  e.g. tree canopies people walk under) from the scene's segmentation, %; the distance is the
  largest difference over the four, percentage points.
* path length over geodesic length: per agent with at least `MIN_GEODESIC_M` between its first
  and last position in the window, the length walked over the obstacle-aware shortest path
  (`nsp_env.routes`, every free cell costing 1) between them; W1 to the data's.
* stuck share: agents stuck at some frame (`StuckConfig`: moved under 0.5 m over 10 s while
  present), over the agents present for at least the 10 s, %.

Choices: pedestrians only (SDD's bikers, skaters and cars are not simulated); a real pedestrian
whose whole track moves it less than `STATIC_M` (people standing all along) is left out of both
the data and the simulation, since its goal would be where it stands and it would leave at once;
track gaps are interpolated linearly; stuck pedestrians are counted, never replanned.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
import warnings

import numpy as np
import torch
from scipy.stats import wasserstein_distance

from nsp_env.datasets.windows import PEDESTRIAN
from nsp_env.env.config import CrowdConfig
from nsp_env.env.simulator import CrowdSimulator
from nsp_env.metrics import window_collision_pairs
from nsp_env.routes.config import RouteConfig, StuckConfig
from nsp_env.scenes import Scene, load_scene
from nsp_env.scenes.scene import Terrain

#: SDD test videos (TrajNet / NSP test split) annotated for at least 20 s; hyang_8, nexus_5 and
#: quad_0..3 are clips of 17-19 s and are left out.
SDD_TEST_VIDEOS = (
    "coupa_0",
    "coupa_1",
    "gates_2",
    "hyang_0",
    "hyang_1",
    "hyang_3",
    "little_0",
    "little_1",
    "little_2",
    "little_3",
    "nexus_6",
)
#: The project's SDD validation videos (`nsp_env.datasets.splits.SDD_VAL_VIDEOS`), for choosing
#: route costs against the real tracks without looking at the test videos.
SDD_TUNING_VIDEOS = ("bookstore_3", "deathCircle_3", "gates_3", "hyang_6", "nexus_8")
#: TrajNet segments are linked into one track when the next one starts one step later within
#: this distance of where the first one would have gone at its last velocity, m.
LINK_M = 1.0
ETH_UCY_SCENES = ("eth", "hotel", "students001", "students003", "zara1", "zara2")
DEFAULT_SCENES = tuple(f"sdd/{v}" for v in SDD_TEST_VIDEOS) + tuple(
    f"eth_ucy/{s}" for s in ETH_UCY_SCENES
)
#: Model names: a crowd model or policy of `nsp_env.experiments.drivers`, "+routes" for geodesic
#: sub-goals; "replay" follows the real tracks (a sanity check that scores about 0).
DEFAULT_MODELS = ("nsp+routes", "nsp", "sf25", "orca", "cv")
TERRAINS = ("walkway", "road", "lawn", "other")
#: The walkable ones (the first three of `TERRAINS`).
WALKABLE = TERRAINS[:3]
#: Pedestrians whose whole track moves them less than this are left out, m.
STATIC_M = 1.0
#: Agents whose first and last positions are closer (geodesic) than this have no path ratio, m.
MIN_GEODESIC_M = 2.0
#: Frames per collision window (4.8 s at 0.4 s, the density experiment's scored frames).
WINDOW_FRAMES = 12


@dataclasses.dataclass(frozen=True)
class RealCrowd:
    """The real crowd of one window of a video, in the scene's pixels.

    Attributes:
        scene_name: e.g. ``"sdd/little_0"``.
        start_time: the window's first step in the video (0.4 s units).
        positions: ``[F, N, 2]`` px, frames 0..steps of the window; NaN where absent.
        present: ``[F, N]`` bool.
        entry: ``[N]`` frame of the window each pedestrian is first seen.
        goal: ``[N, 2]`` px, each pedestrian's last observed position (in the whole video).
        time_left: ``[N]`` s from its entry to that last observation.
        history: ``[N, 8, 2]`` px, the 8 frames ending at its entry (observed where the track
            has them, else extended back at its first velocity).
    """

    scene_name: str
    start_time: int
    positions: np.ndarray
    present: np.ndarray
    entry: np.ndarray
    goal: np.ndarray
    time_left: np.ndarray
    history: np.ndarray

    @property
    def n_agents(self) -> int:
        return int(self.entry.shape[0])

    @property
    def steps(self) -> int:
        return int(self.positions.shape[0]) - 1


def link_segments(table, max_jump_px: float):
    """An `AgentTable` of TrajNet segments (20 frames each, `nsp_env.datasets.trajnet`) with
    each pedestrian's consecutive segments joined into one track: a segment is continued by the
    one that starts the next step nearest to its extrapolated position, within
    ``max_jump_px`` (greedy, nearest pairs first)."""
    ids, first = np.unique(table.track, return_index=True)
    last = np.r_[first[1:], len(table.track)] - 1
    t_first, t_last = table.time[first], table.time[last]
    p_first = table.xy[first]
    previous = np.maximum(last - 1, first)
    predicted = 2 * table.xy[last] - table.xy[previous]
    pairs = []
    for a in range(len(ids)):
        for b in np.flatnonzero(t_first == t_last[a] + 1):
            d = float(np.linalg.norm(p_first[b] - predicted[a]))
            if d <= max_jump_px:
                pairs.append((d, a, b))
    successor = np.full(len(ids), -1)
    taken = np.zeros(len(ids), dtype=bool)
    for _, a, b in sorted(pairs):
        if successor[a] < 0 and not taken[b]:
            successor[a], taken[b] = b, True
    root = np.arange(len(ids))
    for a in np.flatnonzero(~taken):  # walk each chain from its head
        b = successor[a]
        while b >= 0:
            root[b] = a
            b = successor[b]
    segment = np.searchsorted(ids, table.track)
    return dataclasses.replace(table, track=ids[root][segment])


def sdd_table(video: str, data_root: str | None = None):
    """Whole pedestrian tracks of an SDD video: its raw annotations when shipped, else its
    TrajNet segments linked (`link_segments`)."""
    from nsp_env.datasets.sdd_raw import load_raw_table, raw_dir
    from nsp_env.datasets.trajnet import load_trajnet_table

    if (raw_dir(data_root) / f"{video}.txt").is_file():
        return load_raw_table(video, data_root)
    scene = _scene(f"sdd/{video}", data_root)
    table = load_trajnet_table(video, data_root)
    linked = link_segments(table, LINK_M / scene.metres_per_pixel)
    order = np.lexsort((linked.time, linked.track))
    return dataclasses.replace(
        linked,
        time=linked.time[order],
        frame=linked.frame[order],
        track=linked.track[order],
        xy=linked.xy[order],
        label=linked.label[order],
    )


def _tracks(table, scene: Scene) -> list[tuple[int, np.ndarray]]:
    """``[(first time, [T, 2] px)]`` of each moving pedestrian, gaps interpolated, on the map."""
    keep = table.label == PEDESTRIAN
    time_, track, xy = table.time[keep], table.track[keep], table.xy[keep]
    out = []
    bounds = np.array([scene.width, scene.height], dtype=np.float64) - 1e-3
    mpp = scene.metres_per_pixel
    for tid in np.unique(track):
        rows = track == tid
        t, p = time_[rows], xy[rows]
        if len(t) < 2:
            continue
        full = np.arange(t[0], t[-1] + 1)
        p = np.stack([np.interp(full, t, p[:, 0]), np.interp(full, t, p[:, 1])], -1)
        if np.linalg.norm(p[-1] - p[0]) * mpp < STATIC_M:
            continue
        out.append((int(t[0]), np.clip(p, 0.0, bounds)))
    return out


def real_crowd(
    scene_name: str, steps: int = 50, data_root: str | None = None, dt: float = 0.4
) -> RealCrowd:
    """The real crowd of the busiest ``steps``-step window of ``scene_name``'s video (the most
    pedestrian-frames; the earliest of equals)."""
    from nsp_env.datasets.snapshot import scene_table

    scene = _scene(scene_name, data_root)
    dataset, _, name = scene_name.partition("/")
    table = sdd_table(name, data_root) if dataset == "sdd" else scene_table(scene_name, data_root)
    tracks = _tracks(table, scene)
    if not tracks:
        raise ValueError(f"{scene_name}: no moving pedestrian in the annotations")
    first = min(t0 for t0, _ in tracks)
    last = max(t0 + len(p) - 1 for t0, p in tracks)
    if last - first < steps:
        raise ValueError(
            f"{scene_name}: the annotations span {last - first} steps, fewer than the {steps} "
            "asked for; pass fewer steps"
        )
    count = np.zeros(last - first + 1)
    for t0, p in tracks:
        count[t0 - first : t0 - first + len(p)] += 1
    window = np.convolve(count, np.ones(steps + 1), "valid")  # [starts]
    start = first + int(np.argmax(window))
    chosen = [(t0, p) for t0, p in tracks if t0 <= start + steps and t0 + len(p) - 1 >= start]
    n, frames = len(chosen), steps + 1
    positions = np.full((frames, n, 2), np.nan)
    entry = np.zeros(n, dtype=np.int64)
    goal = np.zeros((n, 2))
    time_left = np.zeros(n)
    history = np.zeros((n, 8, 2))
    bounds = np.array([scene.width, scene.height], dtype=np.float64) - 1e-3
    for i, (t0, p) in enumerate(chosen):
        lo, hi = max(t0, start), min(t0 + len(p) - 1, start + steps)
        positions[lo - start : hi - start + 1, i] = p[lo - t0 : hi - t0 + 1]
        entry[i] = lo - start
        goal[i] = p[-1]
        time_left[i] = max(dt, (t0 + len(p) - 1 - lo) * dt)
        k = lo - t0  # index of the entry in the track
        seen = p[max(0, k - 7) : k + 1]
        v = p[1] - p[0]  # first step's displacement, to extend the track back in time
        back = seen[0] - np.arange(8 - len(seen), 0, -1)[:, None] * v
        history[i] = np.clip(np.concatenate([back, seen]), 0.0, bounds)
    return RealCrowd(
        scene_name,
        start,
        positions,
        ~np.isnan(positions[..., 0]),
        entry,
        goal,
        time_left,
        history,
    )


@functools.lru_cache(maxsize=16)
def _scene(scene_name: str, data_root: str | None) -> Scene:
    return load_scene(scene_name, root=data_root)


@functools.lru_cache(maxsize=16)
def cached_crowd(scene_name: str, steps: int, data_root: str | None) -> RealCrowd:
    """`real_crowd`, once per process."""
    return real_crowd(scene_name, steps, data_root)


# -- simulation ------------------------------------------------------------------------------
def parse_model(name: str) -> tuple[str, str]:
    """``"nsp+routes"`` -> ``("nsp", "geodesic")``; ``"sf25"`` -> ``("sf25", "straight")``."""
    base, plus, suffix = name.partition("+")
    if plus and suffix != "routes":
        raise ValueError(f"model {name!r}: the only suffix is '+routes' (geodesic sub-goals)")
    return base, "geodesic" if plus else "straight"


def simulate(
    crowd: RealCrowd,
    model: str,
    seed: int = 0,
    data_root: str | None = None,
    routes: RouteConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The real crowd simulated closed loop by ``model``: ``(positions [F, N, 2] px with NaN
    where absent, present [F, N], stuck onsets the simulator counted)``.

    ``routes``: the route settings of "+routes" models (default `RouteConfig` costs).
    """
    from nsp_env.experiments.drivers import build_driver, check_policy_name

    base, mode = parse_model(model)
    scene = _scene(crowd.scene_name, data_root)
    route_config = dataclasses.replace(routes or RouteConfig(), mode=mode)
    config = CrowdConfig(
        n_agents=crowd.n_agents,
        max_steps=10**6,
        walls="solid",
        routes=route_config,
        stuck=StuckConfig(replan="none"),
    )
    if base == "replay":
        from policies.replay import ReplayPolicy

        # A check of the pipeline, not a model: nothing may push the agents off the tracks
        # (real ones cross obstacle pixels, e.g. under tree canopies), and an agent arrives
        # exactly at its last real point.
        config = dataclasses.replace(config, walls="none", goal_radius_m=1e-3)
        sim = CrowdSimulator(scene, config, background_policy=ReplayPolicy(_replay_tracks(crowd)))
    else:
        check_policy_name(base)
        sim = CrowdSimulator(scene, config, **build_driver(base, scene, config).simulator_kwargs())
    entry = torch.from_numpy(crowd.entry)
    history = torch.from_numpy(crowd.history).to(torch.float32)
    with warnings.catch_warnings():
        # Goals on the border or on obstacle pixels are moved to reachable ground: expected.
        warnings.simplefilter("ignore")
        state = sim.reset(
            seed=seed, histories_px=history, goals_px=torch.from_numpy(crowd.goal).float()
        )
    left = torch.from_numpy(crowd.time_left).to(state.time_left)[None]
    sim.state = state.replace(time_left=left, alive=(entry == 0)[None].clone())
    start_velocity = (history[:, -1] - history[:, -2]) / config.dt
    frames = crowd.steps + 1
    positions = np.full((frames, crowd.n_agents, 2), np.nan)
    present = np.zeros((frames, crowd.n_agents), dtype=bool)
    positions[0] = sim.state.position[0].numpy()
    present[0] = sim.state.alive[0].numpy()
    for f in range(1, frames):
        outcome = sim.step()
        here = (sim.state.alive | outcome.arrived)[0]
        entering = entry == f
        if bool(entering.any()):
            sim.enter(entering[None], history[None, :, -1], start_velocity[None], left.clone())
            here = here | entering
        present[f] = here.numpy()
        positions[f] = sim.state.position[0].numpy()
    positions[~present] = np.nan
    return positions, present, int(sim.stuck_total.sum())


def _replay_tracks(crowd: RealCrowd) -> np.ndarray:
    """``[N, F, 2]``: each pedestrian's track from its entry frame, held at its last point."""
    f, n = crowd.positions.shape[:2]
    tracks = np.zeros((n, f, 2))
    for i in range(n):
        seen = crowd.positions[crowd.entry[i] :, i]
        seen = seen[~np.isnan(seen[:, 0])]
        tracks[i, : len(seen)] = seen
        tracks[i, len(seen) :] = seen[-1]
    return tracks


# -- statistics ------------------------------------------------------------------------------
def terrain_categories(scene: Scene) -> np.ndarray:
    """``[256]`` index into `TERRAINS` of each raw label value: a label named "road" is road,
    weak terrain is lawn, other free ground walkway, obstacles (and undeclared values) other."""
    lut = np.full(256, TERRAINS.index("other"), dtype=np.int64)
    for value, spec in scene.label_specs.items():
        if spec.terrain == Terrain.OBSTACLE:
            continue
        if "road" in spec.name.lower():
            lut[value] = TERRAINS.index("road")
        elif spec.terrain == Terrain.WEAK:
            lut[value] = TERRAINS.index("lawn")
        else:
            lut[value] = TERRAINS.index("walkway")
    return lut


def terrain_counts(scene: Scene, positions: np.ndarray, present: np.ndarray) -> np.ndarray:
    """``[4]`` agent-frames on each of `TERRAINS` (the label at ``floor(y), floor(x)``)."""
    p = positions[present]
    col = np.clip(np.floor(p[:, 0]).astype(np.int64), 0, scene.width - 1)
    row = np.clip(np.floor(p[:, 1]).astype(np.int64), 0, scene.height - 1)
    category = terrain_categories(scene)[scene.labels[row, col]]
    return np.bincount(category, minlength=len(TERRAINS)).astype(np.int64)


def speeds_mps(positions: np.ndarray, present: np.ndarray, mpp: float, dt: float) -> np.ndarray:
    """Per agent and step present at both ends, m/s."""
    both = present[1:] & present[:-1]
    step = np.linalg.norm(positions[1:] - positions[:-1], axis=-1)
    return step[both] * mpp / dt


def nearest_neighbour_m(positions: np.ndarray, present: np.ndarray, mpp: float) -> np.ndarray:
    """Per agent and frame with another agent present, the distance to the nearest one, m."""
    p = np.where(present[..., None], positions, 0.0)
    d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1)
    pair = present[:, :, None] & present[:, None, :] & ~np.eye(present.shape[1], dtype=bool)
    d = np.where(pair, d, np.inf).min(-1)
    return d[np.isfinite(d)] * mpp


def collision_windows(
    positions: np.ndarray, present: np.ndarray, threshold_px: float
) -> list[tuple[int, int]]:
    """``[(colliding pairs M, agents N)]`` of each full window of `WINDOW_FRAMES` frames after
    frame 0 (d < threshold at some frame of the window)."""
    out = []
    p = torch.from_numpy(np.where(present[..., None], positions, 0.0))
    alive = torch.from_numpy(present)
    for lo in range(1, positions.shape[0] - WINDOW_FRAMES + 1, WINDOW_FRAMES):
        hi = lo + WINDOW_FRAMES
        m = int(window_collision_pairs(p[lo:hi], alive[lo:hi], threshold_px).sum())
        out.append((m, int(alive[lo:hi].any(0).sum())))
    return out


def stuck_flags(
    positions: np.ndarray, present: np.ndarray, mpp: float, dt: float, stuck: StuckConfig
) -> tuple[int, int]:
    """``(stuck agents, eligible agents)``: agents present over a whole ``window_s`` that moved
    under ``min_displacement_m`` over it at some frame; eligible: present that long."""
    lag = max(1, round(stuck.window_s / dt))
    if positions.shape[0] <= lag:
        return 0, 0
    both = present[lag:] & present[:-lag]
    moved = np.linalg.norm(positions[lag:] - positions[:-lag], axis=-1) * mpp
    flagged = (both & (moved < stuck.min_displacement_m)).any(0)
    return int(flagged.sum()), int(both.any(0).sum())


@functools.lru_cache(maxsize=16)
def _geodesic_fields(scene_name: str, steps: int, data_root: str | None) -> tuple:
    """The length grid of a crowd's scene and a distance field from each agent's entry."""
    from nsp_env.routes.grid import cached_grid
    from nsp_env.routes.planner import distance_field

    crowd = cached_crowd(scene_name, steps, data_root)
    scene = _scene(scene_name, data_root)
    config = RouteConfig()
    mpp = scene.metres_per_pixel
    cell_px = max(1, round(config.cell_m / mpp))
    grid = cached_grid(
        scene, float(scene.agent_radius_px), cell_px, 1.0, float(config.goal_margin_m / mpp)
    )
    starts = crowd.positions[crowd.entry, np.arange(crowd.n_agents)]
    cells = grid.nearest[_cells(grid, starts)]
    fields = np.stack([distance_field(grid, int(c))[0] for c in cells])
    return grid, fields


def _cells(grid, points: np.ndarray) -> np.ndarray:
    rows, cols = grid.shape
    c = np.clip((points[:, 0] // grid.cell_px).astype(np.int64), 0, cols - 1)
    r = np.clip((points[:, 1] // grid.cell_px).astype(np.int64), 0, rows - 1)
    return r * cols + c


def path_ratios(
    crowd: RealCrowd, positions: np.ndarray, present: np.ndarray, data_root: str | None
) -> np.ndarray:
    """Per agent, length walked over the geodesic between its entry and its last position
    (agents whose geodesic is under `MIN_GEODESIC_M` are left out)."""
    grid, fields = _geodesic_fields(crowd.scene_name, crowd.steps, data_root)
    mpp = _scene(crowd.scene_name, data_root).metres_per_pixel
    step = np.linalg.norm(positions[1:] - positions[:-1], axis=-1)
    walked = np.where(present[1:] & present[:-1], step, 0.0).sum(0)
    last = present.shape[0] - 1 - np.argmax(present[::-1], axis=0)
    end = positions[last, np.arange(present.shape[1])]
    geodesic = fields[np.arange(len(end)), grid.nearest[_cells(grid, end)]]
    ok = present.any(0) & np.isfinite(geodesic) & (geodesic * mpp >= MIN_GEODESIC_M)
    return walked[ok] / geodesic[ok]


def crowd_statistics(
    crowd: RealCrowd,
    positions: np.ndarray,
    present: np.ndarray,
    data_root: str | None = None,
    dt: float = 0.4,
) -> dict:
    """The raw samples and counts of every statistic of one crowd's frames (real or simulated)."""
    scene = _scene(crowd.scene_name, data_root)
    mpp, r = scene.metres_per_pixel, float(scene.agent_radius_px)
    stuck, eligible = stuck_flags(positions, present, mpp, dt, StuckConfig())
    return {
        "speed_mps": speeds_mps(positions, present, mpp, dt).tolist(),
        "nn_m": nearest_neighbour_m(positions, present, mpp).tolist(),
        "collisions_r": collision_windows(positions, present, 2 * r),
        "collisions_half_r": collision_windows(positions, present, r),
        "terrain": terrain_counts(scene, positions, present).tolist(),
        "path_ratio": path_ratios(crowd, positions, present, data_root).tolist(),
        "stuck": [stuck, eligible],
    }


# -- cells -----------------------------------------------------------------------------------
def realism_cell(config: dict) -> dict:
    """One (scene, model, seed) cell: the statistics' samples (model "data": the real tracks)."""
    started = time.perf_counter()
    data_root = config.get("data_root")
    crowd = cached_crowd(config["scene"], int(config["steps"]), data_root)
    routes = RouteConfig(
        weak_cost=float(config.get("weak_cost", RouteConfig.weak_cost)),
        label_costs=tuple((int(k), float(v)) for k, v in config.get("label_costs", [])),
    )
    if config["model"] == "data":
        positions, present, onsets = crowd.positions, crowd.present, 0
    else:
        positions, present, onsets = simulate(
            crowd, config["model"], int(config["seed"]), data_root, routes
        )
    return {
        "scene": config["scene"],
        "model": config["model"],
        "seed": int(config["seed"]),
        "agents": crowd.n_agents,
        "start_time": crowd.start_time,
        "stuck_onsets": onsets,
        **crowd_statistics(crowd, positions, present, data_root),
        "wall_s": round(time.perf_counter() - started, 3),
    }


def realism_cells(
    scenes: list[str],
    models: list[str],
    seeds: list[int],
    steps: int = 50,
    data_root: str | None = None,
    weak_cost: float | None = None,
    label_costs: tuple[tuple[int, float], ...] = (),
) -> list[dict]:
    """Cell configs: the data and every model x seed on every scene."""
    cells = []
    for scene in scenes:
        for model in ["data", *models]:
            for seed in [0] if model == "data" else seeds:
                cell = {
                    "kind": "realism",
                    "scene": scene,
                    "model": model,
                    "seed": int(seed),
                    "steps": int(steps),
                }
                if model != "data":  # the data's cell (and its cache key) is the same for all
                    cell["weak_cost"] = (
                        RouteConfig.weak_cost if weak_cost is None else float(weak_cost)
                    )
                    cell["label_costs"] = [list(p) for p in label_costs]
                if data_root is not None:
                    cell["data_root"] = str(data_root)
                cells.append(cell)
    return cells


def run_realism(
    scenes: list[str],
    models: list[str],
    seeds: list[int],
    steps: int = 50,
    data_root: str | None = None,
    weak_cost: float | None = None,
    label_costs: tuple[tuple[int, float], ...] = (),
    progress: bool = True,
    out: str | os.PathLike | None = None,
    workers: int = 1,
) -> list[dict]:
    """Every cell through the grid runner (`nsp_env.experiments.sweep.run_grid`)."""
    from nsp_env.experiments.sweep import run_grid

    cells = realism_cells(scenes, models, seeds, steps, data_root, weak_cost, label_costs)
    return run_grid(
        cells, out=out, workers=workers, progress=progress, desc="realism cells"
    ).results


# -- summary ---------------------------------------------------------------------------------
def group_of(scene: str) -> str:
    """The table group of a scene: its dataset (``sdd``, ``eth_ucy``, or the scene)."""
    return scene.partition("/")[0] if "/" in scene else scene


def _pool(results: list[dict]) -> dict:
    """Samples and counts of several cells pooled."""
    pooled = {
        "speed_mps": [],
        "nn_m": [],
        "path_ratio": [],
        "terrain": np.zeros(len(TERRAINS), dtype=np.int64),
        "collisions_r": [0, 0.0],
        "collisions_half_r": [0, 0.0],
        "stuck": [0, 0],
    }
    for r in results:
        for key in ("speed_mps", "nn_m", "path_ratio"):
            pooled[key] += r[key]
        pooled["terrain"] += np.asarray(r["terrain"], dtype=np.int64)
        for key in ("collisions_r", "collisions_half_r"):
            for m, n in r[key]:
                pooled[key][0] += m
                pooled[key][1] += n * (n - 1) / 2
        pooled["stuck"][0] += r["stuck"][0]
        pooled["stuck"][1] += r["stuck"][1]
    return pooled


def walkable(pooled: dict) -> np.ndarray:
    """Shares of the agent-frames on walkable ground (`WALKABLE`) among those, %."""
    counts = pooled["terrain"][: len(WALKABLE)].astype(np.float64)
    return 100.0 * counts / counts.sum() if counts.sum() else np.full(len(WALKABLE), np.nan)


def _percent(part: float, whole: float) -> float:
    return 100.0 * part / whole if whole else float("nan")


def _w1(a: list[float], b: list[float]) -> float:
    return float(wasserstein_distance(a, b)) if a and b else float("nan")


def summarise(results: list[dict]) -> list[dict]:
    """One row per (group, model): each statistic's value, the data's, and the distance.

    Seeds of a model are pooled with each other; the data has one "seed"."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((group_of(r["scene"]), r["model"]), []).append(r)
    rows = []
    for (group, model), rs in groups.items():
        data = _pool(groups.get((group, "data"), []))
        mine = _pool(rs)
        shares = [_percent(c, mine["terrain"].sum()) for c in mine["terrain"]]
        data_shares = [_percent(c, data["terrain"].sum()) for c in data["terrain"]]
        rate = _percent(*mine["collisions_r"])
        rate_half = _percent(*mine["collisions_half_r"])
        data_rate = _percent(*data["collisions_r"])
        data_rate_half = _percent(*data["collisions_half_r"])
        stuck = _percent(*mine["stuck"])
        data_stuck = _percent(*data["stuck"])
        rows.append(
            {
                "group": group,
                "model": model,
                "scenes": len({r["scene"] for r in rs}),
                "agents": int(sum(r["agents"] for r in rs)),
                "speed_mean_mps": float(np.mean(mine["speed_mps"])),
                "speed_w1_mps": _w1(mine["speed_mps"], data["speed_mps"]),
                "nn_median_m": float(np.median(mine["nn_m"])),
                "nn_w1_m": _w1(mine["nn_m"], data["nn_m"]),
                "collision_percent": rate,
                "collision_gap_pp": abs(rate - data_rate),
                "collision_half_r_percent": rate_half,
                "collision_half_r_gap_pp": abs(rate_half - data_rate_half),
                "terrain_percent": dict(zip(TERRAINS, shares, strict=True)),
                "terrain_gap_pp": float(np.max(np.abs(np.array(shares) - np.array(data_shares)))),
                "walkable_percent": dict(zip(WALKABLE, walkable(mine), strict=True)),
                "walkable_gap_pp": float(np.max(np.abs(walkable(mine) - walkable(data)))),
                "path_ratio_median": float(np.median(mine["path_ratio"]))
                if mine["path_ratio"]
                else float("nan"),
                "path_ratio_w1": _w1(mine["path_ratio"], data["path_ratio"]),
                "stuck_percent": stuck,
                "stuck_gap_pp": abs(stuck - data_stuck),
                "stuck_onsets": int(sum(r.get("stuck_onsets", 0) for r in rs)),
            }
        )
    order = {m: k for k, m in enumerate(["data", "replay", *DEFAULT_MODELS])}
    rows.sort(key=lambda r: (r["group"], order.get(r["model"], len(order)), r["model"]))
    return rows


def _fmt(value: float, digits: int = 2) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def format_table(rows: list[dict]) -> str:
    """Markdown: per group and model, each statistic (value, distance to the data)."""
    header = (
        "| data | model | agents | speed mean m/s | speed W1 m/s | NN median m | NN W1 m "
        "| collisions % (r / r/2) | gap pp (r / r/2) | walkway / road / lawn / other % "
        "| terrain gap pp | walkable gap pp | path ratio median | path ratio W1 | stuck % "
        "| stuck gap pp |"
    )
    lines = [header, "| " + " | ".join(["---"] * (header.count("|") - 1)) + " |"]
    for r in rows:
        terrain = " / ".join(_fmt(r["terrain_percent"][t], 1) for t in TERRAINS)
        lines.append(
            f"| {r['group']} | {r['model']} | {r['agents']} | {_fmt(r['speed_mean_mps'])} "
            f"| {_fmt(r['speed_w1_mps'], 3)} | {_fmt(r['nn_median_m'])} | {_fmt(r['nn_w1_m'], 3)} "
            f"| {_fmt(r['collision_percent'])} / {_fmt(r['collision_half_r_percent'])} "
            f"| {_fmt(r['collision_gap_pp'])} / {_fmt(r['collision_half_r_gap_pp'])} "
            f"| {terrain} | {_fmt(r['terrain_gap_pp'], 1)} | {_fmt(r['walkable_gap_pp'], 1)} "
            f"| {_fmt(r['path_ratio_median'], 3)} "
            f"| {_fmt(r['path_ratio_w1'], 3)} | {_fmt(r['stuck_percent'], 1)} "
            f"| {_fmt(r['stuck_gap_pp'], 1)} |"
        )
    return "\n".join(lines)


CSV_KEYS = (
    "group",
    "model",
    "scenes",
    "agents",
    "speed_mean_mps",
    "speed_w1_mps",
    "nn_median_m",
    "nn_w1_m",
    "collision_percent",
    "collision_gap_pp",
    "collision_half_r_percent",
    "collision_half_r_gap_pp",
    *(f"terrain_{t}_percent" for t in TERRAINS),
    "terrain_gap_pp",
    *(f"walkable_{t}_percent" for t in WALKABLE),
    "walkable_gap_pp",
    "path_ratio_median",
    "path_ratio_w1",
    "stuck_percent",
    "stuck_gap_pp",
    "stuck_onsets",
)


def realism_csv(rows: list[dict]) -> str:
    """CSV text of `summarise` rows (`CSV_KEYS`)."""
    import csv
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_KEYS, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        line = {k: r.get(k) for k in CSV_KEYS}
        for t in TERRAINS:
            line[f"terrain_{t}_percent"] = r["terrain_percent"][t]
        for t in WALKABLE:
            line[f"walkable_{t}_percent"] = r["walkable_percent"][t]
        writer.writerow(line)
    return buf.getvalue()


#: The distances to the data the plot draws, (key, label).
PLOTTED = (
    ("speed_w1_mps", "speed W1, m/s"),
    ("nn_w1_m", "nearest-neighbour W1, m"),
    ("collision_gap_pp", "collision rate gap, pp (r)"),
    ("terrain_gap_pp", "terrain occupancy gap, pp"),
    ("walkable_gap_pp", "walkable-terrain gap, pp"),
    ("path_ratio_w1", "path / geodesic W1"),
    ("stuck_gap_pp", "stuck share gap, pp"),
)


def plot_realism(rows: list[dict], path: str | os.PathLike) -> None:
    """Bars per statistic: each model's distance to the data, one colour per data group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({r["group"] for r in rows})
    models = list(dict.fromkeys(r["model"] for r in rows if r["model"] != "data"))
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.5))
    width = 0.8 / max(1, len(groups))
    for ax in axes.ravel()[len(PLOTTED) :]:
        ax.axis("off")
    for ax, (key, label) in zip(axes.ravel(), PLOTTED, strict=False):
        for g, group in enumerate(groups):
            by_model = {r["model"]: r[key] for r in rows if r["group"] == group}
            values = [by_model.get(m, float("nan")) for m in models]
            x = np.arange(len(models)) + (g - (len(groups) - 1) / 2) * width
            ax.bar(x, values, width, label=group)
        ax.set_xticks(np.arange(len(models)), models, rotation=30, ha="right")
        ax.set_title(label, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("distance to the real tracks (lower is closer)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
