"""The ``phasefilter`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def _demo(args: argparse.Namespace) -> int:
    from phasefilter import demo

    if args.toy:
        demo.run_toy_demo(out=args.out, seed=args.seed, fraction=args.fraction)
    else:
        demo.run_sim_demo(out=args.out, seed=args.seed, method=args.method)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the ``phasefilter`` command."""
    parser = argparse.ArgumentParser(prog="phasefilter", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo", help="simulated assembly: the arm hands over while the person still moves"
    )
    demo.add_argument("--out", default="demo-output", help="folder for the pictures")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--method", choices=("grid", "kalman"), default="grid")
    demo.add_argument(
        "--toy",
        action="store_true",
        help="pure-numpy demo instead: recognise from part of a trial, plot robot bands",
    )
    demo.add_argument(
        "--fraction", type=float, default=0.25, help="observed fraction of the trial (--toy)"
    )
    demo.set_defaults(func=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
