"""Non-constant speed: the single-alpha grid against the joint phase-and-weights filter.

Unseen assembly trials whose speed changes within the movement (smooth monotone warps
``z = u + a sin(2 pi u) / (2 pi)``, |a| <= 0.7, i.e. speed ratios up to 5.7 within one
movement), trials whose motion starts 0.3-0.8 s after the observation clock (an unknown
onset; the grid assumes t = 0 at the onset), and, as a control, constant-speed trials.
Observed through the motion-capture
model at 10 Hz up to 50 % of the duration. Reported: the phase error at that moment (the
true phase is the warped progress), the recognition rate, and the final robot joint error.

Run: ``python -m experiments.time_warp [--quick] [--n-jobs 2]``.
"""

from __future__ import annotations

import numpy as np

import phasefilter as pf
from experiments._common import (
    markdown_table,
    mean_std,
    parallel_map,
    parser,
    rms_deg,
    write_result,
)
from phasefilter.inference import estimator_names
from phasefilter.sim.human import constant_speed, random_time_warp
from phasefilter.sim.observe import MOCAP_NOISE, MocapModel
from phasefilter.sim.synthetic import delay_onset

CONDITIONS = ("constant speed", "time-warped", "onset 0.3-0.8 s after the clock starts")


def run(args: tuple) -> list[dict]:
    """One trial, both methods."""
    from phasefilter.sim.arm import ArmSimulator
    from phasefilter.sim.assembly import assembly_trial

    library, name, seed, condition, fraction = args
    rng = np.random.default_rng(seed)
    warp = random_time_warp(rng, 0.7) if condition == CONDITIONS[1] else constant_speed
    with ArmSimulator() as sim:
        trial = assembly_trial(sim, name, rng, warp=warp)
    delay = rng.uniform(0.3, 0.8) if condition == CONDITIONS[2] else 0.0
    seen = delay_onset(trial, delay)
    offset = seen.duration - trial.duration  # true onset on the observation clock
    y_all = MocapModel().observe(seen.t, seen.human, rng)
    extra = seen.n_steps - trial.n_steps
    idx = np.arange(0, int(fraction * trial.n_steps) + extra, 5)
    true_phase = float(warp(np.array((seen.t[idx[-1]] - offset) / trial.duration)))
    rows = []
    for method in estimator_names():
        online = pf.OnlineFilter(library, method)
        for j in idx:
            belief = online.update(seen.t[j], y_all[j])
        rows.append(
            {
                "method": method,
                "condition": condition,
                "correct": belief.task == name,
                "phase_error": abs(belief.phase(task=name).value - true_phase),
                "error": rms_deg(online.final_pose().robot.mean[0], trial.robot[-1]),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> str:
    """Run, write ``time_warp.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--trials", type=int, default=30, help="trials per condition")
    args = p.parse_args(argv)
    from phasefilter.sim.assembly import make_assembly_dataset

    library = pf.TaskLibrary.fit(make_assembly_dataset(args.seed), obs_noise=MOCAP_NOISE)
    n = 3 if args.quick else args.trials
    jobs = [
        (library, library.names[k % 3], 50_000 + k + 1000 * c, condition, 0.5)
        for c, condition in enumerate(CONDITIONS)
        for k in range(n)
    ]
    rows = [r for rs in parallel_map(run, jobs, args.n_jobs, "trials") for r in rs]
    table_rows = []
    for condition in CONDITIONS:
        for method in estimator_names():
            sel = [r for r in rows if r["method"] == method and r["condition"] == condition]
            table_rows.append(
                [
                    condition,
                    method,
                    len(sel),
                    mean_std([r["phase_error"] for r in sel], 3),
                    f"{np.mean([r['correct'] for r in sel]):.2f}",
                    mean_std([r["error"] for r in sel]),
                ]
            )
    table = markdown_table(
        [
            "trials",
            "method",
            "n",
            "phase error at 50 %",
            "task recognised",
            "final joint error [deg]",
        ],
        table_rows,
    )
    cmd = "python -m experiments.time_warp" + (" --quick" if args.quick else "")
    write_result(
        args.out,
        "time_warp",
        "Non-constant speed: grid against Kalman",
        f"Command: `{cmd}`; mean ± std over trials.\n\n{table}",
    )
    return table


if __name__ == "__main__":
    main()
