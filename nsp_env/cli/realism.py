"""``nsp-env realism``: real crowds replayed closed loop by each model, compared with the data."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nsp_env.cli.arguments import add_grid_arguments, positive_int

#: ``--smoke``: one small video, two models, 13 steps (one collision window); seconds.
SMOKE = {"scene": ["sdd/little_0"], "model": ["cv", "nsp+routes"], "steps": 13}


def _label_cost(text: str) -> tuple[int, float]:
    label, sep, cost = text.partition("=")
    try:
        if not sep:
            raise ValueError
        pair = int(label), float(cost)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected LABEL=COST with an integer label and a number, e.g. 2=1.5, got {text!r}"
        ) from None
    if not pair[1] >= 1:
        raise argparse.ArgumentTypeError(f"a route cost is at least 1 (free ground), got {text!r}")
    return pair


def _cost(text: str) -> float:
    value = float(text)
    if not value >= 1:
        raise argparse.ArgumentTypeError(f"a route cost is at least 1 (free ground), got {text}")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env realism`` and its options."""
    p = sub.add_parser(
        "realism",
        help="real crowds replayed closed loop: speed, spacing, collisions, terrain, paths vs data",
        description="From the busiest 20 s window of each video, every real pedestrian enters "
        "where and when it did and heads for its last observed position; each model walks the "
        "crowd closed loop and is compared with the real tracks: speed and nearest-neighbour "
        "distributions (Wasserstein-1), collision rate per 4.8 s window, terrain occupancy, "
        "path length over geodesic length, stuck share (nsp_env/experiments/realism.py).",
    )
    p.add_argument(
        "--scene",
        action="append",
        default=None,
        help="sdd/<video> with raw annotations or eth_ucy/<scene> (repeatable); default: the "
        "SDD test videos with raw annotations and the six ETH/UCY test scenes",
    )
    p.add_argument(
        "--model",
        nargs="+",
        default=None,
        help="models (nsp, sf25, sf50, cv, orca, lstm, nsp:<checkpoint>, module:callable; "
        "'+routes' for geodesic sub-goals, e.g. nsp+routes; replay: the real tracks, a check "
        "that scores 0); default: nsp+routes nsp sf25 orca cv",
    )
    p.add_argument("--seeds", type=positive_int, default=1, help="seeds per model and scene")
    p.add_argument("--steps", type=positive_int, default=None, help="steps of 0.4 s (default 50)")
    p.add_argument(
        "--weak-cost",
        type=_cost,
        default=None,
        help="route cost per metre of weak terrain (lawns) for '+routes' models "
        "(default: RouteConfig's)",
    )
    p.add_argument(
        "--label-cost",
        type=_label_cost,
        action="append",
        default=[],
        metavar="LABEL=COST",
        help="route cost per metre of a raw label value for '+routes' models (repeatable), "
        "e.g. 2=1.5 for SDD roads",
    )
    p.add_argument(
        "--tune",
        type=_cost,
        nargs="+",
        default=None,
        metavar="COST",
        help="instead of the table: terrain occupancy of nsp+routes for each of these lawn "
        "costs against the real tracks (default scenes: the raw-annotated SDD videos outside "
        "the test set)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/realism"), help="output folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.add_argument(
        "--smoke",
        action="store_true",
        help="a quick run for tests (seconds, not a result): "
        + ", ".join(
            f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in SMOKE.items()
        )
        + "; options given explicitly still win",
    )
    add_grid_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env realism``; returns the exit code."""
    from nsp_env.experiments import realism

    smoke = SMOKE if args.smoke else {}
    steps = args.steps or smoke.get("steps", 50)
    data_root = None if args.data is None else str(args.data)
    label_costs = tuple(args.label_cost)
    if args.tune:
        scenes = args.scene or [f"sdd/{v}" for v in realism.SDD_TUNING_VIDEOS]
        return _tune(args, scenes, steps, data_root, label_costs)
    scenes = args.scene or smoke.get("scene") or list(realism.DEFAULT_SCENES)
    models = args.model or smoke.get("model") or list(realism.DEFAULT_MODELS)
    results = realism.run_realism(
        scenes,
        models,
        list(range(args.seeds)),
        steps=steps,
        data_root=data_root,
        weak_cost=args.weak_cost,
        label_costs=label_costs,
        progress=not args.no_progress,
        out=args.out,
        workers=args.workers,
    )
    rows = realism.summarise(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "cells.json").write_text(json.dumps(results))
    (args.out / "summary.json").write_text(json.dumps(rows, indent=2))
    table = realism.format_table(rows)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "results.csv").write_text(realism.realism_csv(rows))
    realism.plot_realism(rows, args.out / "realism.png")
    print(table)
    print(f"results: {args.out} (table.md, results.csv, realism.png, summary.json, cells.json)")
    return 0


def _tune(args, scenes, steps, data_root, label_costs) -> int:
    from nsp_env.experiments import realism

    lines = [
        "| lawn cost | other label costs | walkway / road / lawn / other % | terrain gap pp "
        "| walkable walkway / road / lawn % | walkable gap pp | data walkable % |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for cost in args.tune:
        results = realism.run_realism(
            scenes,
            ["nsp+routes"],
            list(range(args.seeds)),
            steps=steps,
            data_root=data_root,
            weak_cost=cost,
            label_costs=label_costs,
            progress=not args.no_progress,
            out=args.out,
            workers=args.workers,
        )
        rows = {r["model"]: r for r in realism.summarise(results) if r["group"] == "sdd"}
        model, data = rows["nsp+routes"], rows["data"]
        shares = " / ".join(f"{model['terrain_percent'][t]:.1f}" for t in realism.TERRAINS)
        walk = " / ".join(f"{model['walkable_percent'][t]:.1f}" for t in realism.WALKABLE)
        real = " / ".join(f"{data['walkable_percent'][t]:.1f}" for t in realism.WALKABLE)
        others = ", ".join(f"{k}={v:g}" for k, v in label_costs) or "-"
        lines.append(
            f"| {cost:g} | {others} | {shares} | {model['terrain_gap_pp']:.1f} | {walk} "
            f"| {model['walkable_gap_pp']:.1f} | {real} |"
        )
    table = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "tune.md").open("a") as f:  # successive tunings add up
        f.write(table + "\n")
    print(table)
    return 0
