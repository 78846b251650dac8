"""Argument types and option groups shared by the subcommands of ``nsp-env``."""

from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    """An integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {value}")
    return value


def time_step(text: str) -> int | str:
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


def seed_value(text: str) -> int:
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


def command_parser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser:
    """The subcommand's own parser (its usage line is the one to show), else ``parser``."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            return action.choices[command]
    return parser


def add_grid_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the grid runner (`nsp_env.experiments.sweep`)."""
    p.add_argument(
        "--workers",
        type=positive_int,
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
