"""``nsp-env benchmark``: policies and predictors on the same scenes and seeds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nsp_env.cli.arguments import add_grid_arguments, positive_int


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env benchmark`` and its options."""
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
        "--agents", type=positive_int, nargs="+", default=[100], help="crowd sizes (default 100)"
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
    p.add_argument("--seeds", type=positive_int, default=3, help="seeds per cell")
    p.add_argument("--duration", type=float, default=30.0, help="closed-loop run, s (default 30)")
    p.add_argument("--crowd", default=None, help="crowd model of the open mode (default nsp)")
    p.add_argument(
        "--max-windows",
        type=positive_int,
        default=200,
        help="dataset windows per scene for ADE/FDE (default 200)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/benchmark"), help="output folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    add_grid_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env benchmark``; returns the exit code."""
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
