"""The phasefilter command line: the parser and ``main`` (the commands: :mod:`.commands`).

Every command prints a one-line message and exits with status 2 on bad input, a missing
file or a missing optional dependency (no traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from phasefilter.cli import commands, live
from phasefilter.cli.commands import UsageError  # noqa: F401  (re-exported)
from phasefilter.inference import DEFAULT_METHOD, estimator_names


def _add_no_verify(parser: argparse.ArgumentParser) -> None:
    """``--no-verify``: load .npz files without checksums (once per parser)."""
    if "--no-verify" not in parser._option_string_actions:
        parser.add_argument(
            "--no-verify",
            action="store_true",
            help="load .npz files that carry no checksums (written elsewhere, or by an older "
            "phasefilter) unverified, with a warning",
        )


def _add_library_and_noise(parser: argparse.ArgumentParser, noise_help: str | None) -> None:
    """The ``--library`` option (and ``--obs-noise`` when ``noise_help``) of a command."""
    parser.add_argument("--library", required=True, help="task library file (phasefilter train)")
    _add_no_verify(parser)
    if noise_help:
        parser.add_argument("--obs-noise", type=float, default=None, help=noise_help)


def _add_session(parser: argparse.ArgumentParser, name: str = "session") -> None:
    """A session argument of any readable kind, with the options C3D and MCAP files need."""
    parser.add_argument(
        name,
        help="session: .csv / .npz (phasefilter), .c3d (with --marker) or .mcap (with --topic); "
        "times in s since the onset",
    )
    _add_session_options(parser)


def _add_session_options(parser: argparse.ArgumentParser) -> None:
    """``--marker`` (C3D) and ``--topic`` (MCAP): what to read from a session file."""
    parser.add_argument("--marker", default=None, help="C3D marker to read (a .c3d session)")
    parser.add_argument("--topic", default=None, help="MCAP topic of positions (a .mcap session)")
    _add_no_verify(parser)


def _add_grid(parser: argparse.ArgumentParser) -> None:
    """The alpha grid's size and widening (what the grid-edge warning recommends)."""
    parser.add_argument("--n-alpha", type=int, default=None, help="alpha grid size (default 35)")
    parser.add_argument(
        "--widen", type=float, default=None, help="alpha grid widening (default 1.5)"
    )
    parser.add_argument(
        "--reach",
        type=float,
        default=None,
        help="alpha grid tails out to REACH x slower / faster than every demo (default 1: none)",
    )
    parser.add_argument(
        "--spacing",
        choices=("log", "quantile"),
        default=None,
        help="alpha grid layout: evenly in log alpha (default) or the paper's prior quantiles",
    )


def _add_onset_step(parser: argparse.ArgumentParser) -> None:
    """The latent onset of the grid and the mixture (an online filter's option)."""
    parser.add_argument(
        "--onset-step",
        type=float,
        default=None,
        help="grid and mixture: onset lattice step (s) for a stream that may start at rest "
        "(default: grid 0.1, mixture 0.3); 0: the clock starts at the movement's onset (the "
        "paper's grid)",
    )


def _add_force(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--force", action="store_true", help="replace existing output files (never an input)"
    )


EXAMPLES = {
    "demo": "example: phasefilter demo --toy --fraction 0.3 --out demo-output",
    "train": (
        "example: phasefilter train demos.csv -o library.npz "
        "(layout: phasefilter.io.demonstrations)"
    ),
    "recognize": "example: phasefilter recognize partial.csv --library library.npz",
    "smooth": "example: phasefilter smooth session.csv --library library.npz -o smoothed",
    "filter": "example: phasefilter filter session.csv --library library.npz -o beliefs",
    "simulate": "example: phasefilter simulate -o demos.csv --seed 3",
    "experiment": "example: phasefilter experiment calibration --quick --n-jobs 2",
    "serve": (
        "example: phasefilter serve --library library.npz --input lsl:mocap --record rec "
        "--foxglove (see make live)"
    ),
    "stream": "example: phasefilter stream --toy --name phasefilter-sim --markers sim-markers",
}


