"""The commands of the ``phasefilter`` command line, one function each.

Each takes the parsed arguments and returns the exit status; heavy modules are imported
inside the command that needs them, so ``phasefilter --help`` stays fast. What ``-o`` means
and when a file is replaced: :mod:`phasefilter.cli.paths`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from phasefilter.cli.paths import (
    DEMO_MARKER,
    UsageError,
    check_demo_folder,
    check_outputs,
    input_file,
    output_files,
    verify,
)

if TYPE_CHECKING:
    from phasefilter.io.session import Session

#: Session files the commands read, by suffix.
SESSION_SUFFIXES = (".csv", ".npz", ".c3d", ".mcap")


def load_session(args: argparse.Namespace, name: str) -> Session:
    """The session file ``name``: CSV, npz, C3D (``--marker``) or MCAP (``--topic``)."""
    from phasefilter.io.session import Session

    path = input_file(name, "session")
    suffix = path.suffix.lower()
    marker, topic = getattr(args, "marker", None), getattr(args, "topic", None)
    if suffix not in SESSION_SUFFIXES:
        raise UsageError(
            f"expected a session file ending in {', '.join(SESSION_SUFFIXES)}, got {path.name}"
        )
    if (marker is not None) != (suffix == ".c3d"):
        raise UsageError("--marker NAME goes with a .c3d session (the marker to read), only")
    if (topic is not None) != (suffix == ".mcap"):
        raise UsageError("--topic TOPIC goes with a .mcap session (the positions to read), only")
    if suffix == ".csv":
        return Session.from_csv(path)
    if suffix == ".c3d":
        from phasefilter.io.formats import read_c3d_marker

        t, xyz = read_c3d_marker(path, marker)
        return Session(t, xyz, {"source": str(path), "marker": marker})
    if suffix == ".mcap":
        from phasefilter.io.formats import read_mcap_positions

        return read_mcap_positions(path, topic)
    return Session.load(path, verify=verify(args))


def grid_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--n-alpha`` / ``--widen`` / ``--reach`` / ``--spacing`` as estimator options (if given)."""
    keys = ("n_alpha", "widen", "reach", "spacing")
    options = {key: getattr(args, key, None) for key in keys}
    return {key: value for key, value in options.items() if value is not None}


def demo(args: argparse.Namespace) -> int:
    """``phasefilter demo``: the simulated arm (or --toy) end to end, with pictures."""
    from phasefilter.cli import demo as demos

    if args.fraction is not None and not args.toy:
        raise UsageError("--fraction applies to the --toy demo only")
    if args.fraction is None:
        args.fraction = 0.25
    folder = Path(args.out)
    check_demo_folder(folder, args.force)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / DEMO_MARKER).write_text("phasefilter demo output; a later demo may replace it\n")
    if args.toy:
        demos.run_toy_demo(out=args.out, seed=args.seed, fraction=args.fraction)
    else:
        demos.run_sim_demo(out=args.out, seed=args.seed, method=args.method)
    return 0


