"""The ``nsp-env`` command: one entry point, a subcommand per job (``nsp-env --help``)."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {value}")
    return value


def _time_step(text: str) -> int | str:
    """A time step of a video on the 2.5 fps grid, an integer >= 0 (or "busiest")."""
    if text == "busiest":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a time step (an integer >= 0, 0.4 s units), got {text!r}"
        ) from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a time step >= 0, got {value}")
    return value


def _seed(text: str) -> int:
    """A random seed: an integer 0 <= seed < 2**63 (torch.Generator's range)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a seed (an integer >= 0), got {text!r}"
        ) from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"expected a seed 0 <= seed < 2**63, got {value}")
    return value


def _command_parser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser:
    """The subcommand's own parser (its usage line is the one to show), else ``parser``."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            return action.choices[command]
    return parser


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate a crowd on a built-in scene, write a video, print collision and goal rates",
        description="Simulate N pedestrians under NSP-SFM forces (by default the scene's "
        "shipped NSP checkpoint: learned tau, k_nj and k_env), write a video with force arrows "
        "and print the collision rate and goal success.",
    )
    p.add_argument("--scene", default="plaza", help="scene name or YAML path (default: plaza)")
    p.add_argument("--agents", type=_positive_int, default=100, help="number of pedestrians")
    p.add_argument(
        "--steps", type=_positive_int, default=150, help="steps of 0.4 s (default 150 = 60 s)"
    )
    p.add_argument("--seed", type=_seed, default=0, help="random seed")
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
        type=_time_step,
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
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.add_argument("--out", type=Path, default=Path("nsp_env_demo"), help="output folder")
    p.add_argument("--no-video", action="store_true", help="skip rendering the video")
    p.add_argument(
        "--contact-mode",
        choices=["sense", "resolve"],
        default="sense",
        help="pymunk contacts: only detect, or also resolve overlaps",
    )
    p.set_defaults(func=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    import dataclasses

    from nsp_env.crowd_models import default_crowd_model, make_crowd_model
    from nsp_env.env import CrowdConfig, CrowdSimulator
    from nsp_env.render.record import record_rollout
    from nsp_env.rollout import run_rollout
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
    )
    if args.model is None:
        args.model = default_crowd_model()
    crowd_model, force_config = make_crowd_model(args.model, scene, config)
    sim = CrowdSimulator(scene, config, crowd_model=crowd_model, force_config=force_config)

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
    print(
        f"collision rate (whole run, 2r = {two_r:.0f} px): "
        f"{100 * summary['collision_rate_episode']:.2f} %  "
        f"({summary['colliding_pairs_episode']} of {args.agents * (args.agents - 1) // 2} pairs)"
    )
    print(
        f"collision rate (mean over 4.8 s windows): "
        f"{100 * summary['collision_rate_4.8s_windows_mean']:.3f} %"
    )
    print(
        f"goal success: {100 * summary['goal_success']:.1f} %, "
        f"mean time to goal {summary['mean_time_to_goal_s']:.1f} s"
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


def _add_scenes(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "scenes",
        help="list the scenes that can be loaded",
        description="List built-in scenes and those found in the dataset folder.",
    )
    p.add_argument(
        "--render",
        type=Path,
        default=None,
        help="also save a PNG of each built-in scene into this folder",
    )
    p.set_defaults(func=_run_scenes)


def _run_scenes(args: argparse.Namespace) -> int:
    from nsp_env.scenes import BUILTIN_SCENES, list_scenes, load_scene

    for name in list_scenes():
        print(name)
    if args.render is not None:
        from nsp_env.render import render_frame, save_image

        args.render.mkdir(parents=True, exist_ok=True)
        for name in BUILTIN_SCENES:
            scene = load_scene(name)
            frame = render_frame(scene, torch.zeros(0, 2).numpy(), text=repr(scene))
            save_image(frame, args.render / f"{name}.png")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train NSP-SFM on SDD or an ETH/UCY fold (progressive stages, resumable)",
        description="Progressive training (paper section 3.3): stage 'goal' (Goal-Network, F_goal "
        "only, 8 dihedral augmentations), stage 'collision' (Collision-Network and k_env, "
        "Goal-Network frozen), stage 'cvae' (the CVAE on the frozen model's residuals). Each "
        "epoch writes a resumable checkpoint and a CSV row; the best epoch on the validation "
        "videos (held-out training videos, ground-truth goals) is kept.",
    )
    p.add_argument(
        "--stage",
        choices=["goal", "collision", "cvae", "all", "goals"],
        default="all",
        help="NSP stages 1-3 ('all': in order), or 'goals': the endpoint-CVAE goal sampler",
    )
    p.add_argument(
        "--dataset",
        choices=["sdd", "eth_ucy"],
        default="sdd",
        help="sdd: the NSP SDD windows; eth_ucy: one Social-GAN leave-one-out fold (--fold)",
    )
    p.add_argument(
        "--fold",
        choices=["eth", "hotel", "univ", "zara1", "zara2"],
        default=None,
        help="ETH/UCY: the held-out test scene (the hyperparameters are that fold's, spec 9.6)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/sdd"), help="run folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.add_argument("--epochs", type=_positive_int, default=None, help="epochs per stage")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate")
    p.add_argument("--batch-agents", type=_positive_int, default=None, help="agents per update")
    p.add_argument("--max-minutes", type=float, default=None, help="wall-time budget per stage")
    p.add_argument(
        "--goal-model",
        choices=["cvae", "unet"],
        default="cvae",
        help="--stage goals: the endpoint CVAE (run/goals) or the U-Net Goal Sampling Network "
        "(run/goals_unet)",
    )
    p.add_argument(
        "--goal-frame-m-per-px",
        type=_positive_float,
        default=None,
        metavar="M",
        help="--stage goals, cvae: see every map at one resolution of M metres per model pixel "
        "(default: each scene's own pixels; docs/goals.md measures 0.0225 on ETH/UCY)",
    )
    p.add_argument(
        "--goal-recon-sigma-px",
        type=_positive_float,
        default=None,
        metavar="S",
        help="--stage goals, cvae: sigma of the Gaussian likelihood of the goal, px (default 10, "
        "chosen on the SDD validation videos; it weighs reconstruction against the KL)",
    )
    p.add_argument(
        "--kl-weight",
        type=float,
        default=1.0,
        help="stage cvae: lambda of the KL term of l_cvae (the paper's 1 collapses the "
        "posterior with its 0.005 position scale; see docs/nsp.md)",
    )
    p.add_argument(
        "--collision-weight",
        type=float,
        default=None,
        help="stage 2: weight lambda_col of the intrusion loss beside l_traj (0: the paper's "
        "objective; default: the dataset's, see docs/nsp.md)",
    )
    p.add_argument(
        "--crowd-weight",
        type=float,
        default=None,
        help="stage 2: weight lambda_crowd of the overlap loss on crossing windows built from "
        "rotated training tracks (0: the paper's objective; see docs/nsp.md)",
    )
    p.add_argument(
        "--refit",
        action="store_true",
        help="stages goal / collision: train on the training and the validation videos "
        "together for exactly --epochs epochs and keep the last one (choose --epochs on a run "
        "that held the validation videos out; its validation columns are then in-sample)",
    )
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--no-resume", action="store_true", help="start over instead of resuming")
    p.add_argument(
        "--limit-agents",
        type=_positive_int,
        default=None,
        help="use only about this many pedestrians per split (smoke tests)",
    )
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> int:
    from nsp_env.training.pipeline import run_training

    run_training(
        out=args.out,
        stage=args.stage,
        root=args.data,
        epochs=args.epochs,
        lr=args.lr,
        batch_agents=args.batch_agents,
        max_minutes=args.max_minutes,
        seed=args.seed,
        resume=not args.no_resume,
        limit_agents=args.limit_agents,
        dataset=args.dataset,
        fold=args.fold,
        collision_weight=args.collision_weight,
        crowd_weight=args.crowd_weight,
        goal_model=args.goal_model,
        command=args.command_line,
        kl_weight=args.kl_weight,
        refit=args.refit,
        goal_frame_m_per_px=args.goal_frame_m_per_px,
        goal_recon_sigma_px=args.goal_recon_sigma_px,
    )
    return 0


EVALUATE_FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="ADE/FDE and collision rates on SDD (NSP windows or TrajNet) or an ETH/UCY fold, "
        "beside the paper's",
        description="Evaluate an NSP checkpoint and the baselines (constant velocity, straight "
        "line to the goal, hand-tuned social force k = 25 / 50, goal attraction only). "
        "--dataset sdd (default): the NSP SDD test windows, pixels, best of 20 over the Y-net "
        "goals (the paper's protocol) or the ground-truth goal (a diagnostic). --dataset "
        "trajnet: the SDD TrajNet test split, pixels and metres (TrajNet ratios), GT goal "
        "(diagnostic). --dataset eth_ucy: a Social-GAN leave-one-out test fold (--fold), "
        "scored in metres through the homographies, 2r = 0.4 m, GT goal (diagnostic). "
        "Collision rates are given per window (pairs of the same window) and per video (N = "
        "the video's pedestrians).",
    )
    p.add_argument(
        "--dataset",
        choices=["sdd", "trajnet", "eth_ucy"],
        default="sdd",
        help="sdd: NSP SDD test windows (default); trajnet: SDD TrajNet test; eth_ucy: --fold",
    )
    p.add_argument(
        "--fold",
        choices=[*EVALUATE_FOLDS, "all"],
        default=None,
        help="eth_ucy: the held-out test scene, or all (checkpoints eth_ucy_<fold>, one table "
        "per fold plus the average over folds)",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        help="shipped checkpoint name or a .safetensors path (default: sdd; eth_ucy: "
        "eth_ucy_<fold>); with --fold all, a pattern containing {fold}",
    )
    p.add_argument(
        "--goal-checkpoint",
        default=None,
        help="stage-1 checkpoint for the 'goal attraction only' row (with --fold all, a "
        "pattern containing {fold})",
    )
    p.add_argument(
        "--goals",
        choices=["ynet", "gt", "sampler"],
        default=None,
        help="goal source: ynet (default for sdd, the paper's protocol), gt (a diagnostic; the "
        "default for trajnet and eth_ucy) or sampler (20 goals from --goal-sampler)",
    )
    p.add_argument(
        "--goal-sampler",
        default=None,
        help="goal-sampler checkpoint for --goals sampler (name or path; default goals_sdd, "
        "or goals_eth_ucy_<fold>; with --fold all, a pattern containing {fold})",
    )
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.add_argument(
        "--subset",
        type=_positive_int,
        default=None,
        help="only the windows of the first N test pedestrians (quick checks)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the CVAE samples")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_run_evaluate)


def _evaluate_checkpoints(args: argparse.Namespace, folds: list[str]) -> dict:
    """``{fold: (checkpoint, goal checkpoint or None)}`` (fold None for SDD), resolved paths;
    raises ValueError for a bad combination of options."""
    from nsp_env.models.registry import resolve_checkpoint

    def one(pattern: str | None, fold: str | None) -> tuple[str, Path] | None:
        if pattern is None:
            return None
        name = pattern.replace("{fold}", fold) if fold else pattern
        return name, resolve_checkpoint(name)

    out = {}
    for fold in folds:
        default = "sdd" if fold is None else f"eth_ucy_{fold}"
        out[fold] = (
            one(args.checkpoint or default, fold),
            one(args.goal_checkpoint, fold),
        )
    return out


def _run_evaluate(args: argparse.Namespace) -> int:
    import dataclasses

    from nsp_env.models.checkpoint import load_nsp
    from nsp_env.training.data import first_windows

    if args.dataset == "eth_ucy":
        if args.fold is None:
            raise ValueError(
                f"argument --fold: --dataset eth_ucy needs a fold ({', '.join(EVALUATE_FOLDS)} "
                "or all)"
            )
        folds = list(EVALUATE_FOLDS) if args.fold == "all" else [args.fold]
        if args.fold == "all":
            for option, value in (
                ("--checkpoint", args.checkpoint),
                ("--goal-checkpoint", args.goal_checkpoint),
            ):
                if value is not None and "{fold}" not in value:
                    raise ValueError(
                        f"argument {option}: with --fold all, give a pattern containing "
                        f"{{fold}} (e.g. runs/eth_ucy/{{fold}}/collision/best.safetensors), "
                        f"got {value!r}"
                    )
    else:
        if args.fold is not None:
            raise ValueError(f"argument --fold: only for --dataset eth_ucy, not {args.dataset}")
        folds = [None]
    goals = args.goals or ("ynet" if args.dataset == "sdd" else "gt")
    if goals == "sampler" and args.dataset == "trajnet":
        raise ValueError("argument --goals: sampler is for --dataset sdd and eth_ucy")
    if goals == "ynet" and args.dataset != "sdd":
        raise ValueError(
            f"argument --goals: no Y-net goals exist for {args.dataset} (only for the NSP SDD "
            "test windows, --dataset sdd); use --goals gt"
        )
    checkpoints = _evaluate_checkpoints(args, folds)  # fail on a missing file before loading data

    def load(fold: str | None) -> tuple:
        (name, path), goal = checkpoints[fold]
        model, cvae, card = load_nsp(path)
        goal_model = load_nsp(goal[1])[0] if goal else None
        return name, model, cvae, card, goal_model

    def subset(batch):
        return first_windows(batch, args.subset) if args.subset else batch

    def as_dicts(rows) -> list[dict]:
        return [dataclasses.asdict(r) for r in rows]

    if args.dataset == "eth_ucy":
        return _evaluate_eth_ucy(args, folds, load, subset, as_dicts)
    name, model, cvae, card, goal_model = load(None)
    if args.dataset == "trajnet":
        from nsp_env.datasets.trajnet import load_sdd_trajnet
        from nsp_env.evaluation.sdd import evaluate_trajnet, format_table
        from nsp_env.training.data import sdd_fields

        test = subset(load_sdd_trajnet(args.data, "test"))
        rows_px, rows_m = evaluate_trajnet(
            test,
            sdd_fields(test, args.data),
            model,
            goal_model,
            cvae,
            root=args.data,
            seed=args.seed,
        )
        title = (
            f"SDD TrajNet test ({test.num_agents} pedestrians), checkpoint {name}: DIAGNOSTIC "
            "with the ground-truth goal (no Y-net goals for TrajNet), not the paper's protocol"
        )
        if args.json:
            payload = {"rows_px": as_dicts(rows_px), "rows_m": as_dicts(rows_m)}
            print(
                json.dumps(
                    {
                        "dataset": "trajnet",
                        "checkpoint": name,
                        "card": card,
                        "agents": test.num_agents,
                        "goals": goals,
                        **payload,
                    },
                    indent=2,
                )
            )
        else:
            print(format_table(rows_px, f"{title}, pixels"))
            print()
            print(format_table(rows_m, f"{title}, metres (pixels x the TrajNet ratio)"))
        return 0

    from nsp_env.datasets import load_nsp_split
    from nsp_env.evaluation.sdd import PAPER_SDD_NOTE, evaluate_sdd, format_table
    from nsp_env.training.data import sdd_fields

    test = subset(load_nsp_split(args.data, "test"))
    sampled, notes = None, [PAPER_SDD_NOTE]
    if goals == "sampler":
        sampled, note = _sampled_goals(args, test, "sdd", args.goal_sampler or "goals_sdd")
        notes.append(note)
    rows = evaluate_sdd(
        test,
        sdd_fields(test, args.data),
        model,
        goal_model,
        cvae,
        goal_source=goals,
        seed=args.seed,
        goals=sampled,
    )
    if args.json:
        print(
            json.dumps(
                {
                    "dataset": "sdd",
                    "checkpoint": name,
                    "card": card,
                    "agents": test.num_agents,
                    "goals": goals,
                    "rows": as_dicts(rows),
                },
                indent=2,
            )
        )
    else:
        what = {
            "ynet": "best of 20 Y-net goals",
            "gt": "ground-truth goal (diagnostic)",
            "sampler": "best of 20 goals from our goal sampler",
        }[goals]
        print(
            format_table(
                rows,
                f"NSP SDD test windows ({test.num_agents} pedestrians), {what}, checkpoint {name}",
                notes,
            )
        )
    return 0


def _evaluate_eth_ucy(
    args: argparse.Namespace,
    folds: list[str],
    load: Callable,
    subset: Callable,
    as_dicts: Callable,
) -> int:
    """``nsp-env evaluate --dataset eth_ucy``: one table per fold (+ the average over folds)."""
    from nsp_env.evaluation.eth_ucy import (
        average_over_folds,
        evaluate_eth_ucy,
        format_eth_ucy_table,
        load_eth_ucy_test,
        paper_note,
    )
    from nsp_env.evaluation.scoring import format_table

    per_fold, report = {}, {}
    for fold in folds:
        name, model, cvae, card, goal_model = load(fold)
        if model.config.dataset != fold:
            print(
                f"note: checkpoint {name} was built for {model.config.dataset!r}, not the "
                f"{fold} fold (spec 9.6 hyperparameters differ per fold)",
                file=sys.stderr,
            )
        batch, fields = load_eth_ucy_test(fold, args.data)
        batch = subset(batch)
        start = time.perf_counter()
        sampled, notes = None, []
        if args.goals == "sampler":
            pattern = args.goal_sampler or "goals_eth_ucy_{fold}"
            sampled, note = _sampled_goals(args, batch, "eth_ucy", pattern.format(fold=fold))
            notes.append(note)
        rows = evaluate_eth_ucy(
            batch,
            fields,
            model,
            goal_model,
            cvae,
            fold=fold,
            root=args.data,
            seed=args.seed,
            goals=sampled,
        )
        wall = time.perf_counter() - start
        per_fold[fold] = rows
        report[fold] = {
            "checkpoint": name,
            "card": card,
            "agents": batch.num_agents,
            "wall_s": round(wall, 2),
            "rows": as_dicts(rows),
        }
        if not args.json:
            print(format_eth_ucy_table(rows, fold, batch.num_agents, name, args.goals or "gt"))
            for note in notes:
                print(f"\n{note}")
            print(f"({wall:.1f} s)\n", flush=True)
        del batch, fields, model, cvae, goal_model  # the univ fold alone holds ~1 GB of edges
    average = average_over_folds(per_fold) if len(folds) > 1 else None
    if args.json:
        out = {"dataset": "eth_ucy", "goals": args.goals or "gt", "units": "m", "folds": report}
        if average is not None:
            out["average"] = as_dicts(average)
        print(json.dumps(out, indent=2))
    elif average is not None:
        print(
            format_table(
                average,
                f"ETH/UCY average over {len(folds)} folds (unweighted, as the paper's AVG), "
                "metres: "
                + (
                    "best of 20 goals from our goal samplers"
                    if args.goals == "sampler"
                    else "DIAGNOSTIC with the ground-truth goal, not the paper's protocol"
                ),
                [paper_note("avg", sampled_goals=args.goals == "sampler")],
            )
        )
    return 0


def _sampled_goals(args: argparse.Namespace, batch, prefix: str, sampler_name: str):
    """20 goals per pedestrian from a goal sampler, and a note comparing their best-of-20 goal
    error with the Y-net goals' (when the windows carry them)."""
    from nsp_env.goals import GoalSampler, best_of_k_goal_error
    from nsp_env.goals.training import K_GOALS, protocol_goals, scenes_of

    sampler = GoalSampler.from_checkpoint(sampler_name, scenes_of(batch, prefix, args.data))
    goals = protocol_goals(sampler, batch, args.seed)
    error = float(best_of_k_goal_error(goals, batch.goals_oracle).mean())
    note = f"Goal sampler {sampler_name}: best-of-{K_GOALS} goal error {error:.2f} px"
    if prefix == "eth_ucy":
        from nsp_env.evaluation.eth_ucy import pixels_to_metres

        goals_m = pixels_to_metres(goals[:, :, None], batch, args.data)[:, :, 0]
        truth_m = pixels_to_metres(batch.goals_oracle[:, None], batch, args.data)[:, 0]
        note += f" = {float(best_of_k_goal_error(goals_m, truth_m).mean()):.3f} m"
    if batch.goals_ynet is not None:
        ynet = float(best_of_k_goal_error(batch.goals_ynet, batch.goals_oracle).mean())
        note += f" (Y-net's precomputed goals: {ynet:.2f} px)"
    return goals, note + "."


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="evaluate a training run and ship its checkpoint with a model card",
        description="Evaluate the final checkpoint of a run on the validation and test windows "
        "and write nsp_env/checkpoints/<name>.safetensors plus <name>.md (the model card).",
    )
    p.add_argument("--run", type=Path, default=Path("runs/sdd"), help="training run folder")
    p.add_argument("--name", default="sdd", help="name of the shipped checkpoint")
    p.add_argument(
        "--stage",
        choices=["nsp", "goals", "goals_unet"],
        default="nsp",
        help="nsp: the run's NSP model (default); goals / goals_unet: its goal sampler "
        "(run/goals: endpoint CVAE, run/goals_unet: U-Net)",
    )
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.set_defaults(func=_run_export)


