"""Latency of the online filter against recomputing recognition from scratch.

Problem: K = 3 tasks, A = 25 alphas, P = 3, Q = 7, N = 20, a trial of 150 samples at 50 Hz.
Run: ``python experiments/bench_online.py`` and ``OPENBLAS_NUM_THREADS=1 python ...``.
Prints a markdown table (medians and p99 over all samples of all repeats).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import blas_threads, markdown_table, time_call  # noqa: E402

import phasefilter as pf  # noqa: E402
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial  # noqa: E402

N_SAMPLES = 150


def update_times(library: pf.TaskLibrary, method: str, trials: list, noise: list) -> np.ndarray:
    """Seconds of every ``update`` call, a fresh filter per trial."""
    out = []
    for trial, eps in zip(trials, noise, strict=True):
        online = pf.OnlineFilter(library, method)
        for j in range(N_SAMPLES):
            y = trial.human[j] + eps[j]
            start = time.perf_counter()
            online.update(trial.t[j], y)
            out.append(time.perf_counter() - start)
    return np.array(out)


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark; print and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=10, help="trials per method")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    library = pf.TaskLibrary.fit(make_toy_dataset(rng), n_basis=20, obs_noise=0.005)
    trials = [
        toy_trial(library.names[i % 3], rng, duration=(N_SAMPLES - 1) / 50.0)
        for i in range(args.repeats)
    ]
    noise = [rng.normal(0.0, 0.005, (N_SAMPLES, 3)) for _ in trials]
    t_query = np.linspace(0.0, trials[0].duration, 150)
    rows = []
    m = 50
    trial = trials[0]
    scratch = time_call(
        lambda: library.recognize(trial.t[:m], trial.human[:m]).predict(t_query), 20
    )
    scratch_median = float(np.median(scratch))
    for method in ("grid", "kalman"):
        times = update_times(library, method, trials, noise)
        online = pf.OnlineFilter(library, method)
        for j in range(m):
            online.update(trial.t[j], trial.human[j])
        mean_only = time_call(lambda o=online: o.predict_robot_mean(t_query), 200)
        full = time_call(lambda o=online: o.predict(t_query), 200)
        update_median = float(np.median(times))
        rows.append(
            [
                method,
                f"{update_median * 1e3:.3f}",
                f"{np.percentile(times, 99) * 1e3:.3f}",
                f"{update_median * 1e3 / len(library):.3f}",
                f"{np.median(mean_only) * 1e3:.3f}",
                f"{np.median(full) * 1e3:.3f}",
                f"{scratch_median / (update_median + np.median(mean_only)):.0f}x",
            ]
        )
    print(
        f"K=3, A=25, P=3, Q=7, N=20, {N_SAMPLES} samples x {args.repeats} trials; "
        f"BLAS threads: {blas_threads()}; recognize+predict from scratch at m={m}: "
        f"{scratch_median * 1e3:.2f} ms (median)"
    )
    table = markdown_table(
        [
            "method",
            "update median [ms]",
            "update p99 [ms]",
            "update per task [ms]",
            "predict robot mean [ms]",
            "predict full distribution [ms]",
            "speed-up vs from scratch (update + robot mean)",
        ],
        rows,
    )
    print(table)
    return table


if __name__ == "__main__":
    main()