def smooth(args: argparse.Namespace) -> int:
    """``phasefilter smooth``: a recorded session smoothed (GTSAM), saved with a figure."""
    from phasefilter.inference.run import filter_session
    from phasefilter.inference.smoother import smooth as smooth_session
    from phasefilter.plotting import _pyplot, plot_smoothing
    from phasefilter.training.models import TaskLibrary

    inputs = [input_file(args.session, "session"), input_file(args.library, "library", ".npz")]
    written, picture = output_files(args.out, (".npz", ".png"))
    check_outputs([written, picture], inputs, args.force)
    session = load_session(args, args.session)
    library = TaskLibrary.load(args.library, verify=verify(args))
    options = {} if args.onset_std is None else {"onset_std": args.onset_std}
    forward = filter_session(library, session, "kalman", **options)
    result = smooth_session(
        library, forward, args.method, lag=args.lag, timing=args.timing, progress=True, **options
    )
    result.save(written)
    figure = plot_smoothing(result, forward)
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
    from phasefilter.training.models import TaskLibrary

    source = input_file(args.data, "demonstration")
    (out,) = output_files(args.out, (".npz",))
    check_outputs([out], [source], args.force)
    data = read_demonstrations(source)
    options: dict = {"n_basis": args.n_basis, "phase": args.phase}
    if args.obs_noise is not None:
        options["obs_noise"] = args.obs_noise
    if args.noise_time is not None:
        options["noise_time"] = args.noise_time
    if args.coupling is not None:
        options["coupling"] = args.coupling
    library = TaskLibrary.fit(data, trim_onset=args.trim_onset, **options)
    written = library.save(out)
    for name, model in library.items():
        print(
            f"{name}: {len(data[name])} demos, {model!r}, noise_time {model.noise_time:.3g} s, "
            f"coupling {model.info.get('coupling', 1.0):g}"
        )
    first = library[library.names[0]].info
    if "task_time" in first:  # two tasks or more (phasefilter.training.task_time)
        print(f"task evidence tempered with task_time {first['task_time']:.3g} s (0: not)")
    noise = first["sensor_std"]
    print(f"sensor noise {', '.join(f'{s:.4g}' for s in noise)}; wrote {written}")
    return 0


def recognize(args: argparse.Namespace) -> int:
    """``phasefilter recognize``: task, speed and final robot pose from a partial session."""
    from phasefilter.training.models import TaskLibrary

    library = TaskLibrary.load(input_file(args.library, "library", ".npz"), verify=verify(args))
    session = load_session(args, args.observations)
    if not np.isfinite(session.y).any():
        raise UsageError(f"{args.observations} has no observed sample: nothing to recognise from")
    rec = library.recognize(session.t, session.y, obs_noise=args.obs_noise, **grid_options(args))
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
    from phasefilter.plotting import _pyplot, plot_timeline
    from phasefilter.training.models import TaskLibrary

    inputs = [input_file(args.session, "session"), input_file(args.library, "library", ".npz")]
    suffixes = (".csv", ".png") + ((".mcap",) if args.mcap else ())
    outputs = output_files(args.out, suffixes)
    check_outputs(outputs, inputs, args.force)
    library = TaskLibrary.load(args.library, verify=verify(args))
    session = load_session(args, args.session)
    check_session(library, session)
    if session.n_samples == 0:
        raise UsageError(f"{args.session} has no samples: nothing to filter")
    options = grid_options(args)
    if args.onset_step is not None:
        options["onset_step"] = args.onset_step
    online = OnlineFilter(library, args.method, record=True, obs_noise=args.obs_noise, **options)
    robot = []
    for t, y in tqdm(zip(session.t, session.y, strict=True), total=session.t.size, unit="sample"):
        belief = online.update(t, y)
        robot.append(online.predict_robot_mean(np.array([t]))[0])
    history = online.history()
    table = history.to_csv(outputs[0], robot=np.array(robot))
    best = np.argmax(history.probabilities, axis=1)
    phase = history.phase[np.arange(best.size), best]
    axes = plot_timeline(history.t, history.probabilities, history.names, phase)
    picture = outputs[1]
    axes[0].figure.savefig(picture, dpi=100)
    _pyplot().close(axes[0].figure)
    print(belief)
    print(f"wrote {table} and {picture}")
    if args.mcap:
        from phasefilter.io.formats import write_beliefs_mcap

        start = session.metadata.get("start_time_ns")
        print(f"wrote {write_beliefs_mcap(outputs[2], history, np.array(robot), start)}")
    return 0


def simulate(args: argparse.Namespace) -> int:
    """``phasefilter simulate``: a seeded demonstration CSV of the toy tasks."""
    from phasefilter.io.demonstrations import write_demonstrations
    from phasefilter.sim.synthetic import make_toy_dataset

    (out,) = output_files(args.out, (".csv",))
    check_outputs([out], [], args.force)
    data = make_toy_dataset(np.random.default_rng(args.seed))
    written = write_demonstrations(out, data)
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