def _run_export(args: argparse.Namespace) -> int:
    from nsp_env.training.export import export_checkpoint

    if args.stage != "nsp":
        from nsp_env.training.export import export_goal_sampler

        print(f"wrote {export_goal_sampler(args.run, args.name, args.data, stage=args.stage)}")
        return 0
    print(f"wrote {export_checkpoint(args.run, args.name, args.data)}")
    return 0


def _add_density(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "density",
        help="the paper's density generalisation: collision rate vs number of agents",
        description="Simulate 30 s crowds of N agents starting near the scene border, and report "
        "the collision rate over the last 12 frames of the intervals 0-8 s, 4-12 s and 8-16 s "
        "(paper supplement A.1), mean +- std over seeds, beside the paper's NSP numbers. "
        "Choices the paper leaves open are documented in nsp_env/experiments/density.py.",
    )
    p.add_argument(
        "--scene",
        action="append",
        default=None,
        help="scene (repeatable); default: sdd/coupa_0 and eth_ucy/zara2",
    )
    p.add_argument(
        "--agents",
        type=_positive_int,
        nargs="+",
        default=None,
        help="agent counts (default: 50 74 100 150 200 on coupa_0, 32 on zara2)",
    )
    p.add_argument(
        "--model",
        nargs="+",
        default=None,
        help="closed loop: crowd models or policies driving the crowd (nsp, sf25, sf50, cv, "
        "lstm, orca, module:callable; default: nsp or sf25)",
    )
    p.add_argument(
        "--open-loop",
        nargs="+",
        default=[],
        metavar="PREDICTOR",
        help="open loop (the paper's protocol for other predictors): predictors (cv, lstm, "
        "module:callable) fed the first 8 frames the --crowd model simulated in each interval, "
        "their 12 predicted frames scored",
    )
    p.add_argument("--crowd", default=None, help="crowd model of the open-loop runs (default nsp)")
    p.add_argument("--seeds", type=_positive_int, default=3, help="seeds per cell")
    p.add_argument("--out", type=Path, default=Path("runs/density"), help="output folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    _add_grid_arguments(p)
    p.set_defaults(func=_run_density)


def _add_grid_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the grid runner (`nsp_env.experiments.sweep`)."""
    p.add_argument(
        "--workers",
        type=_positive_int,
        default=1,
        help="local worker processes (default 1: in this process); with --ray, the CPUs of the "
        "local Ray instance",
    )
    p.add_argument("--ray", action="store_true", help="run the cells as Ray tasks")
    p.add_argument(
        "--ray-address",
        default=None,
        help="join this Ray cluster (e.g. auto or ray://host:10001; implies --ray); "
        "default: start a local one",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _run_density(args: argparse.Namespace) -> int:
    from nsp_env.crowd_models import default_crowd_model
    from nsp_env.experiments.density import (
        density_csv,
        format_density_table,
        run_density,
        summarise,
    )
    from nsp_env.experiments.plots import plot_density

    if args.scene:
        scenes = {s: args.agents or [50, 100, 200] for s in args.scene}
    else:
        scenes = {
            "sdd/coupa_0": args.agents or [50, 74, 100, 150, 200],
            "eth_ucy/zara2": args.agents or [32],
        }
    models = args.model or [default_crowd_model()]
    results = run_density(
        scenes,
        models,
        list(range(args.seeds)),
        data_root=None if args.data is None else str(args.data),
        progress=not args.no_progress,
        open_loop=args.open_loop,
        crowd=args.crowd or default_crowd_model(),
        out=args.out,
        workers=args.workers,
        use_ray=args.ray or args.ray_address is not None,
        ray_address=args.ray_address,
    )
    rows = summarise(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "cells.json").write_text(json.dumps(results, indent=2))
    (args.out / "summary.json").write_text(json.dumps(rows, indent=2))
    table = format_density_table(rows)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "results.csv").write_text(density_csv(rows))
    plot_density(rows, args.out / "collision_rate_vs_agents.png")
    print(table)
    print(
        f"results: {args.out} (table.md, results.csv, collision_rate_vs_agents.png, "
        "summary.json, cells.json, cells/, manifest.json)"
    )
    return 0


def _add_benchmark(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "benchmark",
        help="policies and predictors on the same scenes and seeds: collisions, goals, speeds, "
        "ADE/FDE",
        description="Run policies and predictors on the same scenes and seeds (cells scene x N "
        "x seed x policy x mode, cached per cell) and write a markdown table and a CSV: "
        "collision rate, minimum distance, goal success, time to goal, path length over "
        "straight line, speed distribution against the data's (Wasserstein-1), and ADE/FDE on "
        "the dataset windows of the scene (neighbours replayed). Modes: closed (the policy "
        "drives the crowd), open (predictors fed 8 frames of the NSP crowd), data-closed / "
        "data-open (dataset windows). Details: nsp_env/experiments/benchmark.py.",
    )
    p.add_argument(
        "--scene",
        action="append",
        default=None,
        help="scene (repeatable; default sdd/coupa_0)",
    )
    p.add_argument(
        "--agents", type=_positive_int, nargs="+", default=[100], help="crowd sizes (default 100)"
    )
    p.add_argument(
        "--policy",
        nargs="+",
        default=None,
        help="nsp, nsp:<checkpoint>, sf25, sf50, cv, orca, lstm, lstm:<checkpoint> or "
        "module:callable (a predictor history [N, 8, 2] -> [N, 12, 2], px; default: nsp cv lstm)",
    )
    p.add_argument(
        "--mode",
        nargs="+",
        choices=["closed", "open", "data-closed", "data-open"],
        default=["closed", "open", "data-closed", "data-open"],
        help="which modes to run (open modes only for predictors; default: all)",
    )
    p.add_argument("--seeds", type=_positive_int, default=3, help="seeds per cell")
    p.add_argument("--duration", type=float, default=30.0, help="closed-loop run, s (default 30)")
    p.add_argument("--crowd", default=None, help="crowd model of the open mode (default nsp)")
    p.add_argument(
        "--max-windows",
        type=_positive_int,
        default=200,
        help="dataset windows per scene for ADE/FDE (default 200)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/benchmark"), help="output folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    _add_grid_arguments(p)
    p.set_defaults(func=_run_benchmark)


def _run_benchmark(args: argparse.Namespace) -> int:
    from nsp_env.crowd_models import default_crowd_model
    from nsp_env.experiments.benchmark import (
        benchmark_cells,
        benchmark_csv,
        format_benchmark_table,
        summarise_benchmark,
    )
    from nsp_env.experiments.drivers import check_policy_name
    from nsp_env.experiments.sweep import run_grid

    scenes = {s: args.agents for s in (args.scene or ["sdd/coupa_0"])}
    policies = args.policy or [default_crowd_model(), "cv", "lstm"]
    for name in policies:  # fail early on a bad name, before any worker starts
        check_policy_name(name)
    if not args.duration > 0:
        raise ValueError(
            f"argument --duration: expected a positive number of seconds, got {args.duration}"
        )
    data_root = None if args.data is None else str(args.data)
    cells = benchmark_cells(
        scenes,
        policies,
        list(range(args.seeds)),
        modes=args.mode,
        duration_s=args.duration,
        crowd=args.crowd or default_crowd_model(),
        data_root=data_root,
        max_windows=args.max_windows,
    )
    if not cells:
        raise ValueError("no cells: the open modes need a predictor (cv, lstm, module:callable)")
    run = run_grid(
        cells,
        out=args.out,
        workers=args.workers,
        use_ray=args.ray or args.ray_address is not None,
        ray_address=args.ray_address,
        progress=not args.no_progress,
        desc="benchmark cells",
    )
    rows = summarise_benchmark(run.results)
    (args.out / "cells.json").write_text(json.dumps(run.results, indent=2))
    (args.out / "summary.json").write_text(json.dumps(rows, indent=2))
    table = format_benchmark_table(rows)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "results.csv").write_text(benchmark_csv(rows))
    print(table)
    print(
        f"{len(run.computed)} cells computed, {len(run.cached)} cached, {run.wall_s:.1f} s; "
        f"results: {args.out} (table.md, results.csv, cells/, manifest.json)"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``nsp-env`` with all its subcommands."""
    parser = argparse.ArgumentParser(
        prog="nsp-env",
        description="A crowd environment driven by Neural Social Physics (NSP-SFM).",
    )
    parser.add_argument(
        "--threads", type=_positive_int, default=2, help="torch CPU threads (default 2)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_demo(sub)
    _add_scenes(sub)
    _add_train(sub)
    _add_evaluate(sub)
    _add_export(sub)
    _add_density(sub)
    _add_benchmark(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nsp-env`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command as typed, for the model cards of what it trains.
    args.command_line = shlex.join(["nsp-env", *(sys.argv[1:] if argv is None else argv)])
    torch.set_num_threads(args.threads)
    # Bad option values exit like argparse's own errors: the command's usage line, the reason,
    # exit code 2, no traceback.
    command_parser = _command_parser(parser, args.command)
    data = getattr(args, "data", None)
    if data is not None and not Path(data).is_dir():
        command_parser.error(
            f"argument --data: {data} is not a folder; pass the dataset root (the folder "
            "holding sdd/ and eth_ucy/) or leave --data out to use NSP_DATA"
        )
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError, RuntimeError) as err:
        # Errors raised on purpose carry a message for the user; no traceback.
        command_parser.error(str(err))


if __name__ == "__main__":
    sys.exit(main())