def _coupling(text: str) -> float | str:
    """``--coupling``: "auto" or a number in [0, 1] (the fit checks the range)."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'auto' or a number in [0, 1], got {text!r}"
        ) from None


def _command(sub: Any, name: str, func: Any, help: str) -> argparse.ArgumentParser:
    """A subcommand with its help line, the example under its --help, and its function."""
    parser = sub.add_parser(name, help=help, epilog=EXAMPLES[name])
    parser.set_defaults(func=func)
    return parser


#: ``phasefilter smooth --method`` (the smoother's ``METHODS``; a test keeps them equal).
SMOOTH_METHODS = ("batch", "iterated", "fixed-lag")


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the ``phasefilter`` command."""
    from phasefilter import __version__

    parser = argparse.ArgumentParser(
        prog="phasefilter",
        description="Interaction ProMPs with phase estimation: recognise the task, the phase "
        "and the robot trajectory from a person's partial motion.",
    )
    parser.add_argument("--version", action="version", version=f"phasefilter {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = _command(
        sub,
        "demo",
        commands.demo,
        "simulated assembly: the arm hands over while the person still moves",
    )
    demo.add_argument("--out", default="demo-output", help="folder for the pictures")
    _add_force(demo)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--method", choices=estimator_names(), default=DEFAULT_METHOD)
    demo.add_argument(
        "--toy",
        action="store_true",
        help="pure-numpy demo instead: recognise from part of a trial, plot robot bands",
    )
    demo.add_argument(
        "--fraction", type=float, default=None, help="observed fraction of the trial (--toy; 0.25)"
    )
    tr = _command(
        sub,
        "train",
        commands.train,
        "fit a task library from a CSV of demonstrations (task,demo,t,human_*,robot_*)",
    )
    tr.add_argument("data", help="CSV file of demonstrations (see phasefilter.io.demonstrations)")
    tr.add_argument("-o", "--out", required=True, help="library file to write (.npz)")
    _add_force(tr)
    tr.add_argument("--n-basis", type=int, default=20, help="basis functions per DoF")
    tr.add_argument("--phase", choices=("linear", "aligned"), default="linear")
    tr.add_argument(
        "--obs-noise", type=float, default=None, help="sensor noise std (DoF units); default auto"
    )
    tr.add_argument(
        "--noise-time",
        type=float,
        default=None,
        help="correlation time of the residuals (s; 0: independent samples); default auto",
    )
    tr.add_argument(
        "--coupling",
        type=_coupling,
        default=None,
        help="how far the observed human moves the robot forecast (0: the prior's; 1, the "
        "default: full conditioning; auto: chosen on held-out demos)",
    )
    tr.add_argument(
        "--trim-onset",
        action="store_true",
        help="cut each demo to its detected onset (what phasefilter serve's onset detection needs)",
    )
    rc = _command(
        sub,
        "recognize",
        commands.recognize,
        "recognise the task and speed from one partial observation (.csv or .npz session)",
    )
    _add_session(rc, "observations")
    _add_library_and_noise(rc, "sensor noise std of these data")
    _add_grid(rc)
    fl = _command(
        sub,
        "filter",
        commands.filter_,
        "replay a session through the online filter: beliefs table (.csv) and figure",
    )
    _add_session(fl)
    _add_library_and_noise(fl, "sensor noise std of the stream")
    fl.add_argument("-o", "--out", required=True, help="output name: writes OUT.csv and OUT.png")
    _add_force(fl)
    _add_grid(fl)
    _add_onset_step(fl)
    fl.add_argument("--method", choices=estimator_names(), default=DEFAULT_METHOD)
    fl.add_argument(
        "--mcap",
        action="store_true",
        help="also write OUT.mcap (beliefs and predicted robot joints, JSON; opens in Foxglove)",
    )
    si = _command(
        sub,
        "simulate",
        commands.simulate,
        "write a seeded synthetic demonstration dataset (3 tasks) as a CSV",
    )
    si.add_argument("-o", "--out", required=True, help="CSV file to write")
    _add_force(si)
    si.add_argument("--seed", type=int, default=0)
    ex = _command(
        sub,
        "experiment",
        commands.experiment,
        "run one of the scripts in experiments/ (from a clone of the repository)",
    )
    ex.add_argument("name", help="script name without .py, e.g. calibration, nuisi, fig5_handover")
    ex.add_argument("args", nargs=argparse.REMAINDER, help="the script's own arguments")
    sm = _command(
        sub,
        "smooth",
        commands.smooth,
        "smooth a recorded session (.npz or .csv): task, phase band, robot trajectory",
    )
    _add_session(sm)
    _add_library_and_noise(sm, None)
    sm.add_argument("-o", "--out", required=True, help="output name: writes OUT.npz and OUT.png")
    _add_force(sm)
    sm.add_argument(
        "--method",
        choices=SMOOTH_METHODS,
        default="batch",
        help="batch: gtsam's Levenberg-Marquardt; iterated: the iterated extended Kalman "
        "smoother (same posterior, no gtsam); fixed-lag: as known lag seconds later",
    )
    sm.add_argument("--lag", type=float, default=1.0, help="fixed-lag window (s)")
    sm.add_argument("--timing", choices=("variable", "constant"), default="variable")
    sm.add_argument("--onset-std", type=float, default=None, help="prior std of the phase at t = 0")
    _add_live(sub)
    return parser


