"""Argument types and option groups shared by the subcommands of ``nsp-env``."""

from __future__ import annotations

import argparse
import math


def _checked(text: str, convert, what: str, ok, bound: str):
    """``convert(text)``, or argparse's error naming ``what`` was expected; then the error
    ``bound`` unless ``ok(value)``."""
    try:
        value = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not ok(value):
        raise argparse.ArgumentTypeError(f"expected {bound}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    return _checked(text, int, "a positive integer", lambda v: v >= 1, "a positive integer")


def positive_float(text: str) -> float:
    """A finite number > 0."""
    return _checked(
        text, float, "a positive number", lambda v: v > 0 and math.isfinite(v),
        "a positive finite number",
    )  # fmt: skip


def time_step(text: str) -> int | str:
    """A time step of a video on the 2.5 fps grid, an integer >= 0 (or "busiest")."""
    if text == "busiest":
        return text
    return _checked(
        text, int, "a time step (an integer >= 0, 0.4 s units)", lambda v: v >= 0,
        "a time step >= 0",
    )  # fmt: skip


def seed_value(text: str) -> int:
    """A random seed: an integer 0 <= seed < 2**63 (torch.Generator's range)."""
    return _checked(
        text, int, "a seed (an integer >= 0)", lambda v: 0 <= v < 2**63,
        "a seed 0 <= seed < 2**63",
    )  # fmt: skip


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
