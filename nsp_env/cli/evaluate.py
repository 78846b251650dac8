"""``nsp-env evaluate``: ADE/FDE and collision rates on SDD or ETH/UCY, beside the paper's."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from nsp_env.cli.arguments import positive_int, seed_value

EVALUATE_FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
#: Seed of the sampled goals (`nsp_env.goals.training.VALIDATION_SEED`; not imported, so that
#: ``--help`` stays fast): the model cards' goal-sampler numbers use it.
VALIDATION_SEED = 1234


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env evaluate`` and its options."""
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
        help="checkpoint whose Goal-Network gives the 'goal attraction only' row (run with "
        "the collision and environment forces off): a run's stage-1 goal/best.safetensors, or "
        "a shipped combined checkpoint such as sdd (stage 2 keeps the Goal-Network frozen, so "
        "it is stage 1's); with --fold all, a pattern containing {fold}",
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
        type=positive_int,
        default=None,
        help="only the windows of the first N test pedestrians (quick checks)",
    )
    p.add_argument("--seed", type=seed_value, default=0, help="seed of the CVAE samples")
    p.add_argument(
        "--goal-seed",
        type=seed_value,
        default=VALIDATION_SEED,
        help=f"seed of the 20 goals of --goals sampler (default {VALIDATION_SEED}, the seed the "
        "samplers were selected and their model cards scored with)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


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


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env evaluate``; returns the exit code."""
    folds, goals = _folds_and_goals(args)
    checkpoints = _evaluate_checkpoints(args, folds)  # fail on a missing file before loading data
    if args.dataset == "eth_ucy":
        return _evaluate_eth_ucy(args, folds, checkpoints)
    if args.dataset == "trajnet":
        return _evaluate_trajnet(args, checkpoints, goals)
    return _evaluate_sdd(args, checkpoints, goals)


def _folds_and_goals(args: argparse.Namespace) -> tuple[list[str | None], str]:
    """The folds to evaluate (``[None]`` for SDD) and the goal source; raises ValueError for a
    bad combination of options."""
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
    return folds, goals


def _load(checkpoints: dict, fold: str | None) -> tuple:
    """(name, model, CVAE, card, goal-only model or None) of a fold's checkpoints."""
    from nsp_env.models.checkpoint import load_nsp

    (name, path), goal = checkpoints[fold]
    model, cvae, card = load_nsp(path)
    goal_model = load_nsp(goal[1])[0] if goal else None
    return name, model, cvae, card, goal_model


def _subset(args: argparse.Namespace, batch):
    """The windows of the first ``--subset`` test pedestrians (all without it)."""
    from nsp_env.training.data import first_windows

    return first_windows(batch, args.subset) if args.subset else batch


def _as_dicts(rows) -> list[dict]:
    import dataclasses

    return [dataclasses.asdict(r) for r in rows]


def _evaluate_trajnet(args: argparse.Namespace, checkpoints: dict, goals: str) -> int:
    """``nsp-env evaluate --dataset trajnet``: pixels and metres, ground-truth goal."""
    from nsp_env.datasets.trajnet import load_sdd_trajnet
    from nsp_env.evaluation.sdd import evaluate_trajnet, format_table
    from nsp_env.training.data import sdd_fields

    name, model, cvae, card, goal_model = _load(checkpoints, None)
    test = _subset(args, load_sdd_trajnet(args.data, "test"))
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
        payload = {"rows_px": _as_dicts(rows_px), "rows_m": _as_dicts(rows_m)}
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


def _evaluate_sdd(args: argparse.Namespace, checkpoints: dict, goals: str) -> int:
    """``nsp-env evaluate`` on the NSP SDD test windows (the paper's protocol with Y-net goals)."""
    from nsp_env.datasets import load_nsp_split
    from nsp_env.evaluation.sdd import PAPER_SDD_NOTE, evaluate_sdd, format_table
    from nsp_env.training.data import sdd_fields

    name, model, cvae, card, goal_model = _load(checkpoints, None)
    test = _subset(args, load_nsp_split(args.data, "test"))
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
                    "rows": _as_dicts(rows),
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


def _evaluate_eth_ucy(args: argparse.Namespace, folds: list[str], checkpoints: dict) -> int:
    """``nsp-env evaluate --dataset eth_ucy``: one table per fold (+ the average over folds)."""
    from nsp_env.evaluation.eth_ucy import (
        average_over_folds,
        evaluate_eth_ucy,
        format_eth_ucy_table,
        paper_note,
    )
    from nsp_env.evaluation.scoring import format_table
    from nsp_env.training.data import load_eth_ucy_test

    per_fold, report = {}, {}
    for fold in folds:
        name, model, cvae, card, goal_model = _load(checkpoints, fold)
        if model.config.dataset != fold:
            print(
                f"note: checkpoint {name} was built for {model.config.dataset!r}, not the "
                f"{fold} fold (spec 9.6 hyperparameters differ per fold)",
                file=sys.stderr,
            )
        batch, fields = load_eth_ucy_test(fold, args.data)
        batch = _subset(args, batch)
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
            "rows": _as_dicts(rows),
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
            out["average"] = _as_dicts(average)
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
    goals = protocol_goals(sampler, batch, args.goal_seed)
    error = float(best_of_k_goal_error(goals, batch.goals_oracle).mean())
    note = (
        f"Goal sampler {sampler_name} (--goal-seed {args.goal_seed}): best-of-{K_GOALS} goal "
        f"error {error:.2f} px"
    )
    if prefix == "eth_ucy":
        from nsp_env.evaluation.eth_ucy import pixels_to_metres

        goals_m = pixels_to_metres(goals[:, :, None], batch, args.data)[:, :, 0]
        truth_m = pixels_to_metres(batch.goals_oracle[:, None], batch, args.data)[:, 0]
        note += f" = {float(best_of_k_goal_error(goals_m, truth_m).mean()):.3f} m"
    if batch.goals_ynet is not None:
        ynet = float(best_of_k_goal_error(batch.goals_ynet, batch.goals_oracle).mean())
        note += f" (Y-net's precomputed goals: {ynet:.2f} px)"
    return goals, note + "."
