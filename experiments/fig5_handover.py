"""Fig. 5 analogue: plate handover, leave-one-out, error against the observed fraction.

Each held-out plate-handover demonstration is observed through the motion-capture model
(10 Hz: every 5th frame, 5 mm noise, dropouts and occlusion bursts) for the first 10 / 25 /
50 / 80 % of its duration. The task is recognised among all three tasks (the plate model
refitted without the held-out demo) with 25 alpha grid points, and the final robot pose of
the recognised task is predicted. Methods: the paper's (plug-in rule, MAP alpha), the
marginal rule with the prediction averaged over the alpha posterior, the joint
phase-and-weights Kalman filter, and the time-aligned model conditioned at the end.
Reported: final joint error (RMS over 7 joints) and the final ±2σ width (mean over joints).

Run: ``python -m experiments.fig5_handover [--quick] [--n-jobs 2]``.
"""

from __future__ import annotations

import numpy as np

import phasefilter as pf
from experiments._common import (
    assembly_data,
    markdown_table,
    mean_std,
    parallel_map,
    parser,
    pyplot,
    rms_deg,
    write_result,
)
from phasefilter.sim.observe import MOCAP_NOISE, MocapModel

TASK = "plate_handover"
FRACTIONS = (0.1, 0.25, 0.5, 0.8)
METHODS = ("paper: plugin rule, MAP alpha", "marginal rule, alpha-averaged", "kalman filter")


def _final(dist: pf.TrajectoryDistribution, truth: np.ndarray) -> tuple[float, float]:
    robot = dist.robot
    return rms_deg(robot.mean[0], truth), float(np.degrees(2 * robot.std[0]).mean())


def fold(args: tuple) -> list[dict]:
    """All fractions and methods for one held-out demonstration."""
    data, i, seed = args
    demos = data[TASK]
    test = demos[i]
    train = demos[:i] + demos[i + 1 :]
    models = {
        n: pf.InteractionProMP.fit(d, obs_noise=MOCAP_NOISE) for n, d in data.items() if n != TASK
    }
    models[TASK] = pf.InteractionProMP.fit(train, obs_noise=MOCAP_NOISE)
    library = pf.TaskLibrary({n: models[n] for n in data})
    rng = np.random.default_rng(seed + i)
    y_all = MocapModel().observe(test.t, test.human, rng)
    truth = test.robot[-1]
    rows = []
    aligned = pf.TimeAlignedProMP.fit(train, obs_noise=MOCAP_NOISE)
    err, width = _final(aligned.promp.final_pose(aligned.condition(test.t[::5], y_all[::5])), truth)
    rows.append(
        {
            "method": "time-aligned, end",
            "fraction": 1.0,
            "error": err,
            "width": width,
            "correct": True,
        }
    )
    for fraction in FRACTIONS:
        idx = np.arange(0, max(int(fraction * test.n_steps), 1), 5)
        t, y = test.t[idx], y_all[idx]
        for name, rule, average in (
            ("paper: plugin rule, MAP alpha", "plugin", False),
            ("marginal rule, alpha-averaged", "marginal", True),
        ):
            rec = library.recognize(t, y, n_alpha=25, rule=rule)
            err, width = _final(rec.final_pose(average=average), truth)
            rows.append(
                {
                    "method": name,
                    "fraction": fraction,
                    "error": err,
                    "width": width,
                    "correct": rec.task == TASK,
                }
            )
        online = pf.OnlineFilter(library, "kalman")
        for tj, yj in zip(t, y, strict=True):
            belief = online.update(tj, yj)
        err, width = _final(online.final_pose(), truth)
        rows.append(
            {
                "method": "kalman filter",
                "fraction": fraction,
                "error": err,
                "width": width,
                "correct": belief.task == TASK,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> str:
    """Run, write ``fig5_handover.md`` / ``.png``; return the table."""
    args = parser(__doc__).parse_args(argv)
    data = assembly_data(args.seed)
    folds = range(3) if args.quick else range(len(data[TASK]))
    rows = [
        r
        for fold_rows in parallel_map(
            fold, [(data, i, args.seed) for i in folds], args.n_jobs, "folds"
        )
        for r in fold_rows
    ]
    table_rows = []
    stats: dict = {}
    for method in ("time-aligned, end", *METHODS):
        for fraction in (1.0,) if method.startswith("time") else FRACTIONS:
            sel = [r for r in rows if r["method"] == method and r["fraction"] == fraction]
            errors = [r["error"] for r in sel]
            widths = [r["width"] for r in sel]
            stats[method, fraction] = (np.mean(errors), np.std(errors), np.mean(widths))
            table_rows.append(
                [
                    method,
                    f"{fraction:.0%}",
                    len(sel),
                    mean_std(errors),
                    mean_std(widths),
                    f"{np.mean([r['correct'] for r in sel]):.2f}",
                ]
            )
    table = markdown_table(
        [
            "method",
            "observed",
            "folds",
            "final joint error [deg]",
            "final ±2σ [deg]",
            "task recognised",
        ],
        table_rows,
    )
    plt = pyplot()
    fig, (ax_e, ax_w) = plt.subplots(1, 2, figsize=(10, 3.6))
    x = np.array(FRACTIONS) * 100
    for k, method in enumerate(METHODS):
        m = np.array([stats[method, f] for f in FRACTIONS])
        ax_e.errorbar(x + 1.2 * (k - 1), m[:, 0], m[:, 1], marker="o", capsize=3, label=method)
        ax_w.plot(x, m[:, 2], marker="o", label=method)
    base = stats["time-aligned, end", 1.0]
    for ax, value in ((ax_e, base[0]), (ax_w, base[2])):
        ax.axhline(value, color="k", ls="--", lw=1, label="time-aligned, at the end")
        ax.set_xlabel("observed part of the movement [%]")
    ax_e.set_ylabel("final joint error [deg]")
    ax_w.set_ylabel("final ±2σ width [deg]")
    ax_e.legend(fontsize=7)
    fig.suptitle(f"{TASK}: leave-one-out over {len(folds)} demonstrations")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "fig5_handover.png", dpi=90)
    plt.close(fig)
    write_result(
        args.out,
        "fig5_handover",
        "Fig. 5 analogue: plate handover, leave-one-out",
        f"Command: `python -m experiments.fig5_handover{' --quick' if args.quick else ''}`\n\n"
        f"{table}\n\n![error vs observed fraction](fig5_handover.png)",
    )
    return table


if __name__ == "__main__":
    main()
