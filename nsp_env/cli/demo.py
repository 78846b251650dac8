"""``nsp-env demo``: simulate a crowd on a scene, write a video, print collision and goal rates."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from nsp_env.cli.arguments import positive_int, seed_value, time_step


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env demo`` and its options."""
    p = sub.add_parser(
        "demo",
        help="simulate a crowd on a scene, write a video, print collision and goal rates",
        description="Simulate N pedestrians under NSP-SFM forces (by default the scene's "
        "shipped NSP checkpoint: learned tau, k_nj and k_env), write a video with force arrows "
        "and print the collision rate and goal success.",
    )
    p.add_argument(
        "--scene",
        default="plaza",
        help="any scene `nsp-env scenes` lists: a built-in (plaza, corridor, crossing), "
        "sdd/<video>, eth_ucy/<scene>, or a scene YAML path (default: plaza)",
    )
    p.add_argument("--agents", type=positive_int, default=100, help="number of pedestrians")
    p.add_argument(
        "--steps",
        type=positive_int,
        default=150,
        help="at most this many steps of 0.4 s (default 150 = 60 s); the run stops earlier, "
        "and says so, once every pedestrian has reached its goal and left",
    )
    p.add_argument("--seed", type=seed_value, default=0, help="random seed")
    p.add_argument(
        "--model",
        default=None,
        help="crowd model: nsp (default: the scene's shipped checkpoint, sdd_crowd on "
        "SDD-scale maps, the held-out fold's on an ETH/UCY map), sf25 or sf50 (hand-tuned "
        "social force: tau 0.5 s, k_nj 25 or 50, k_env 65), or nsp:<checkpoint name or "
        ".safetensors path>",
    )
    p.add_argument(
        "--from-data",
        nargs="?",
        type=time_step,
        const="busiest",
        default=None,
        metavar="STEP",
        help="start from the real crowd of the scene's video (sdd/<video>: raw annotations, "
        "else TrajNet; eth_ucy/<scene>: its Social-GAN test file): every pedestrian observed "
        "over the 8 frames ending at STEP (0.4 s units; default: the busiest step), at its "
        "last position and velocity, NSP warmed up on its frames, its first goal from the "
        "scene's goal sampler (4.8 s ahead), then new goals as in the random crowd; --agents "
        "is then the number of pedestrians found",
    )
    p.add_argument(
        "--routes",
        choices=["geodesic", "straight"],
        default="geodesic",
        help="geodesic (default): NSP goals are sub-goals on routes round obstacles, starts and "
        "goals reachable, stuck pedestrians replanned; straight: the paper's straight-line goals",
    )
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.add_argument("--out", type=Path, default=Path("nsp_env_demo"), help="output folder")
    p.add_argument("--no-video", action="store_true", help="skip rendering the video")
    p.add_argument(
        "--contact-mode",
        choices=["sense", "resolve"],
        default="sense",
        help="pymunk contacts: only detect, or also resolve overlaps",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env demo``; returns the exit code."""
    import dataclasses

    from nsp_env.crowd_models import default_crowd_model, make_crowd_model
    from nsp_env.env import CrowdConfig, CrowdSimulator
    from nsp_env.experiments.record import record_rollout
    from nsp_env.experiments.rollout import run_rollout
    from nsp_env.routes import RouteConfig
    from nsp_env.scenes import load_scene

    scene = load_scene(args.scene, root=args.data)
    reset_options, snapshot = {}, None
    if args.from_data is not None:
        reset_options, snapshot = _dataset_start(args, scene)
        args.agents = len(snapshot["tracks"])
    config = CrowdConfig(
        n_agents=args.agents,
        max_steps=args.steps,
        contact_mode=args.contact_mode,
        # A sampled goal is 4.8 s ahead (the sampler's horizon): walk on to new ones after it.
        on_goal="respawn" if snapshot is not None else "leave",
        routes=RouteConfig(mode=args.routes),
    )
    if args.model is None:
        args.model = default_crowd_model()
    crowd_model, force_config = make_crowd_model(args.model, scene, config)
    sim = CrowdSimulator(scene, config, crowd_model=crowd_model, force_config=force_config)
    if sim.routes is not None and "goals_px" in reset_options:
        # The goal sampler's outputs can fall in a building: move them to the nearest
        # reachable cell (a disc radius plus a margin from obstacles).
        reset_options["goals_px"] = sim.routes.snap(reset_options["goals_px"])

    start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.no_video:
        rollout = run_rollout(
            sim, args.steps, seed=args.seed, progress=True, reset_options=reset_options
        )
        video = None
    else:
        video, rollout = record_rollout(
            sim,
            args.out / "demo.mp4",
            args.steps,
            seed=args.seed,
            progress=True,
            reset_options=reset_options,
        )
    wall = time.perf_counter() - start
    two_r = 2 * sim.radius_px
    windows = rollout.window_collision_rates(two_r)
    summary = {
        "scene": scene.name,
        "agents": args.agents,
        "steps": int(rollout.positions.shape[0] - 1),
        "dt_s": config.dt,
        "model": args.model,
        "force_config": dataclasses.asdict(force_config),
        "seed": args.seed,
        "agent_radius_px": sim.radius_px,
        "collision_rate_episode": float(rollout.episode_collision_rate()[0]),
        "collision_rate_4.8s_windows_mean": float(windows.mean()) if windows.numel() else 0.0,
        "colliding_pairs_episode": int(rollout.pair_counts[0]),
        "goal_success": float(rollout.goal_success()[0]),
        "mean_time_to_goal_s": float(rollout.time_to_goal()[0]),
        "routes": config.routes.mode,
        "stuck_events": int(rollout.stuck_events[0]),
        "wall_time_s": round(wall, 2),
    }
    if snapshot is not None:
        summary["start"] = {**snapshot, "tracks": [int(t) for t in snapshot["tracks"]]}
    if video is not None:
        summary["video"] = str(video)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(
        f"scene {scene.name}: {args.agents} agents, {summary['steps']} steps of {config.dt} s, "
        f"model {args.model}"
    )
    if summary["steps"] < args.steps:
        print(
            f"stopped after {summary['steps']} of {args.steps} steps "
            f"({summary['steps'] * config.dt:.1f} s): every pedestrian reached its goal and left"
        )
    pairs = args.agents * (args.agents - 1) // 2
    print(
        f"collision rate per 4.8 s window (the paper's metric, 2r = {two_r:.0f} px): "
        f"{100 * summary['collision_rate_4.8s_windows_mean']:.3f} %  "
        f"(pairs that touched in a window / pairs of the pedestrians present in it, mean over "
        f"{windows.numel()} windows)"
    )
    print(
        f"collision rate over the whole run (not the paper's): "
        f"{100 * summary['collision_rate_episode']:.2f} %  "
        f"({summary['colliding_pairs_episode']} pairs that ever touched / all {pairs} pairs)"
    )
    print(
        f"goal success: {100 * summary['goal_success']:.1f} %, "
        f"mean time to goal {summary['mean_time_to_goal_s']:.1f} s"
    )
    print(
        f"stuck pedestrians (moved < {config.stuck.min_displacement_m} m in "
        f"{config.stuck.window_s:g} s, replanned): {summary['stuck_events']} times; "
        f"routes: {config.routes.mode}"
    )
    if "video" in summary:
        print(f"video: {summary['video']}")
    print(f"summary: {args.out / 'summary.json'}")
    return 0


def _dataset_start(args: argparse.Namespace, scene) -> tuple[dict, dict]:
    """Reset options (``histories_px``, ``goals_px``) for the real crowd of a scene's video."""
    import torch

    from nsp_env.datasets.snapshot import (
        busiest_time,
        goal_sampler_name,
        observed_crowd,
        scene_table,
    )
    from nsp_env.goals import GoalSampler
    from nsp_env.goals.sampler import start_from_windows

    table = scene_table(args.scene, args.data)
    step = busiest_time(table) if args.from_data == "busiest" else args.from_data
    histories, tracks = observed_crowd(table, step)
    history = torch.as_tensor(histories, dtype=torch.float32)
    sampler_name = goal_sampler_name(args.scene)
    sampler = GoalSampler.from_checkpoint(sampler_name, [scene])
    generator = torch.Generator().manual_seed(args.seed)
    index = torch.zeros(len(history), dtype=torch.int64)
    options = start_from_windows(sampler, history, index, generator)
    start = {
        "video": table.video,
        "annotations": table.source,
        "step": step,
        "frame": int(table.frame[table.time == step][0]),
        "goal_sampler": sampler_name,
        "tracks": tracks,
    }
    print(
        f"{table.video}: {len(tracks)} pedestrians observed over the 8 frames ending at step "
        f"{step} (frame {start['frame']}, {table.source} annotations); goals from {sampler_name}"
    )
    return options, start
