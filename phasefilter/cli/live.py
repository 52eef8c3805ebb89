"""The live commands, one function each.

``phasefilter serve`` runs the service; ``phasefilter stream`` plays a simulated
motion-capture stream for it to serve.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from pathlib import Path

import numpy as np

from phasefilter.cli.paths import UsageError, check_outputs, input_file, verify

#: The stream ``phasefilter stream`` creates unless told otherwise.
SIM_STREAM = "phasefilter-sim"


def _log_to_stderr(command: str) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"phasefilter {command}: %(message)s"))
    logger = logging.getLogger("phasefilter.live")
    logger.handlers[:] = [handler]
    logger.setLevel(logging.INFO)


def _source(args: argparse.Namespace):
    """``--input``: ``lsl:NAME_OR_TYPE``, or a session file replayed at its real rate."""
    from phasefilter.live import ArraySource, LslSource

    spec = args.input
    if spec.startswith("lsl:"):
        if not spec[4:]:
            raise UsageError("--input lsl:NAME_OR_TYPE needs the stream's name or type")
        return LslSource(spec[4:], markers=args.markers)
    if args.markers is not None:
        raise UsageError("--markers goes with an --input lsl:... stream")
    from phasefilter.cli.commands import load_session

    session = load_session(args, spec)
    return ArraySource.from_session(session, realtime=True, name=spec)


def serve(args: argparse.Namespace) -> int:
    """``phasefilter serve``: stream in, beliefs and robot commands out, until stopped."""
    from phasefilter.live import FoxgloveSink, LslSink, McapSink, RecorderSink, Service
    from phasefilter.training.models import TaskLibrary

    library_path = input_file(args.library, "library", ".npz")
    if args.steps < 1 or args.horizon <= 0:
        raise UsageError("--horizon must be > 0 s and --steps >= 1")
    if args.mcap is not None:
        check_outputs([Path(args.mcap)], [library_path], force=False)
    library = TaskLibrary.load(library_path, verify=verify(args))
    _log_to_stderr("serve")
    sinks = [LslSink(args.lsl_prefix)] if args.lsl_prefix else []
    if args.record is not None:
        sinks.append(RecorderSink(args.record))
    if args.mcap is not None:
        sinks.append(McapSink(args.mcap))
    if args.foxglove is not None:
        sinks.append(FoxgloveSink(args.foxglove))
    options = {
        "n_alpha": args.n_alpha,
        "widen": args.widen,
        "reach": args.reach,
        "spacing": args.spacing,
        "onset_step": args.onset_step,
    }
    service = Service(
        library,
        _source(args),
        sinks,
        method=args.method,
        onset=args.onset,
        onset_threshold=args.onset_threshold,
        horizon=args.horizon * np.arange(1, args.steps + 1) / args.steps,
        units=args.units,
        max_lag=args.max_lag,
        obs_noise=args.obs_noise,
        **{key: value for key, value in options.items() if value is not None},
    )
    outlets = (
        f"LSL outlets {args.lsl_prefix}-belief, {args.lsl_prefix}-robot"
        if args.lsl_prefix
        else "no LSL outlets"
    )
    logging.getLogger("phasefilter.live").info(
        "serving %s with %r (%s%s); Ctrl-C stops",
        service.source.name,
        service.filter.method,
        outlets,
        f", Foxglove on ws://127.0.0.1:{args.foxglove}" if args.foxglove is not None else "",
    )
    stats = service.run(
        duration=args.duration,
        max_samples=args.max_samples,
        connect_timeout=args.connect_timeout,
        handle_signals=True,
    )
    print(stats)
    for sink in sinks:
        if isinstance(sink, RecorderSink) and sink.paths:
            print(f"recorded {len(sink.paths)} trial(s) in {sink.folder}")
        if isinstance(sink, McapSink):
            print(f"wrote {sink.path}")
    return 0


def stream(args: argparse.Namespace) -> int:
    """``phasefilter stream``: a session (or seeded toy trials) played into an LSL outlet."""
    from phasefilter.live import LslPlayer

    if (args.session is None) == (not args.toy):
        raise UsageError("give a session file or --toy (seeded toy trials of every task)")
    if args.session is not None:
        from phasefilter.cli.commands import load_session

        session = load_session(args, args.session)
        t, y, starts = session.t, session.y, None
    else:
        t, y, starts = toy_stream(args.seed, args.rest)
    _log_to_stderr("stream")
    player = LslPlayer(
        t,
        y,
        args.name,
        rest=args.rest if args.session is not None else 0.0,
        rate=float(1.0 / np.median(np.diff(t))),
        markers=args.markers,
        source_id=f"{args.name}-source",
        unit=args.unit,
        trial_starts=starts,
    )
    signal.signal(signal.SIGTERM, lambda *_: player.cancel())
    signal.signal(signal.SIGINT, lambda *_: player.cancel())
    logging.getLogger("phasefilter.live").info(
        "streaming %d samples (%.1f s) as LSL stream %r%s; Ctrl-C stops",
        t.size,
        t[-1] - t[0],
        args.name,
        f" with markers {args.markers!r}" if args.markers else "",
    )
    if args.wait > 0:
        if player.wait_for_consumers(args.wait):
            time.sleep(0.5)  # let the consumer finish connecting (clock offset, markers)
        else:
            logging.getLogger("phasefilter.live").info(
                "no consumer after %g s; streaming anyway", args.wait
            )
    player.start(loops=args.loops, pause=1.0)
    while player.running:
        player.join(0.2)
    print(f"pushed {len(player.stamps)} samples")
    player.stop()
    return 0


def toy_stream(
    seed: int, rest: float, rate_hz: float = 50.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded noisy toy trials of every task in turn, each after ``rest`` s at rest.

    Returns
    -------
    t : array, shape (n_samples,)
    y : array, shape (n_samples, 3)
        Wrist positions (m) with 5 mm motion-capture noise.
    starts : array, shape (3,)
        When each trial (its rest) starts.
    """
    from phasefilter.sim.observe import MOCAP_NOISE
    from phasefilter.sim.synthetic import DEFAULT_COUNTS, toy_trial

    rng = np.random.default_rng(seed)
    times, values, starts, start = [], [], [], 0.0
    for name in DEFAULT_COUNTS:
        demo = toy_trial(name, rng, rate_hz=rate_hz)
        n_rest = int(round(rest * rate_hz))
        t = np.concatenate([np.arange(n_rest), demo.t * rate_hz + n_rest]) / rate_hz
        y = np.concatenate([np.repeat(demo.human[:1], n_rest, axis=0), demo.human])
        times.append(start + t)
        starts.append(start)
        values.append(y + rng.normal(0.0, MOCAP_NOISE, y.shape))
        start += t[-1] + 0.5
    return np.concatenate(times), np.concatenate(values), np.array(starts)