def _add_live(sub: Any) -> None:
    """``serve`` and ``stream`` (:mod:`phasefilter.cli.live`)."""
    sv = _command(
        sub,
        "serve",
        live.serve,
        "live: an LSL stream in; beliefs and robot commands out (LSL, Foxglove, MCAP, recording)",
    )
    sv.add_argument("--library", required=True, help="task library file (phasefilter train)")
    sv.add_argument(
        "--max-lag",
        type=float,
        default=None,
        help="seconds behind the stream beyond which samples are answered with the latest "
        "belief instead of filtered (a stream faster than the service keeps a bounded lag; "
        "default: filter every sample and report the lag)",
    )
    _add_no_verify(sv)
    sv.add_argument(
        "--input",
        required=True,
        help="lsl:NAME_OR_TYPE (an LSL stream), or a session file replayed at its real rate",
    )
    _add_session_options(sv)
    sv.add_argument("--markers", default=None, help="LSL marker stream: a marker starts a trial")
    sv.add_argument("--method", choices=estimator_names(), default=DEFAULT_METHOD)
    _add_grid(sv)
    _add_onset_step(sv)
    sv.add_argument("--obs-noise", type=float, default=None, help="sensor noise std of the stream")
    sv.add_argument("--onset", choices=("detect", "first"), default="detect")
    sv.add_argument(
        "--onset-threshold", type=float, default=None, help="DoF units; default: the library's"
    )
    sv.add_argument("--horizon", type=float, default=0.2, help="robot command horizon (s)")
    sv.add_argument("--steps", type=int, default=10, help="robot command steps over the horizon")
    sv.add_argument(
        "--lsl-prefix",
        default="phasefilter",
        help="outlets PREFIX-belief and PREFIX-robot ('' for none)",
    )
    sv.add_argument("--record", default=None, help="folder for the crash-safe recording")
    sv.add_argument("--mcap", default=None, help="MCAP file for the beliefs (a new file)")
    sv.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=8765,
        default=None,
        help="Foxglove WebSocket server on this port (default 8765)",
    )
    sv.add_argument(
        "--units", default=None, help="unit of the library's DoFs (checked if declared)"
    )
    sv.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    sv.add_argument("--max-samples", type=int, default=None, help="stop after this many samples")
    sv.add_argument("--connect-timeout", type=float, default=10.0, help="seconds to wait for it")
    st = _command(
        sub,
        "stream",
        live.stream,
        "live: play a session (or seeded toy trials) into an LSL stream at its real rate",
    )
    st.add_argument("session", nargs="?", default=None, help="session file (.csv/.npz/.c3d/.mcap)")
    _add_session_options(st)
    st.add_argument("--toy", action="store_true", help="seeded noisy toy trials of every task")
    st.add_argument("--seed", type=int, default=0)
    st.add_argument("--name", default=live.SIM_STREAM, help="LSL stream name")
    st.add_argument("--markers", default=None, help="also an LSL marker stream of this name")
    st.add_argument("--rest", type=float, default=1.0, help="seconds at rest before each trial")
    st.add_argument("--loops", type=int, default=1, help="times to play it (0: until stopped)")
    st.add_argument("--wait", type=float, default=10.0, help="seconds to wait for a consumer")
    st.add_argument("--unit", default=None, help="unit to declare for the channels (e.g. m)")


EXTRAS = {
    "pybullet": "sim",
    "gtsam": "smooth",
    "PIL": "sim",
    "mcap": "formats",
    "c3d": "formats",
    "pylsl": "live",
    "foxglove": "live",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 with a one-line message on errors)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ModuleNotFoundError as exc:
        extra = EXTRAS.get((exc.name or "").split(".")[0])
        hint = f'; install it with pip install "phasefilter[{extra}]"' if extra else ""
        print(f"phasefilter {args.command}: missing module {exc.name!r}{hint}", file=sys.stderr)
    except (ValueError, TypeError, OSError, TimeoutError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"phasefilter {args.command}: error: {message}", file=sys.stderr)
    except KeyboardInterrupt:  # Ctrl-C before a command installs its own handling
        print(f"phasefilter {args.command}: interrupted", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
