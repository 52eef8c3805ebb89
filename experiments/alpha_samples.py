"""How many alpha grid points are needed: error and time for A in {2, ..., 100}, per layout.

Plate handover, leave-one-out, first 50 % observed through the motion-capture model at
10 Hz; recognition among the three tasks (plug-in rule), final robot pose of the recognised
task. Time: one ``recognize`` call (3 tasks x A alphas) plus the final prediction, median.
Both grid layouts (``spacing``): the default, evenly in log alpha, and the paper's prior
quantiles.

Run: ``python -m experiments.alpha_samples [--quick] [--n-jobs 2]``.
"""

from __future__ import annotations

import time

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
GRID_SIZES = (2, 3, 5, 10, 25, 35, 50, 100)
SPACINGS = ("log", "quantile")


def fold(args: tuple) -> list[dict]:
    """Every grid size for one held-out demonstration."""
    data, i, seed, sizes = args
    demos = data[TASK]
    test = demos[i]
    models = {n: pf.InteractionProMP.fit(d, obs_noise=MOCAP_NOISE) for n, d in data.items()}
    models[TASK] = pf.InteractionProMP.fit(demos[:i] + demos[i + 1 :], obs_noise=MOCAP_NOISE)
    library = pf.TaskLibrary(models)
    y_all = MocapModel().observe(test.t, test.human, np.random.default_rng(seed + i))
    idx = np.arange(0, int(0.5 * test.n_steps), 5)
    t, y = test.t[idx], y_all[idx]
    true_alpha = models[TASK].duration / test.duration
    rows = []
    for spacing in SPACINGS:
        for size in sizes:
            library.recognize(t, y, n_alpha=size, spacing=spacing)  # warm the grid cache
            start = time.perf_counter()
            rec = library.recognize(t, y, n_alpha=size, spacing=spacing)
            final = rec.final_pose(average=False).robot.mean[0]
            elapsed = time.perf_counter() - start
            rows.append(
                {
                    "spacing": spacing,
                    "A": size,
                    "error": rms_deg(final, test.robot[-1]),
                    "time": elapsed,
                    "correct": rec.task == TASK,
                    "alpha_error": abs(rec.map_alpha[TASK] - true_alpha),
                }
            )
    return rows


def main(argv: list[str] | None = None) -> str:
    """Run, write ``alpha_samples.md`` / ``.png``; return the table."""
    args = parser(__doc__).parse_args(argv)
    data = assembly_data(args.seed)
    sizes = (2, 5, 25) if args.quick else GRID_SIZES
    folds = range(3) if args.quick else range(len(data[TASK]))
    rows = [
        r
        for rs in parallel_map(
            fold, [(data, i, args.seed, sizes) for i in folds], args.n_jobs, "folds"
        )
        for r in rs
    ]
    table_rows, curves = [], {s: [] for s in SPACINGS}
    for spacing in SPACINGS:
        for size in sizes:
            sel = [r for r in rows if r["A"] == size and r["spacing"] == spacing]
            t_ms = np.median([r["time"] for r in sel]) * 1e3
            curves[spacing].append((size, np.mean([r["error"] for r in sel]), t_ms))
            table_rows.append(
                [
                    spacing,
                    size,
                    mean_std([r["error"] for r in sel]),
                    mean_std([r["alpha_error"] for r in sel], 3),
                    f"{np.mean([r['correct'] for r in sel]):.2f}",
                    f"{t_ms:.1f}",
                ]
            )
    table = markdown_table(
        [
            "grid layout",
            "alpha grid size A",
            "final joint error [deg]",
            "abs(alpha* - alpha)",
            "task recognised",
            "recognize + predict, median [ms]",
        ],
        table_rows,
    )
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    twin = ax.twinx()
    for spacing, style in zip(SPACINGS, ("-", ":"), strict=True):
        c = np.array(curves[spacing])
        ax.semilogx(c[:, 0], c[:, 1], "o" + style, color="C0", label=f"error, {spacing}")
        twin.semilogx(c[:, 0], c[:, 2], "s" + style, color="C1", label=f"time, {spacing}")
    ax.set_xlabel("alpha grid size A")
    ax.set_ylabel("final joint error [deg]")
    twin.set_ylabel("time [ms]", color="C1")
    ax.legend(loc="upper center", fontsize=7)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "alpha_samples.png", dpi=90)
    plt.close(fig)
    write_result(
        args.out,
        "alpha_samples",
        "Number of alpha grid points",
        f"Command: `python -m experiments.alpha_samples{' --quick' if args.quick else ''}`\n\n"
        f"{table}\n\n![error and time against A](alpha_samples.png)",
    )
    return table


if __name__ == "__main__":
    main()
