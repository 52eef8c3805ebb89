"""The commands of the ``phasefilter`` command line, one function each.

Each takes the parsed arguments and returns the exit status; heavy modules are imported
inside the command that needs them, so ``phasefilter --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from phasefilter.io.session import Session


class UsageError(ValueError):
    """A command-line argument that does not make sense (reported in one line)."""


def load_session(name: str) -> Session:
    """A session file: ``.csv`` (Session.to_csv) or ``.npz`` (Session.save)."""
    from phasefilter.io.session import Session

    path = Path(name)
    return Session.from_csv(path) if path.suffix == ".csv" else Session.load(path)


def demo(args: argparse.Namespace) -> int:
    """``phasefilter demo``: the simulated arm (or --toy) end to end, with pictures."""
    from phasefilter.cli import demo as demos

    if args.fraction is not None and not args.toy:
        raise UsageError("--fraction applies to the --toy demo only")
    if args.fraction is None:
        args.fraction = 0.25
    if args.toy:
        demos.run_toy_demo(out=args.out, seed=args.seed, fraction=args.fraction)
    else:
        demos.run_sim_demo(out=args.out, seed=args.seed, method=args.method)
    return 0


def smooth(args: argparse.Namespace) -> int:
    """``phasefilter smooth``: a recorded session smoothed (GTSAM), saved with a figure."""
    from phasefilter.inference.run import filter_session
    from phasefilter.inference.smoother import smooth as smooth_session
    from phasefilter.model.library import TaskLibrary
    from phasefilter.plotting import _pyplot, plot_smoothing

    session = load_session(args.session)
    library = TaskLibrary.load(args.library)
    options = {} if args.onset_std is None else {"onset_std": args.onset_std}
    forward = filter_session(library, session, "kalman", **options)
    result = smooth_session(
        library, forward, args.method, lag=args.lag, timing=args.timing, progress=True, **options
    )
    out = Path(args.out)
    written = result.save(out)
    figure = plot_smoothing(result, forward)
    picture = written.with_suffix(".png")
    figure.savefig(picture, dpi=100)
    _pyplot().close(figure)
    print(result)
    z_end = result.phase(session.duration)
    print(
        f"phase at the last sample {z_end.value:.3f} +- {z_end.std:.3f}; "
        f"wrote {written} and {picture}"
    )
    return 0


def train(args: argparse.Namespace) -> int:
    """``phasefilter train``: a task library from a demonstration CSV."""
    from phasefilter.io.demonstrations import read_demonstrations
    from phasefilter.model.library import TaskLibrary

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


def recognize(args: argparse.Namespace) -> int:
    """``phasefilter recognize``: task, speed and final robot pose from a partial session."""
    from phasefilter.model.library import TaskLibrary

    library = TaskLibrary.load(args.library)
    session = load_session(args.observations)
    rec = library.recognize(session.t, session.y, obs_noise=args.obs_noise)
    for name, p in rec.probabilities.items():
        post = rec.alpha_posterior(name)
        print(f"{name:24s} p = {p:.3f}   alpha = {post.mean:.3f} ± {post.std:.3f}")
    end = rec.final_pose()
    print(
        f"most probable: {rec.task}; predicted final robot pose: {np.round(end.robot.mean[0], 4)}"
    )
    return 0


def filter_(args: argparse.Namespace) -> int:
    """``phasefilter filter``: a session replayed through the online filter; beliefs CSV, figure."""
    from tqdm import tqdm

    from phasefilter.inference.online import OnlineFilter
    from phasefilter.inference.run import check_session
    from phasefilter.model.library import TaskLibrary
    from phasefilter.plotting import _pyplot, plot_timeline

    library = TaskLibrary.load(args.library)
    session = load_session(args.session)
    check_session(library, session)
    online = OnlineFilter(library, args.method, record=True, obs_noise=args.obs_noise)
    robot = []
    for t, y in tqdm(zip(session.t, session.y, strict=True), total=session.t.size, unit="sample"):
        belief = online.update(t, y)
        if args.mcap:
            robot.append(online.predict_robot_mean(np.array([t]))[0])
    history = online.history()
    out = Path(args.out)
    table = history.to_csv(out.with_suffix(".csv"))
    best = np.argmax(history.probabilities, axis=1)
    phase = history.phase[np.arange(best.size), best]
    axes = plot_timeline(history.t, history.probabilities, history.names, phase)
    picture = out.with_suffix(".png")
    axes[0].figure.savefig(picture, dpi=100)
    _pyplot().close(axes[0].figure)
    print(belief)
    print(f"wrote {table} and {picture}")
    if args.mcap:
        from phasefilter.io.formats import write_beliefs_mcap

        print(f"wrote {write_beliefs_mcap(out.with_suffix('.mcap'), history, np.array(robot))}")
    return 0


def simulate(args: argparse.Namespace) -> int:
    """``phasefilter simulate``: a seeded demonstration CSV of the toy tasks."""
    from phasefilter.io.demonstrations import write_demonstrations
    from phasefilter.sim.synthetic import make_toy_dataset

    data = make_toy_dataset(np.random.default_rng(args.seed))
    written = write_demonstrations(args.out, data)
    counts = ", ".join(f"{name}: {len(d)}" for name, d in data.items())
    print(f"wrote {written} ({counts} demonstrations)")
    return 0


def experiment(args: argparse.Namespace) -> int:
    """``phasefilter experiment``: one of the scripts in experiments/ (a clone only)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    folder = root / "experiments"
    if not (folder / "__init__.py").is_file():
        raise FileNotFoundError(
            "The experiments folder comes with a clone of the repository, not with the package"
        )
    names = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))
    if args.name not in names:
        raise UsageError(f"Unknown experiment {args.name!r}; choose from {', '.join(names)}")
    command = [sys.executable, "-m", f"experiments.{args.name}", *args.args]
    return subprocess.run(command, cwd=root, check=False).returncode
