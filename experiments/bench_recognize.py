"""Time one ``TaskLibrary.recognize`` call: 3 tasks x 25 alphas, m = 5 and 50 observations.

Run: ``python -m experiments.bench_recognize`` (and with ``OPENBLAS_NUM_THREADS=1``).
Prints a markdown table of median and p90 wall-clock times.
"""

from __future__ import annotations

import argparse

import numpy as np

import phasefilter as pf
from experiments._common import add_out_option, blas_threads, markdown_table, time_call, write_bench
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=50)
    add_out_option(parser, "bench_recognize")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    library = pf.TaskLibrary.fit(make_toy_dataset(rng), obs_noise=0.005)
    trial = toy_trial("plate_handover", rng)
    rows = []
    for m in (5, 50):
        idx = np.linspace(0, int(0.5 * trial.n_steps), m).astype(int)
        t, y = trial.t[idx], trial.human[idx]
        for rule in ("plugin", "marginal"):
            times = time_call(
                lambda t=t, y=y, rule=rule: library.recognize(t, y, rule=rule), args.repeats
            )
            rec = library.recognize(t, y, rule=rule)
            with_pred = time_call(
                lambda t=t, y=y, rule=rule: library.recognize(t, y, rule=rule).predict(trial.t),
                args.repeats,
            )
            rows.append(
                [
                    m,
                    rule,
                    f"{np.median(times) * 1e3:.2f}",
                    f"{np.percentile(times, 90) * 1e3:.2f}",
                    f"{np.median(with_pred) * 1e3:.2f}",
                    rec.task,
                ]
            )
    table = markdown_table(
        [
            "m obs",
            "rule",
            "recognize median [ms]",
            "p90 [ms]",
            "+ predict 150 steps median [ms]",
            "task",
        ],
        rows,
    )
    head = f"3 tasks x 25 alphas, P=3, Q=7, N=20; BLAS threads: {blas_threads()}"
    write_bench(args, "bench_recognize", "Time of batch recognition", f"{head}\n\n{table}")
    return table


if __name__ == "__main__":
    main()
