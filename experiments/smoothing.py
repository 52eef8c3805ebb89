"""Smoothing recorded sessions against the online filter's causal estimate.

20 seeded sessions (see :mod:`experiments.harness.sessions`): toy trials time-warped with
strength 0.6, the clock started 0-0.6 s before the onset, 25 Hz motion capture with 5 mm
noise, dropouts and occlusions. The true task's model alone, library defaults for both the
smoother and the Kalman filter (the smoother's onset prior is wider than the filter's:
:data:`phasefilter.inference.smoother.problem.SMOOTHER_ONSET_STD`). Scored: phase RMSE over
every sample, robot error at mid-session, the fraction of samples with the truth inside +-2
std.

A second table, the streaming case: ``--streams`` (default 50) sessions with the whole
3-task library and library defaults throughout (a forward Kalman pass, then each smoother
over it), speed warps up to 0.8, every 3rd sample of 50 Hz, 10 % dropped frames, every second
session's clock started 0.3-0.6 s before the onset
(:func:`experiments.harness.sessions.smooth_streams`). Scored: failures (raised, or the true
task not smoothed), recognition, the true task's phase RMSE, +-2 std coverage and NEES, the
smoother's time per session.

Run: ``python -m experiments.smoothing [--quick]``.
"""

from __future__ import annotations

import numpy as np

import phasefilter as pf
from experiments._common import markdown_table, parser, toy_library, write_result
from experiments.harness.sessions import compare_with_filter, smooth_streams
from phasefilter.sim.observe import MOCAP_NOISE


def main(argv: list[str] | None = None) -> str:
    """Run, write ``smoothing.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--sessions", type=int, default=20)
    p.add_argument("--streams", type=int, default=50, help="sessions of the streaming case")
    args = p.parse_args(argv)
    library = toy_library(obs_noise=MOCAP_NOISE)
    n = 3 if args.quick else args.sessions
    rows = []
    for method in ("batch", "fixed-lag"):
        s = compare_with_filter(library, n, args.seed, method)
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
    stream_table = streaming_table(library, 3 if args.quick else args.streams, args.seed)
    print(stream_table)
    cmd = "python -m experiments.smoothing" + (" --quick" if args.quick else "")
    # a --quick run never writes over the committed results
    out = args.out  # results/quick for --quick (see _common.ExperimentParser)
    write_result(
        out,
        "smoothing",
        "Smoothing against the online filter",
        f"Command: `{cmd}`; {n} seeded sessions.\n\n{table}\n\n"
        f"Streaming case, library defaults, the whole library:\n\n{stream_table}",
    )
    return table + "\n\n" + stream_table


def streaming_table(library: pf.TaskLibrary, n: int, seed: int) -> str:
    """The streaming case's table (see the module docstring)."""
    scores = smooth_streams(library, n, seed, ("batch", "iterated", "fixed-lag"))
    rows = [
        [
            method,
            f"{len(s.failures)} / {n}",
            f"{np.mean(s.right):.2f}",
            f"{np.nanmedian(s.rmse):.4f}",
            f"{s.coverage:.3f}",
            f"{s.nees:.2f}",
            f"{np.median(s.seconds):.2f}",
        ]
        for method, s in scores.items()
    ]
    for s in scores.values():
        for line in s.failures:
            print(f"{s.method}: {line}")
    return markdown_table(
        [
            "smoother",
            "failures",
            "right task",
            "phase RMSE (median)",
            "phase ±2σ coverage",
            "NEES",
            "time per session [s] (median)",
        ],
        rows,
    )


if __name__ == "__main__":
    main()
