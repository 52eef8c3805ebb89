"""Time of smoothing recorded sessions (GTSAM), batch and fixed-lag.

Problem: the toy assembly tasks, P = 3, Q = 7, N = 20 (60 whitened human weights), sessions
of 50 / 150 / 500 samples at 50 Hz (5 mm noise, dropouts and occlusions; a trial long
enough for the count), one task (the true one) and the 3-task library. Batch times include
the forward Kalman pass that initialises Levenberg-Marquardt and the marginals of every
phase state. The fixed-lag row is the per-sample ``FixedLagSmoother.update`` (one task and
3 tasks) at a 1 s lag, over a 150-sample session.

Run: ``python -m experiments.bench_smoother`` and ``OPENBLAS_NUM_THREADS=1 python ...``.
Prints a markdown table (medians over ``--repeats`` sessions).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import phasefilter as pf
from experiments._common import blas_threads, markdown_table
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


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark; print and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3, help="sessions per cell")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    library = pf.TaskLibrary.fit(make_toy_dataset(rng), n_basis=20, obs_noise=0.005)
    rows = []
    for n in SIZES:
        one, three, iters = [], [], []
        for r in range(args.repeats):
            name = library.names[r % 3]
            session = session_of(name, n, rng)
            start = time.perf_counter()
            smooth(library[name], session)
            one.append(time.perf_counter() - start)
            start = time.perf_counter()
            result = smooth(library, session)
            three.append(time.perf_counter() - start)
            # tasks="likely" (the default) leaves clear losers out: 0 iterations
            iters.append(
                [result.tasks[k].iterations if k in result.tasks else 0 for k in library.names]
            )
        rows.append(
            [
                f"batch, {n} samples",
                f"{np.median(one) * 1e3:.0f}",
                f"{np.median(three) * 1e3:.0f}",
                f"{np.median(np.array(iters), axis=0).astype(int).tolist()}",
            ]
        )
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
    print(
        f"P=3, Q=7, N=20, 50 Hz sessions, medians over {args.repeats} sessions; "
        f"BLAS threads: {blas_threads()}"
    )
    table = markdown_table(
        ["case", "1 task [ms]", "3 tasks [ms]", "LM iterations per task (3 tasks)"], rows
    )
    print(table)
    return table


if __name__ == "__main__":
    main()
