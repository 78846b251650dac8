"""The examples' ``--smoke`` flag: a tiny budget for tests and CI, explicit options winning."""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from typing import Any


def parse_with_smoke(
    parser: argparse.ArgumentParser, argv: Sequence[str] | None, smoke: Mapping[str, Any]
) -> argparse.Namespace:
    """Add ``--smoke`` to ``parser`` and parse ``argv``.

    With ``--smoke`` the defaults become ``smoke`` (option dest -> value), so a run takes
    seconds; options given explicitly still win. Without it the defaults are the documented run.
    """
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="a quick run for tests and CI (seconds, not a result): "
        + ", ".join(f"--{k.replace('_', '-')} {v}" for k, v in smoke.items())
        + "; options given explicitly still win",
    )
    args = parser.parse_args(argv)
    if args.smoke:
        parser.set_defaults(**smoke)
        args = parser.parse_args(argv)
    return args
