"""Time of smoothing recorded sessions (GTSAM), batch and fixed-lag.

Problem: the toy assembly tasks, P = 3, Q = 7, N = 20 (60 whitened human weights), sessions
of 50 / 150 / 500 samples at 50 Hz (5 mm noise, dropouts and occlusions; a trial long
enough for the count), one task (the true one) and the 3-task library. Batch times include
the forward Kalman pass that initialises the optimiser and the marginals of every phase
state; rows for gtsam's Levenberg-Marquardt (``"batch"``, with the default
``tasks="likely"`` and with ``tasks="all"``) and the iterated extended Kalman smoother
(``"iterated"``). The fixed-lag row is the per-sample ``FixedLagSmoother.update`` (one task and
3 tasks) at a 1 s lag, over a 150-sample session.

Run: ``python -m experiments.bench_smoother`` and ``OPENBLAS_NUM_THREADS=1 python ...``.
Prints a markdown table (medians over ``--repeats`` sessions).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import phasefilter as pf
from experiments._common import add_out_option, blas_threads, markdown_table, write_bench
from phasefilter.inference.smoother import FixedLagSmoother, smooth
from phasefilter.sim.observe import MocapModel
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial

SIZES = (50, 150, 500)
RATE_HZ = 50.0
LAG = 1.0


def session_of(name: str, n: int, rng: np.random.Generator) -> pf.Session:
    """``n`` samples of a trial lasting ``n`` samples at 50 Hz."""
    trial = toy_trial(name, rng, duration=(n - 1) / RATE_HZ)
    return pf.Session(trial.t, MocapModel().observe(trial.t, trial.human, rng))


def batch_row(
    library: pf.TaskLibrary,
    method: str,
    tasks: str,
    n: int,
    repeats: int,
    rng: np.random.Generator,
) -> list[str]:
    """Times of one batch method on ``repeats`` sessions of ``n`` samples (1 and 3 tasks)."""
    one, three, iters = [], [], []
    for r in range(repeats):
        name = library.names[r % 3]
        session = session_of(name, n, rng)
        start = time.perf_counter()
        smooth(library[name], session, method)
        one.append(time.perf_counter() - start)
        start = time.perf_counter()
        result = smooth(library, session, method, tasks=tasks)
        three.append(time.perf_counter() - start)
        # the iterations of the tasks smoothed ("likely" leaves clear losers out)
        iters.append(sorted(t.iterations for t in result.tasks.values()))
    return [
        f"{method}, tasks={tasks!r}, {n} samples",
        f"{np.median(one) * 1e3:.0f}",
        f"{np.median(three) * 1e3:.0f}",
        "; ".join(str(i) for i in iters),
    ]


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark; print and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3, help="sessions per cell")
    add_out_option(parser, "bench_smoother")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    library = pf.TaskLibrary.fit(make_toy_dataset(rng), n_basis=20, obs_noise=0.005)
    rows = []
    for method, tasks in (("batch", "likely"), ("batch", "all"), ("iterated", "likely")):
        for n in SIZES if tasks == "likely" else SIZES[:2]:  # all tasks, 500 samples: ~1 min
            rows.append(batch_row(library, method, tasks, n, args.repeats, rng))
    per_update = {}
    for label, lib in (("1 task", None), ("3 tasks", library)):
        times = []
        for r in range(args.repeats):
            name = library.names[r % 3]
            session = session_of(name, 150, rng)
            smoother = FixedLagSmoother(lib or pf.TaskLibrary({name: library[name]}), lag=LAG)
            for j in range(session.n_samples):
                start = time.perf_counter()
                smoother.update(session.t[j], session.y[j])
                times.append(time.perf_counter() - start)
        per_update[label] = (np.median(times), np.percentile(times, 99))
    rows.append(
        [
            f"fixed-lag update, lag {LAG:g} s (median / p99)",
            "{:.1f} / {:.1f}".format(*(1e3 * v for v in per_update["1 task"])),
            "{:.1f} / {:.1f}".format(*(1e3 * v for v in per_update["3 tasks"])),
            "-",
        ]
    )
    head = (
        f"P=3, Q=7, N=20, 50 Hz sessions, medians over {args.repeats} sessions; "
        f"BLAS threads: {blas_threads()}"
    )
    table = markdown_table(
        [
            "case",
            "1 task [ms]",
            "3 tasks [ms]",
            "iterations of the tasks smoothed, per session (3 tasks)",
        ],
        rows,
    )
    write_bench(args, "bench_smoother", "Time of smoothing recorded sessions", f"{head}\n\n{table}")
    return table


if __name__ == "__main__":
    main()
