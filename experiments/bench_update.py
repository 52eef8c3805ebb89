"""Per-update cost of the default online estimator over whole trials, first sample included.

Problem: the toy tasks' library fitted with no arguments (3 tasks), the default estimator
with no arguments; seeded 100 Hz trials of every task, each after a second at rest (5 mm
noise), each in a fresh filter. Every ``OnlineFilter.update`` is timed; the table gives the
median, p99 and max per part of the trial (the rest before the movement, the movement's
first second, the remainder, all) and the mixture's component count. Target (the real-time
issue): p99 <= 1 ms and max <= 3 ms over all updates.

Run: ``python -m experiments.bench_update`` and ``OPENBLAS_NUM_THREADS=1 python -m ...``
(``--quick``: one trial of each task, a smoke test; ``--out``: the table into
``experiments/results/bench_update.md``, which the docs' performance page shows).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import phasefilter as pf
from experiments._common import add_out_option, blas_threads, markdown_table, write_bench
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import DEFAULT_COUNTS, make_toy_dataset, toy_trial

RATE_HZ = 100.0
REST_S = 1.0
TARGET_MS = {"p99": 1.0, "max": 3.0}
PARTS = ("rest", "first second of motion", "rest of the motion", "all")


def trial_stream(name: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """A 100 Hz toy trial after a second at rest: times, samples, index of the first move."""
    demo = toy_trial(name, rng, rate_hz=RATE_HZ)
    n_rest = int(round(REST_S * RATE_HZ))
    t = np.concatenate([np.arange(n_rest), demo.t * RATE_HZ + n_rest]) / RATE_HZ
    y = np.concatenate([np.repeat(demo.human[:1], n_rest, axis=0), demo.human])
    return t, y + rng.normal(0.0, MOCAP_NOISE, y.shape), n_rest


def time_trials(library: pf.TaskLibrary, n_trials: int, seed: int) -> dict[str, np.ndarray]:
    """Update times (ms) per part, and component counts, over ``n_trials`` per task."""
    rng = np.random.default_rng(seed)
    parts: dict[str, list[float]] = {p: [] for p in PARTS}
    counts: list[int] = []
    warm = pf.OnlineFilter(library)
    for t, y in zip(*trial_stream(next(iter(DEFAULT_COUNTS)), rng)[:2], strict=True):
        warm.update(t, y)  # compile and load every kernel before timing
    for _ in range(n_trials):
        for name in DEFAULT_COUNTS:
            t, y, first = trial_stream(name, rng)
            online = pf.OnlineFilter(library)
            for j in range(t.size):
                start = time.perf_counter_ns()
                online.update(t[j], y[j])
                ms = (time.perf_counter_ns() - start) * 1e-6
                part = (
                    "rest"
                    if j < first
                    else "first second of motion"
                    if t[j] < t[first] + 1.0
                    else "rest of the motion"
                )
                parts[part].append(ms)
                parts["all"].append(ms)
                counts.append(online._state.mean.shape[0])
    out = {p: np.array(v) for p, v in parts.items()}
    out["components"] = np.array(counts)
    return out


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark; print and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=5, help="trials of each task")
    parser.add_argument("--quick", action="store_true", help="one trial of each task")
    parser.add_argument("--seed", type=int, default=0)
    add_out_option(parser, "bench_update")
    args = parser.parse_args(argv)
    library = pf.TaskLibrary.fit(make_toy_dataset(np.random.default_rng(args.seed)))
    times = time_trials(library, 1 if args.quick else args.trials, args.seed + 1)
    rows = []
    for part in PARTS:
        v = times[part]
        row = [part, v.size, f"{np.median(v):.3f}", f"{np.percentile(v, 99):.3f}", f"{v.max():.2f}"]
        if part == "all":
            met = np.percentile(v, 99) <= TARGET_MS["p99"] and v.max() <= TARGET_MS["max"]
            row.append("met" if met else "missed")
        else:
            row.append("")
        rows.append(row)
    c = times["components"]
    text = (
        f"Default estimator ({pf.inference.DEFAULT_METHOD}), toy library fitted with no "
        f"arguments, 3 tasks, {RATE_HZ:g} Hz trials after {REST_S:g} s at rest; BLAS threads "
        f"{blas_threads()}; components per update median {np.median(c):.0f}, max {c.max()}\n\n"
        + markdown_table(
            ["part", "updates", "median [ms]", "p99 [ms]", "max [ms]", "target (p99 ≤ 1, max ≤ 3)"],
            rows,
        )
    )
    return write_bench(args, "bench_update", "Per-update cost of the default estimator", text)


if __name__ == "__main__":
    main()
