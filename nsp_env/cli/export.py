"""``nsp-env export``: evaluate a training run and ship its checkpoint with a model card."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env export`` and its options."""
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env export``; returns the exit code."""
    from nsp_env.training.export import export_checkpoint

    if args.stage != "nsp":
        from nsp_env.training.export import export_goal_sampler

        print(f"wrote {export_goal_sampler(args.run, args.name, args.data, stage=args.stage)}")
        return 0
    print(f"wrote {export_checkpoint(args.run, args.name, args.data)}")
    return 0
