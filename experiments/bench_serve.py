"""End-to-end latency of ``phasefilter serve`` on LSL loopback, and lost samples.

A seeded 100 Hz motion-capture stream (noisy toy trials of the 3 tasks in turn, 1 s at rest
before each, a reset marker at each trial) is pushed into an LSL outlet at its real rate from
this process; ``phasefilter serve`` runs in its own process on it; a receiver here reads the
``belief`` outlet. Latency: the LSL clock when a belief arrives minus its stamp (the stamp of
the input sample it answers), so it counts the transport both ways and the processing.
Targets (the live issue): median <= 2 ms, p99 <= 5 ms with the default estimator; no lost
samples. The last column is the service's own account (:class:`phasefilter.live.ServiceStats`
``stages``): waiting from the stamp to the start of processing, the filter's update, the
answer (robot command and task table) and the sinks.

Run: ``python -m experiments.bench_serve`` (60 s per estimator; ``--seconds 600`` for the
10-minute run; ``--quick``: 5 s, default estimator only). Run it with
``OPENBLAS_NUM_THREADS=1`` as well.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np

import phasefilter as pf
from experiments._common import add_out_option, blas_threads, markdown_table, write_bench
from phasefilter.cli.live import toy_stream
from phasefilter.inference import DEFAULT_METHOD, estimator_names
from phasefilter.live import LslPlayer
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import make_toy_dataset

TARGETS_MS = {"median": 2.0, "p99": 5.0}
RATE_HZ = 100.0


def receive(name: str, stop: threading.Event, connected: threading.Event, out: list) -> None:
    """Append (arrival, stamp) of every sample of LSL stream ``name`` to ``out``."""
    import pylsl

    info = pylsl.resolve_byprop("name", name, 1, 30.0)[0]
    inlet = pylsl.StreamInlet(info)
    inlet.open_stream(30.0)
    connected.set()
    while not stop.is_set():
        _, stamps = inlet.pull_chunk(timeout=0.05, min_samples=1)
        now = pylsl.local_clock()
        out += [(now, s) for s in stamps]


def run_one(library_path: Path, method: str, seconds: float, seed: int) -> list:
    """One served run; returns a table row."""
    name = f"bench-{uuid.uuid4().hex[:8]}"
    t, y, starts = toy_stream(seed, rest=1.0, rate_hz=RATE_HZ)
    n_loops = int(np.ceil(seconds / (t[-1] + 1.0)))
    loops_t = np.concatenate([t + k * (t[-1] + 1.0) for k in range(n_loops)])
    keep = loops_t < seconds
    all_starts = np.concatenate([starts + k * (t[-1] + 1.0) for k in range(n_loops)])
    player = LslPlayer(
        loops_t[keep],
        np.tile(y, (n_loops, 1))[keep],
        name,
        rate=RATE_HZ,
        markers=f"{name}-markers",
        trial_starts=all_starts[all_starts < seconds],
    )
    serve = subprocess.Popen(
        [
            sys.executable, "-m", "phasefilter", "serve", "--library", str(library_path),
            "--input", f"lsl:{name}", "--markers", f"{name}-markers", "--lsl-prefix", name,
            "--method", method, "--duration", str(seconds + 30.0),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )  # fmt: skip
    received: list = []
    stop, connected = threading.Event(), threading.Event()
    receiver = threading.Thread(target=receive, args=(f"{name}-belief", stop, connected, received))
    receiver.start()
    assert player.wait_for_consumers(30.0), "the service did not connect"
    assert connected.wait(30.0), "the receiver did not connect"
    time.sleep(1.0)  # the service finishes connecting (clock offsets, markers)
    player.play()
    pushed = len(player.stamps)
    end = time.monotonic() + 10.0
    while len(received) < pushed and time.monotonic() < end:
        time.sleep(0.05)
    stop.set()
    receiver.join()
    serve.terminate()
    out, _ = serve.communicate(timeout=30.0)
    player.stop()
    latency = np.array([a - s for a, s in received]) * 1e3
    stats = out.strip().splitlines()[0] if out.strip() else "?"
    median, p99 = np.median(latency), np.percentile(latency, 99)
    verdict = "met" if median <= TARGETS_MS["median"] and p99 <= TARGETS_MS["p99"] else "missed"
    return [
        method,
        pushed,
        len(received),
        pushed - len(received),
        f"{median:.2f}",
        f"{p99:.2f}",
        f"{latency.max():.1f}",
        verdict if method == DEFAULT_METHOD else "",
        stats.split("; ")[1] if "; " in stats else stats,
        stats.split("median / p99 ms: ")[1] if "median / p99 ms: " in stats else "",
    ]


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark; print and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=60.0, help="stream length per estimator")
    parser.add_argument("--methods", nargs="*", default=None, help="estimators (default: all)")
    parser.add_argument("--quick", action="store_true", help="smoke test: 5 s, default only")
    parser.add_argument("--seed", type=int, default=0)
    add_out_option(parser, "bench_serve")
    args = parser.parse_args(argv)
    seconds = 5.0 if args.quick else args.seconds
    methods = [DEFAULT_METHOD] if args.quick else (args.methods or estimator_names())
    data = make_toy_dataset(np.random.default_rng(args.seed))
    library = pf.TaskLibrary.fit(data, obs_noise=MOCAP_NOISE, trim_onset=True)
    with tempfile.TemporaryDirectory() as folder:
        path = library.save(Path(folder) / "library.npz")
        rows = [run_one(path, method, seconds, args.seed) for method in methods]
    header = [
        "estimator", "pushed", "received", "lost", "latency median [ms]", "p99 [ms]",
        "max [ms]", "target (median ≤ 2, p99 ≤ 5 ms)", "service-side lag",
        "where the service's time goes (median / p99 ms)",
    ]  # fmt: skip
    text = (
        f"{seconds:g} s at {RATE_HZ:g} Hz per estimator, 3 tasks; BLAS threads {blas_threads()}\n\n"
        + markdown_table(header, rows)
    )
    return write_bench(args, "bench_serve", "Latency of the live service", text)


if __name__ == "__main__":
    main()
