"""Reaction time in the closed loop: act on the online belief versus wait for the end.

Many seeded unseen trials of each task are played through the simulated arm
(``phasefilter.sim.scenario``): the phase policy (grid filter, default thresholds) and the
baseline that waits for the end of the human movement and replays the time-aligned
prediction. Reported per task: when the arm starts, when the handover happens (arm at its
pose and the hand arrived), how much sooner than the baseline (s and % of the baseline's
task duration), final joint error and end-effector-to-hand distance. The paper reports the
handover about 2 s (25 % of the task) sooner.

Run: ``python experiments/reaction_time.py [--quick] [--n-jobs 2]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (  # noqa: E402
    MOCAP_NOISE,
    markdown_table,
    mean_std,
    parallel_map,
    parser,
    pyplot,
    write_result,
)

import phasefilter as pf  # noqa: E402


def run(args: tuple) -> dict:
    """One trial through both policies (its own simulator: safe in a worker process)."""
    from phasefilter.sim.arm import ArmSimulator
    from phasefilter.sim.assembly import assembly_trial
    from phasefilter.sim.scenario import LoopConfig, run_phase_policy, run_wait_policy

    library, aligned, name, seed, method = args
    rng = np.random.default_rng(seed)
    with ArmSimulator() as sim:
        trial = assembly_trial(sim, name, rng)
        phase = run_phase_policy(
            sim, library, trial, name, np.random.default_rng(seed + 1), LoopConfig(method=method)
        )
        wait = run_wait_policy(sim, library, aligned, trial, name, np.random.default_rng(seed + 1))
    return {
        "task": name,
        "duration": trial.duration,
        "start": phase.reaction_time,
        "handover": phase.handover_time,
        "wait_start": wait.reaction_time,
        "wait_handover": wait.handover_time,
        "correct": phase.task == name,
        "error": phase.final_joint_error_deg,
        "distance": phase.handover_distance_cm,
        "wait_error": wait.final_joint_error_deg,
        "wait_distance": wait.handover_distance_cm,
    }


def main(argv: list[str] | None = None) -> str:
    """Run, write ``reaction_time.md`` / ``.png``; return the table."""
    p = parser(__doc__)
    p.add_argument("--trials", type=int, default=20, help="trials per task")
    p.add_argument("--method", choices=("grid", "kalman"), default="grid")
    args = p.parse_args(argv)
    from phasefilter.sim.assembly import make_assembly_dataset

    data = make_assembly_dataset(args.seed)
    library = pf.TaskLibrary.fit(data, obs_noise=MOCAP_NOISE)
    aligned = {n: pf.TimeAlignedProMP.fit(d, obs_noise=MOCAP_NOISE) for n, d in data.items()}
    n_trials = 1 if args.quick else args.trials
    jobs = [
        (library, aligned, name, 10_000 + 97 * k + 7919 * j, args.method)
        for j, name in enumerate(library.names)
        for k in range(n_trials)
    ]
    results = parallel_map(run, jobs, args.n_jobs, "closed-loop trials")
    rows = []
    for name in (*library.names, "all"):
        sel = [r for r in results if name in ("all", r["task"])]
        gain = np.array([r["wait_handover"] - r["handover"] for r in sel])
        pct = 100 * gain / np.array([r["wait_handover"] for r in sel])
        rows.append(
            [
                name,
                len(sel),
                f"{np.mean([r['correct'] for r in sel]):.2f}",
                mean_std([r["duration"] for r in sel]),
                mean_std([r["start"] for r in sel]),
                mean_std([r["handover"] for r in sel]),
                mean_std([r["wait_handover"] for r in sel]),
                mean_std(gain),
                mean_std(pct, 0),
                mean_std([r["error"] for r in sel]),
                mean_std([r["wait_error"] for r in sel]),
                mean_std([r["distance"] for r in sel], 1),
            ]
        )
    table = markdown_table(
        [
            "task",
            "trials",
            "recognised",
            "human movement [s]",
            "arm starts [s]",
            "handover [s]",
            "wait: handover [s]",
            "sooner by [s]",
            "sooner by [%]",
            "joint error [deg]",
            "wait: joint error [deg]",
            "hand distance [cm]",
        ],
        rows,
    )
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for k, name in enumerate(library.names):
        sel = [r for r in results if r["task"] == name]
        for key, marker, label in (
            ("start", "o", "arm starts"),
            ("handover", "s", "handover"),
            ("wait_handover", "x", "wait: handover"),
        ):
            ax.scatter(
                [r[key] for r in sel],
                np.full(len(sel), k)
                + {"start": -0.15, "handover": 0.0, "wait_handover": 0.15}[key],
                marker=marker,
                color=f"C{['start', 'handover', 'wait_handover'].index(key)}",
                label=label if k == 0 else None,
                s=14,
            )
    ax.set_yticks(range(len(library.names)), library.names)
    ax.set_xlabel("time since the onset of the human movement [s]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "reaction_time.png", dpi=90)
    plt.close(fig)
    cmd = "python experiments/reaction_time.py" + (" --quick" if args.quick else "")
    write_result(
        args.out,
        "reaction_time",
        "Reaction time in the closed loop",
        f"Command: `{cmd}` (method {args.method}); mean ± std over trials.\n\n{table}\n\n"
        "![start and handover times](reaction_time.png)",
    )
    return table


if __name__ == "__main__":
    main()
