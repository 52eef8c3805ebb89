"""Time fitting a task library: linear vs aligned phase, noise and noise_time chosen or given.

Run: ``python -m experiments.bench_fit [--data PATH]`` (and with ``OPENBLAS_NUM_THREADS=1``).
Datasets: the seeded synthetic 3-task toy data (48 demonstrations), and all 44 NuiSI v2
recordings (4 tasks; agent 1's wrist observed, agent 2's arm predicted) when the data are
found (see ``experiments/nuisi.py``). Prints a markdown table of median wall-clock times.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import phasefilter as pf
from experiments._common import add_out_option, blas_threads, markdown_table, time_call, write_bench
from experiments.nuisi import DEFAULT_DATA, load_nuisi
from phasefilter.sim.synthetic import make_toy_dataset

SETTINGS = {
    "obs_noise=0.005, noise_time=0": {"obs_noise": 0.005, "noise_time": 0.0},
    "obs_noise=0.005 (noise_time auto)": {"obs_noise": 0.005},
    "defaults, noise_time=0": {"noise_time": 0.0},
    "defaults (noise, noise_time auto)": {},
    "phase-aligned, defaults": {"phase": "aligned"},
}


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    add_out_option(parser, "bench_fit")
    args = parser.parse_args(argv)
    datasets = {"toy (48 demos)": make_toy_dataset(np.random.default_rng(12345))}
    if args.data.exists():
        demos, labels, _, names = load_nuisi(args.data, "agent1 observed")
        datasets["NuiSI v2 (44 recordings)"] = {
            n: [d for d, lab in zip(demos, labels, strict=True) if lab == c]
            for c, n in enumerate(names)
        }
    rows = []
    for data_name, data in datasets.items():
        for setting, kwargs in SETTINGS.items():
            times = time_call(lambda d=data, k=kwargs: pf.TaskLibrary.fit(d, **k), args.repeats, 1)
            rows.append([data_name, setting, f"{np.median(times):.2f}"])
    table = markdown_table(["data", "fit", "TaskLibrary.fit median [s]"], rows)
    write_bench(
        args, "bench_fit", "Time of fitting a library", f"BLAS threads: {blas_threads()}\n\n{table}"
    )
    return table


if __name__ == "__main__":
    main()
