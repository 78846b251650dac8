"""``nsp-env navbench``: controllers of CrowdNav-v0's agent scored with the social navigation
metrics over fixed seeds (table, JSON, CSV; mean and 95 % interval: Wilson for rates, Student
t for the rest)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nsp_env.cli.arguments import positive_int, seed_value


def _names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of names, got {text!r}")
    return names


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env navbench`` and its options."""
    p = sub.add_parser(
        "navbench",
        help="social navigation benchmark: controllers of CrowdNav-v0 over fixed seeds "
        "(success, collisions, SPL, personal space, TTC, ...)",
        description="Evaluate controllers of CrowdNav-v0's agent on the same episodes (fixed "
        "seeds) of each scene, with the metrics of Francis et al. 2023 (Table 1): success, "
        "collisions with humans and obstacles, timeout, failure to progress, time to goal, "
        "path length, SPL (straight-line shortest path), stalled time, speed / acceleration / "
        "jerk, clearance, personal-space compliance (0.5 m), minimum distance to a human and "
        "minimum time to collision. Writes navbench.json (settings, every episode, summaries), "
        "summary.csv, episodes.csv and table.md, and prints the table: means over episodes, "
        "with 95 %% intervals (Wilson score for rates, Student t for the rest) in the JSON / "
        "CSV. Metric definitions: docs/navbench.md.",
    )
    p.add_argument(
        "--controllers",
        type=_names,
        default=("p", "orca", "sf25", "nsp", "random"),
        help="comma-separated: p (P-controller to the goal), random, nsp, nsp:<checkpoint>, "
        "sf25, sf50, cv, orca, lstm, lstm:<checkpoint>, sb3:<path.zip>, sb3:<algo>:<path.zip> "
        "or module:callable (callable(observation, env) -> action, m/s^2); "
        "default p,orca,sf25,nsp,random",
    )
    p.add_argument(
        "--scenes",
        type=_names,
        default=("corridor", "plaza"),
        help="comma-separated scenes: plaza, corridor, crossing, sdd/<video>, eth_ucy/<scene> "
        "or a YAML file (default corridor,plaza)",
    )
    p.add_argument("--episodes", type=positive_int, default=20, help="seeds per cell (default 20)")
    p.add_argument(
        "--first-seed", type=seed_value, default=10_000, help="first seed (default 10000)"
    )
    p.add_argument(
        "--n-background", type=positive_int, default=20, help="background pedestrians (default 20)"
    )
    p.add_argument(
        "--background",
        default=None,
        help="crowd model of the background: nsp, nsp:<checkpoint>, sf25, sf50 (default nsp "
        "when its checkpoint is shipped, else sf25; on ETH/UCY maps nsp is the fold's model)",
    )
    p.add_argument(
        "--max-steps", type=positive_int, default=150, help="episode limit, steps of 0.4 s "
        "(default 150 = 60 s)"
    )  # fmt: skip
    p.add_argument(
        "--task",
        choices=("social", "classic"),
        default="social",
        help="social (default): the social-navigation task RL trains on (CrowdNavVectorEnv's "
        "default: egocentric goal-frame observations and actions, RewardConfig.crowdnav), all "
        "episodes of a cell in one batched step, world-axes controllers' actions turned into "
        "the goal frame; classic: CrowdNavEnv's world-axes task, one episode at a time",
    )
    p.add_argument(
        "--batch",
        type=positive_int,
        default=100,
        help="social task: episodes per batched step (memory only; the episodes do not "
        "depend on it; default 100)",
    )
    p.add_argument(
        "--preset",
        choices=("docs",),
        default=None,
        help="docs: the docs table's run (scenes plaza,corridor,sdd/coupa_0; controllers "
        "ppo,orca,sf25,nsp,p,random; 100 episodes; 24 background pedestrians; social task); "
        "options given explicitly still win",
    )
    p.add_argument(
        "--write-docs",
        type=Path,
        default=None,
        metavar="FILE.md",
        help="replace the block between <!-- navbench:social:begin --> and "
        "<!-- navbench:social:end --> in FILE.md with this run's tables",
    )
    p.add_argument("--intervals", action="store_true", help="print the 95 %% intervals too")
    p.add_argument("--out", type=Path, default=Path("runs/navbench"), help="output folder")
    p.add_argument("--data", type=Path, default=None, help="dataset root (default: NSP_DATA)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


#: ``--preset docs``: the docs table (docs/navbench.md, *The social task*).
DOCS_PRESET = {
    "scenes": ("plaza", "corridor", "sdd/coupa_0"),
    "controllers": ("ppo", "orca", "sf25", "nsp", "p", "random"),
    "episodes": 100,
    "n_background": 24,
    "max_steps": 150,
    "task": "social",
}
DOCS_BEGIN, DOCS_END = "<!-- navbench:social:begin -->", "<!-- navbench:social:end -->"


def _apply_preset(args: argparse.Namespace) -> None:
    """Fill the options not given on the command line (``args.command_line``) from the preset."""
    import shlex

    words = shlex.split(getattr(args, "command_line", None) or "")
    given = {a.split("=")[0] for a in words if a.startswith("--")}
    for key, value in DOCS_PRESET.items():
        if f"--{key.replace('_', '-')}" not in given:
            setattr(args, key, value)


def write_docs(path: Path, block: str) -> None:
    """Replace the text between `DOCS_BEGIN` and `DOCS_END` in ``path`` with ``block``."""
    from nsp_env.errors import ConfigError

    text = path.read_text()
    # The markers on lines of their own (prose may quote them).
    lines = text.splitlines(keepends=True)
    begin = [i for i, line in enumerate(lines) if line.strip() == DOCS_BEGIN]
    end_at = [i for i, line in enumerate(lines) if line.strip() == DOCS_END]
    if len(begin) != 1 or len(end_at) != 1 or end_at[0] < begin[0]:
        raise ConfigError(
            f"{path} needs exactly one {DOCS_BEGIN} line followed by one {DOCS_END} line; add "
            "the two marker lines where the table belongs"
        )
    head, tail = "".join(lines[: begin[0] + 1]), "".join(lines[end_at[0] :])
    path.write_text(head + block.strip() + "\n" + tail)


def docs_block(report: dict, command: str | None) -> str:
    """The docs' tables: the headline metrics with intervals, then the other metrics' means."""
    from nsp_env.experiments.navbench import TABLE_COLUMNS, format_table

    head = {
        "success",
        "collision",
        "human_collision",
        "obstacle_collision",
        "timeout",
        "time_to_goal_s",
        "spl",
    }
    first = [c for c in TABLE_COLUMNS if c[0] in head]
    rest = [c for c in TABLE_COLUMNS if c[0] not in head]
    s = report["settings"]
    return (
        f"Generated by `{command or 'nsp-env navbench --preset docs'}`: {len(s['seeds'])} "
        f"episodes per cell (seeds {s['seeds'][0]}..{s['seeds'][-1]}), {s['n_background']} "
        f"background pedestrians ({s['background']}), at most {s['max_steps']} steps of 0.4 s, "
        f"the {s['task']} task. Rates with Wilson intervals, the rest with Student t:\n\n"
        + format_table(report, with_interval=True, columns=first)
        + "\n\nMeans:\n\n"
        + format_table(report, columns=rest)
        + "\n"
    )


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env navbench``; returns the exit code."""
    from nsp_env.experiments.navbench import (
        NavbenchSettings,
        episodes_csv,
        format_table,
        json_safe,
        run_navbench,
        summary_csv,
    )

    if args.preset == "docs":
        _apply_preset(args)
    if args.background is not None and not (
        args.background in ("nsp", "sf25", "sf50") or args.background.startswith("nsp:")
    ):
        raise ValueError(
            f"argument --background: unknown crowd model {args.background!r}; choose nsp, "
            "nsp:<checkpoint>, sf25 or sf50"
        )
    settings = NavbenchSettings(
        scenes=args.scenes,
        controllers=args.controllers,
        episodes=args.episodes,
        first_seed=args.first_seed,
        n_background=args.n_background,
        background=args.background,
        max_steps=args.max_steps,
        data_root=None if args.data is None else str(args.data),
        task=args.task,
        batch=args.batch,
    )
    report = run_navbench(settings, progress=not args.no_progress)
    report["command"] = getattr(args, "command_line", None)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "navbench.json").write_text(json.dumps(json_safe(report), indent=2))
    (args.out / "summary.csv").write_text(summary_csv(report))
    (args.out / "episodes.csv").write_text(episodes_csv(report))
    table = format_table(report, with_interval=args.intervals)
    if args.write_docs is not None:
        write_docs(args.write_docs, docs_block(report, report["command"]))
    (args.out / "table.md").write_text(format_table(report, with_interval=True) + "\n")
    s = report["settings"]
    print(
        f"{len(settings.seeds)} episodes per cell (seeds {s['seeds'][0]}..{s['seeds'][-1]}), "
        f"{s['n_background']} background pedestrians ({s['background']}), at most "
        f"{s['max_steps']} steps of 0.4 s; means over episodes "
        "(95 % intervals, Wilson for rates and Student t for the rest, in table.md / summary.csv)"
    )
    print(table)
    for r in report["results"]:
        print(
            f"  {r['scene']} {r['controller']}: {r['wall_s']:.0f} s, {r['steps_per_s']:.0f} steps/s"
        )
    print(f"results: {args.out} (navbench.json, summary.csv, episodes.csv, table.md)")
    return 0
