"""The ``nsp-env`` command: one entry point, a subcommand per job (``nsp-env --help``), one
module per subcommand."""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from nsp_env.cli import (
    benchmark,
    demo,
    density,
    evaluate,
    export,
    navbench,
    realism,
    scenes,
    train,
)
from nsp_env.cli.arguments import command_parser, positive_int

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``nsp-env`` with all its subcommands."""
    parser = argparse.ArgumentParser(
        prog="nsp-env",
        description="A crowd environment driven by Neural Social Physics (NSP-SFM).",
    )
    parser.add_argument(
        "--threads", type=positive_int, default=2, help="torch CPU threads (default 2)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    demo.add_parser(sub)
    scenes.add_parser(sub)
    train.add_parser(sub)
    evaluate.add_parser(sub)
    export.add_parser(sub)
    density.add_parser(sub)
    benchmark.add_parser(sub)
    navbench.add_parser(sub)
    realism.add_parser(sub)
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
    subcommand = command_parser(parser, args.command)
    data = getattr(args, "data", None)
    if data is not None and not Path(data).is_dir():
        subcommand.error(
            f"argument --data: {data} is not a folder; pass the dataset root (the folder "
            "holding sdd/ and eth_ucy/) or leave --data out to use NSP_DATA"
        )
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError, RuntimeError) as err:
        # Errors raised on purpose carry a message for the user; no traceback.
        subcommand.error(cli_message(str(err)))


def cli_message(message: str) -> str:
    """A library error's message in the command's words: the Python API's ``root=...`` is the
    command's ``--data DIR`` (the messages are shared; only the name of the option differs)."""
    return message.replace("pass root=...", "pass --data DIR").replace(
        "(or pass root=...)", "(or pass --data DIR)"
    )
