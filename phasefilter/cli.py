"""The phasefilter command line: demo, train, recognize, smooth.

Every command prints a one-line message and exits with status 2 on bad input, a missing
file or a missing optional dependency (no traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from phasefilter.session import Session


class UsageError(ValueError):
    """A command-line argument that does not make sense (reported in one line)."""


def _load_session(name: str) -> Session:
    """A session file: ``.csv`` (Session.to_csv) or ``.npz`` (Session.save)."""
    from phasefilter.session import Session

    path = Path(name)
    return Session.from_csv(path) if path.suffix == ".csv" else Session.load(path)


def _add_library_and_noise(parser: argparse.ArgumentParser, noise_help: str | None) -> None:
    """The ``--library`` option (and ``--obs-noise`` when ``noise_help``) of a command."""
    parser.add_argument("--library", required=True, help="task library file (phasefilter train)")
    if noise_help:
        parser.add_argument("--obs-noise", type=float, default=None, help=noise_help)


def _demo(args: argparse.Namespace) -> int:
    from phasefilter import demo

    if args.fraction is not None and not args.toy:
        raise UsageError("--fraction applies to the --toy demo only")
    if args.fraction is None:
        args.fraction = 0.25
    if args.toy:
        demo.run_toy_demo(out=args.out, seed=args.seed, fraction=args.fraction)
    else:
        demo.run_sim_demo(out=args.out, seed=args.seed, method=args.method)
    return 0


def _smooth(args: argparse.Namespace) -> int:
    from phasefilter.online import filter_session
    from phasefilter.plotting import _pyplot, plot_smoothing
    from phasefilter.smoother import smooth
    from phasefilter.tasks import TaskLibrary

    session = _load_session(args.session)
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


def _train(args: argparse.Namespace) -> int:
    from phasefilter.datasets import read_demonstrations
    from phasefilter.tasks import TaskLibrary

    data = read_demonstrations(args.data)
    options: dict = {"n_basis": args.n_basis, "phase": args.phase}
    if args.obs_noise is not None:
        options["obs_noise"] = args.obs_noise
    library = TaskLibrary.fit(data, **options)
    written = library.save(args.out)
    for name, model in library.items():
        print(f"{name}: {len(data[name])} demos, {model!r}")
    noise = library[library.names[0]].info["sensor_std"]
    print(f"sensor noise {', '.join(f'{s:.4g}' for s in noise)}; wrote {written}")
    return 0


def _recognize(args: argparse.Namespace) -> int:
    from phasefilter.tasks import TaskLibrary

    library = TaskLibrary.load(args.library)
    session = _load_session(args.observations)
    rec = library.recognize(session.t, session.y, obs_noise=args.obs_noise)
    for name, p in rec.probabilities.items():
        post = rec.phase_posterior(name)
        print(f"{name:24s} p = {p:.3f}   alpha = {post.mean:.3f} ± {post.std:.3f}")
    model = library[rec.task]
    end = model.final_pose(rec.weight_posterior(average=True))
    print(
        f"most probable: {rec.task}; predicted final robot pose: {np.round(end.robot.mean[0], 4)}"
    )
    return 0


def _filter(args: argparse.Namespace) -> int:
    import csv
    import io as stdio

    from tqdm import tqdm

    from phasefilter.io import atomic_write
    from phasefilter.online import OnlineFilter, check_session
    from phasefilter.plotting import _pyplot, plot_timeline
    from phasefilter.tasks import TaskLibrary

    library = TaskLibrary.load(args.library)
    session = _load_session(args.session)
    check_session(library, session)
    online = OnlineFilter(library, args.method, record=True, obs_noise=args.obs_noise)
    robot = []
    for t, y in tqdm(zip(session.t, session.y, strict=True), total=session.t.size, unit="sample"):
        belief = online.update(t, y)
        if args.mcap:
            robot.append(online.predict_robot_mean(np.array([t]))[0])
    history = online.history()
    out = Path(args.out)
    text = stdio.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    names = list(history.names)
    writer.writerow(
        ["t"]
        + [f"p_{n}" for n in names]
        + [f"{q}_{n}" for n in names for q in ("phase", "phase_std", "alpha", "alpha_std")]
    )
    for j in range(history.t.size):
        row = [history.t[j], *history.probabilities[j]]
        for k in range(len(names)):
            row += [history.phase[j, k], history.phase_std[j, k]]
            row += [history.alpha[j, k], history.alpha_std[j, k]]
        writer.writerow([f"{v:.6g}" for v in row])
    data = text.getvalue().encode("utf-8")
    table = atomic_write(out.with_suffix(".csv"), lambda handle: handle.write(data))
    best = np.argmax(history.probabilities, axis=1)
    phase = history.phase[np.arange(best.size), best]
    axes = plot_timeline(history.t, history.probabilities, history.names, phase)
    picture = out.with_suffix(".png")
    axes[0].figure.savefig(picture, dpi=100)
    _pyplot().close(axes[0].figure)
    print(belief)
    print(f"wrote {table} and {picture}")
    if args.mcap:
        from phasefilter.formats import write_beliefs_mcap

        print(f"wrote {write_beliefs_mcap(out.with_suffix('.mcap'), history, np.array(robot))}")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from phasefilter.datasets import write_demonstrations
    from phasefilter.sim.synthetic import make_toy_dataset

    data = make_toy_dataset(np.random.default_rng(args.seed))
    written = write_demonstrations(args.out, data)
    counts = ", ".join(f"{name}: {len(d)}" for name, d in data.items())
    print(f"wrote {written} ({counts} demonstrations)")
    return 0


def _experiment(args: argparse.Namespace) -> int:
    import runpy

    folder = Path(__file__).resolve().parents[1] / "experiments"
    if not folder.is_dir():
        raise FileNotFoundError(
            "The experiments folder comes with a clone of the repository, not with the package"
        )
    names = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))
    if args.name not in names:
        raise UsageError(f"Unknown experiment {args.name!r}; choose from {', '.join(names)}")
    script = folder / f"{args.name}.py"
    saved = sys.argv
    sys.argv = [str(script), *args.args]
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = saved
    return 0


EXAMPLES = {
    "demo": "example: phasefilter demo --toy --fraction 0.3 --out demo-output",
    "train": "example: phasefilter train demos.csv -o library.npz   (layout: phasefilter.datasets)",
    "recognize": "example: phasefilter recognize partial.csv --library library.npz",
    "smooth": "example: phasefilter smooth session.csv --library library.npz -o smoothed",
    "filter": "example: phasefilter filter session.csv --library library.npz -o beliefs",
    "simulate": "example: phasefilter simulate -o demos.csv --seed 3",
    "experiment": "example: phasefilter experiment calibration --quick --n-jobs 2",
}


def _command(sub: Any, name: str, func: Any, help: str) -> argparse.ArgumentParser:  # noqa: A002
    """A subcommand with its help line, the example under its --help, and its function."""
    parser = sub.add_parser(name, help=help, epilog=EXAMPLES[name])
    parser.set_defaults(func=func)
    return parser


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
        sub, "demo", _demo, "simulated assembly: the arm hands over while the person still moves"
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
        "--fraction", type=float, default=None, help="observed fraction of the trial (--toy; 0.25)"
    )
    tr = _command(
        sub,
        "train",
        _train,
        "fit a task library from a CSV of demonstrations (task,demo,t,human_*,robot_*)",
    )
    tr.add_argument("data", help="CSV file of demonstrations (see phasefilter.datasets)")
    tr.add_argument("-o", "--out", required=True, help="library file to write (.npz)")
    tr.add_argument("--n-basis", type=int, default=20, help="basis functions per DoF")
    tr.add_argument("--phase", choices=("linear", "aligned"), default="linear")
    tr.add_argument(
        "--obs-noise", type=float, default=None, help="sensor noise std (DoF units); default auto"
    )
    rc = _command(
        sub,
        "recognize",
        _recognize,
        "recognise the task and speed from one partial observation (.csv or .npz session)",
    )
    rc.add_argument("observations", help="session file: t (s since onset), human_* (NaN = unseen)")
    _add_library_and_noise(rc, "sensor noise std of these data")
    fl = _command(
        sub,
        "filter",
        _filter,
        "replay a session through the online filter: beliefs table (.csv) and figure",
    )
    fl.add_argument("session", help="session file (.csv or .npz)")
    _add_library_and_noise(fl, "sensor noise std of the stream")
    fl.add_argument("-o", "--out", required=True, help="output name: writes OUT.csv and OUT.png")
    fl.add_argument("--method", choices=("grid", "kalman"), default="grid")
    fl.add_argument(
        "--mcap",
        action="store_true",
        help="also write OUT.mcap (beliefs and predicted robot joints, JSON; opens in Foxglove)",
    )
    si = _command(
        sub,
        "simulate",
        _simulate,
        "write a seeded synthetic demonstration dataset (3 tasks) as a CSV",
    )
    si.add_argument("-o", "--out", required=True, help="CSV file to write")
    si.add_argument("--seed", type=int, default=0)
    ex = _command(
        sub,
        "experiment",
        _experiment,
        "run one of the scripts in experiments/ (from a clone of the repository)",
    )
    ex.add_argument("name", help="script name without .py, e.g. calibration, nuisi, fig5_handover")
    ex.add_argument("args", nargs=argparse.REMAINDER, help="the script's own arguments")
    sm = _command(
        sub,
        "smooth",
        _smooth,
        "smooth a recorded session (.npz or .csv): task, phase band, robot trajectory",
    )
    sm.add_argument("session", help="session file (Session.save .npz or Session.to_csv .csv)")
    _add_library_and_noise(sm, None)
    sm.add_argument("-o", "--out", required=True, help="result file (.npz); a .png beside it")
    sm.add_argument("--method", choices=("batch", "fixed-lag"), default="batch")
    sm.add_argument("--lag", type=float, default=1.0, help="fixed-lag window (s)")
    sm.add_argument("--timing", choices=("variable", "constant"), default="variable")
    sm.add_argument("--onset-std", type=float, default=None, help="prior std of the phase at t = 0")
    return parser


EXTRAS = {"pybullet": "sim", "gtsam": "smooth", "PIL": "sim", "mcap": "formats", "c3d": "formats"}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 with a one-line message on errors)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ModuleNotFoundError as exc:
        extra = EXTRAS.get((exc.name or "").split(".")[0])
        hint = f'; install it with pip install "phasefilter[{extra}]"' if extra else ""
        print(f"phasefilter {args.command}: missing module {exc.name!r}{hint}", file=sys.stderr)
    except (ValueError, TypeError, OSError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"phasefilter {args.command}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
