"""The ``phasefilter`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def _demo(args: argparse.Namespace) -> int:
    from phasefilter.demo import run_toy_demo

    run_toy_demo(out=args.out, seed=args.seed, fraction=args.fraction)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the ``phasefilter`` command."""
    parser = argparse.ArgumentParser(prog="phasefilter", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="fit a task library, recognise a held-out trial, plot")
    demo.add_argument("--out", default="demo-output", help="folder for the figures")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--fraction", type=float, default=0.25, help="observed fraction of the trial")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
