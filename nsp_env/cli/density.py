"""``nsp-env density``: the paper's density generalisation, collision rate against N."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nsp_env.cli.arguments import add_grid_arguments, positive_int


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env density`` and its options."""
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
        type=positive_int,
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
    p.add_argument("--seeds", type=positive_int, default=3, help="seeds per cell")
    p.add_argument(
        "--routes",
        nargs="+",
        choices=["straight", "geodesic"],
        default=["straight"],
        help="goals of the closed-loop crowd: straight (the paper's, default) and/or geodesic "
        "(sub-goals on routes round obstacles, reachable goals, stuck pedestrians replanned); "
        "both give one table row per mode",
    )
    p.add_argument("--out", type=Path, default=Path("runs/density"), help="output folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    add_grid_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env density``; returns the exit code."""
    from nsp_env.crowd_models import default_crowd_model
    from nsp_env.experiments.density import (
        DensityProtocol,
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
    results = []
    for k, routes in enumerate(dict.fromkeys(args.routes)):
        results += run_density(
            scenes,
            models,
            list(range(args.seeds)),
            protocol=DensityProtocol(routes=routes),
            data_root=None if args.data is None else str(args.data),
            progress=not args.no_progress,
            open_loop=args.open_loop if k == 0 else [],  # open loop: once, on its own crowd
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
