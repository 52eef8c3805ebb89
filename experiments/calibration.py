"""Are the online filters' stds honest? Coverage of the true phase, per method and case.

Seeded toy assembly trials (library fitted with obs_noise = 5 mm), every 2nd sample with
5 mm noise, checked at 25 / 50 / 75 % of the movement: the fraction of checks with the true
phase (and alpha) inside the belief's +-2 std (honest: about 0.95), and the mean NEES
(honest: 1). Cases: constant speed, a time warp of strength 0.7 within each movement, an
onset 0.3-0.8 s after the clock starts, and the streaming case (warps up to 0.8, every 3rd
sample, 10 % dropped frames and occlusion bursts, every second clock started 0.3-0.6 s
early; see :mod:`experiments.harness.coverage`), and people 1.25-1.6x slower or faster than
every demonstration ("beyond"). Besides every registered method with its defaults (the grid's
onset latent, ``onset_step=0.1``), the paper's grid, whose clock starts at the onset
(``onset_step=0``).

Run: ``python -m experiments.calibration [--quick] [--n-jobs 2]``.
"""

from __future__ import annotations

from experiments._common import markdown_table, parallel_map, parser, toy_library, write_result
from experiments.harness.coverage import CASES, CHECK_FRACTIONS, measure_coverage
from phasefilter.inference import estimator_names
from phasefilter.sim.observe import MOCAP_NOISE

#: (label, method, options): every estimator with its defaults, and the paper's grid.
METHODS = tuple((m, m, {}) for m in estimator_names()) + (
    ("grid, onset_step=0", "grid", {"onset_step": 0.0}),
)


#: Trials per case. With 30 (90 checks) a coverage of 0.90 has a 95 % interval of
#: 0.82-0.95: the Kalman filter's warped coverage was 0.922 on seed 1's 30 trials and 0.848
#: on 90 trials of another seed. 90 trials (270 checks): 0.86-0.93.
TRIALS = 90


def run(args: tuple) -> tuple[str, object]:
    library, (label, method, options), case, n_trials, seed = args
    return label, measure_coverage(library, method, case, n_trials=n_trials, seed=seed, **options)


def main(argv: list[str] | None = None) -> str:
    """Run, write ``calibration.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--trials", type=int, default=TRIALS, help="trials per case")
    p.add_argument(
        "--defaults",
        action="store_true",
        help="fit the library with no noise argument (writes calibration_defaults.md)",
    )
    p.add_argument(
        "--forecast",
        action="store_true",
        help="fit with noise_time='forecast' (writes calibration[_defaults]_forecast.md)",
    )
    args = p.parse_args(argv)
    noise = {} if args.defaults else {"obs_noise": MOCAP_NOISE}
    if args.forecast:
        noise["noise_time"] = "forecast"
    library = toy_library(**noise)
    n = 3 if args.quick else args.trials
    jobs = [(library, m, c, n, args.seed + 1) for m in METHODS for c in CASES]
    results = parallel_map(run, jobs, args.n_jobs, "cases")
    rows = [
        [
            r.case,
            label,
            r.phase_z.size,
            f"{r.phase_coverage:.3f}",
            "{:.2f}-{:.2f}".format(*r.phase_coverage_interval),
            f"{r.alpha_coverage:.3f}" if r.case in ("constant", "beyond") else "–",
            f"{r.phase_nees:.2f}" if r.phase_nees < 100 else "> 100",
            f"{r.phase_error.mean():.4f}",
            f"{r.phase_rmse:.4f}",
        ]
        for label, r in results
    ]
    table = markdown_table(
        [
            "trials",
            "method",
            "checks",
            "phase ±2σ coverage",
            "its 95 % interval",
            "alpha ±2σ coverage",
            "NEES",
            "mean |phase error|",
            "phase RMSE",
        ],
        rows,
    )
    by_check = markdown_table(
        ["trials", "method"]
        + [f"coverage @{f:.0%}" for f in CHECK_FRACTIONS]
        + [f"RMSE @{f:.0%}" for f in CHECK_FRACTIONS],
        [
            [r.case, label]
            + [f"{r.at(f).phase_coverage:.3f}" for f in CHECK_FRACTIONS]
            + [f"{r.at(f).phase_rmse:.4f}" for f in CHECK_FRACTIONS]
            for label, r in results
        ],
    )
    flags = (" --quick" if args.quick else "") + (" --defaults" if args.defaults else "")
    flags += " --forecast" if args.forecast else ""
    cmd = "python -m experiments.calibration" + flags
    name = "calibration_defaults" if args.defaults else "calibration"
    write_result(
        args.out,
        name + ("_forecast" if args.forecast else ""),
        "Calibration of the online filters",
        f"Command: `{cmd}`; {n} seeded trials per case, 3 checks each; "
        f"the interval is Wilson's, the checks taken as independent.\n\n{table}\n\n"
        f"## Per checkpoint\n\nThe phase's ±2σ coverage and RMSE at each fraction of the "
        f"movement ({n} checks each).\n\n{by_check}",
    )
    return table


if __name__ == "__main__":
    main()
