"""Timing: 3 tasks x 35 alphas (the default) + the final prediction, after one second.

Batch: one ``TaskLibrary.recognize`` on all 50 samples plus the prediction of the robot
trajectory (150 steps). Recursive: the same from an ``OnlineFilter`` that has taken the 50
samples one by one (total of the 50 updates, and the per-sample latency). The paper: 0.20 s
in MATLAB on a 1.7 GHz laptop for the batch version.

Run: ``python -m experiments.timing [--quick]`` (and with ``OPENBLAS_NUM_THREADS=1``).
"""

from __future__ import annotations

import time

import numpy as np

import phasefilter as pf
from experiments._common import (
    assembly_data,
    blas_threads,
    markdown_table,
    parser,
    time_call,
    write_result,
)
from phasefilter.inference import estimator_names
from phasefilter.sim.observe import MOCAP_NOISE


def main(argv: list[str] | None = None) -> str:
    """Run, write ``timing.md``; return the table."""
    args = parser(__doc__).parse_args(argv)
    repeats = 5 if args.quick else 30
    data = assembly_data(args.seed)
    library = pf.TaskLibrary.fit(data, obs_noise=MOCAP_NOISE)
    trial = data["screw_handover"][0]
    rng = np.random.default_rng(args.seed)
    seen = trial.t <= 1.0
    t, y = trial.t[seen], trial.human[seen] + rng.normal(0, MOCAP_NOISE, (seen.sum(), 3))
    t_query = np.linspace(0.0, trial.duration, 150)
    batch = time_call(lambda: library.recognize(t, y).predict(t_query), repeats)
    rows = [["batch recognize + predict", t.size, f"{np.median(batch) * 1e3:.2f}", "200"]]
    for method in estimator_names():
        totals, per_sample = [], []
        for _ in range(repeats):
            online = pf.OnlineFilter(library, method)
            start = time.perf_counter()
            for tj, yj in zip(t, y, strict=True):
                s = time.perf_counter()
                online.update(tj, yj)
                per_sample.append(time.perf_counter() - s)
            online.predict(t_query)
            totals.append(time.perf_counter() - start)
        rows.append(
            [
                f"recursive ({method}): 50 updates + predict",
                t.size,
                f"{np.median(totals) * 1e3:.2f}",
                "-",
            ]
        )
        rows.append(
            [
                f"recursive ({method}): one update (median / p99)",
                1,
                f"{np.median(per_sample) * 1e3:.3f} / {np.percentile(per_sample, 99) * 1e3:.3f}",
                "-",
            ]
        )
    table = markdown_table(["what", "samples", "time [ms]", "paper [ms]"], rows)
    body = (
        f"Command: `python -m experiments.timing{' --quick' if args.quick else ''}`; "
        f"BLAS threads: {blas_threads()}; {repeats} repeats, medians.\n\n{table}"
    )
    write_result(
        args.out,
        "timing" + ("_1thread" if blas_threads() == "1" else ""),
        "Timing against the paper's 0.20 s",
        body,
    )
    return table


if __name__ == "__main__":
    main()
