"""``nsp-env scenes``: list the scenes that can be loaded (and render the built-in ones)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``nsp-env scenes`` and its options."""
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``nsp-env scenes``; returns the exit code."""
    from nsp_env.paths import DATA_ENV_VAR, find_data_root
    from nsp_env.scenes import BUILTIN_SCENES, list_scenes, load_scene

    for name in list_scenes():
        print(name)
    if find_data_root() is None:
        print(
            f"(no dataset folder found, so only the built-in scenes are listed: put the data in "
            f"../shared/data or set {DATA_ENV_VAR} to the folder that holds sdd/ and eth_ucy/; "
            "README.md, 'Datasets', says where to download them)",
            file=sys.stderr,
        )
    if args.render is not None:
        from nsp_env.render import render_frame, save_image

        args.render.mkdir(parents=True, exist_ok=True)
        for name in BUILTIN_SCENES:
            scene = load_scene(name)
            frame = render_frame(scene, torch.zeros(0, 2).numpy(), text=repr(scene))
            save_image(frame, args.render / f"{name}.png")
    return 0
