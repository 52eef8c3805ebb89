"""Smoothing recorded sessions against the online filter's causal estimate.

20 seeded sessions (see :mod:`experiments.harness.sessions`): toy trials time-warped with
strength 0.6, the clock started 0-0.6 s before the onset, 25 Hz motion capture with 5 mm
noise, dropouts and occlusions. The true task's model alone, ``onset_std=0.1`` for both the
smoother and the Kalman filter. Scored: phase RMSE over every sample, robot error at
mid-session, the fraction of samples with the truth inside +-2 std.

Run: ``python -m experiments.smoothing [--quick]``.
"""

from __future__ import annotations

import numpy as np

import phasefilter as pf
from experiments._common import markdown_table, parser, write_result
from experiments.harness.sessions import compare_with_filter
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import make_toy_dataset

ONSET_STD = 0.1


def main(argv: list[str] | None = None) -> str:
    """Run, write ``smoothing.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--sessions", type=int, default=20)
    args = p.parse_args(argv)
    library = pf.TaskLibrary.fit(
        make_toy_dataset(np.random.default_rng(12345)), obs_noise=MOCAP_NOISE
    )
    n = 3 if args.quick else args.sessions
    rows = []
    for method in ("batch", "fixed-lag"):
        s = compare_with_filter(library, n, args.seed, method, onset_std=ONSET_STD)
        rows.append(
            [
                f"{method} smoother",
                f"{np.median(s.smooth_rmse):.4f}",
                f"{np.mean(s.smooth_rmse < s.filter_rmse):.2f}",
                f"{np.median(s.smooth_robot):.4f}",
                f"{np.mean(s.smooth_robot < s.filter_robot):.2f}",
                f"{s.smooth_coverage:.3f}",
                f"{np.mean(s.smooth_z**2):.2f}",
            ]
        )
    rows.append(
        [
            "online Kalman filter (causal)",
            f"{np.median(s.filter_rmse):.4f}",
            "–",
            f"{np.median(s.filter_robot):.4f}",
            "–",
            f"{s.filter_coverage:.3f}",
            f"{np.mean(s.filter_z**2):.2f}",
        ]
    )
    table = markdown_table(
        [
            "estimate",
            "phase RMSE (median)",
            "sessions better than online",
            "robot error mid-session [rad] (median)",
            "sessions better than online",
            "phase ±2σ coverage",
            "NEES",
        ],
        rows,
    )
    print(table)
    cmd = "python experiments/smoothing.py" + (" --quick" if args.quick else "")
    # a --quick run never writes over the committed results
    out = args.out  # results/quick for --quick (see _common.ExperimentParser)
    write_result(
        out,
        "smoothing",
        "Smoothing against the online filter",
        f"Command: `{cmd}`; {n} seeded sessions.\n\n{table}",
    )
    return table


if __name__ == "__main__":
    main()
