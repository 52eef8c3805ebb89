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


def _smooth(args: argparse.Namespace) -> int:
    from pathlib import Path

    from phasefilter.online import filter_session
    from phasefilter.plotting import _pyplot, plot_smoothing
    from phasefilter.session import Session
    from phasefilter.smoother import smooth
    from phasefilter.tasks import TaskLibrary

    path = Path(args.session)
    session = Session.from_csv(path) if path.suffix == ".csv" else Session.load(path)
    library = TaskLibrary.load(args.library)
    options = {} if args.onset_std is None else {"onset_std": args.onset_std}
    result = smooth(
        library, session, args.method, lag=args.lag, timing=args.timing, progress=True, **options
    )
    out = Path(args.out)
    written = result.save(out)
    figure = plot_smoothing(result, filter_session(library, session, "kalman", **options))
    picture = written.with_suffix(".png")
    figure.savefig(picture, dpi=100)
    _pyplot().close(figure)
    print(result)
    z_end, std_end = result.phase(session.duration)
    print(
        f"phase at the last sample {z_end[0]:.3f} +- {std_end[0]:.3f}; "
        f"wrote {written} and {picture}"
    )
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
    sm = sub.add_parser(
        "smooth",
        help="smooth a recorded session (.npz or .csv): task, phase band, robot trajectory",
    )
    sm.add_argument("session", help="session file (Session.save .npz or Session.to_csv .csv)")
    sm.add_argument("--library", required=True, help="task library file (TaskLibrary.save)")
    sm.add_argument("-o", "--out", required=True, help="result file (.npz); a .png beside it")
    sm.add_argument("--method", choices=("batch", "fixed-lag"), default="batch")
    sm.add_argument("--lag", type=float, default=1.0, help="fixed-lag window (s)")
    sm.add_argument("--timing", choices=("variable", "constant"), default="variable")
    sm.add_argument("--onset-std", type=float, default=None, help="prior std of the phase at t = 0")
    sm.set_defaults(func=_smooth)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
