"""Fig. 4 analogue: hold-screwdriver task, leave-one-out, final robot joint error.

(a) time-aligned (DTW) model conditioned at the end of the human movement; phase
estimation from 5 randomly spaced samples within (b) the first 25 % and (c) the first 50 %
of the movement (5 mm noise, 25 alpha grid points, MAP alpha). Error: RMS over the 7 robot
joints of the predicted final pose against the held-out demonstration's, in degrees.

Run: ``python -m experiments.fig4_screwdriver [--quick] [--n-jobs 2]``.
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
from phasefilter.sim.observe import MOCAP_NOISE

TASK = "hold_screwdriver"
PAPER = {
    "time-aligned, end": "2.1 ± 6.7",
    "phase, 5 samples in 25%": "6.8 ± 11.3",
    "phase, 5 samples in 50%": "2.0 ± 5.7",
}


def fold(args: tuple) -> dict:
    """One leave-one-out fold: errors of the three methods and their band predictions."""
    demos, i, seed = args
    test = demos[i]
    train = demos[:i] + demos[i + 1 :]
    rng = np.random.default_rng(seed + i)
    model = pf.InteractionProMP.fit(train, obs_noise=MOCAP_NOISE)
    aligned = pf.TimeAlignedProMP.fit(train, obs_noise=MOCAP_NOISE)
    noisy = test.human + rng.normal(0.0, MOCAP_NOISE, test.human.shape)
    out = {}
    post = aligned.condition(test.t, noisy)
    out["time-aligned, end"] = (post, aligned.promp, post.alpha)
    for fraction in (0.25, 0.5):
        last = max(int(fraction * test.n_steps), 5)
        idx = np.sort(rng.choice(last, 5, replace=False))
        posterior = pf.alpha_posterior(model, test.t[idx], noisy[idx], n_alpha=25)
        alpha = posterior.map_alpha
        cond = model.condition(test.t[idx], noisy[idx], alpha)
        out[f"phase, 5 samples in {fraction:.0%}"] = (cond, model, alpha, idx)
    result = {}
    for name, (post, promp, alpha, *rest) in out.items():
        final = promp.final_pose(post).robot
        result[name] = {
            "error": rms_deg(final.mean[0], test.robot[-1]),
            "width": float(np.degrees(2 * final.std[0]).mean()),
            "bands": promp.predict(test.t, post, alpha),
            "seen": rest[0] if rest else np.array([test.n_steps - 1]),
        }
    return {"i": i, "test": test, "methods": result}


def main(argv: list[str] | None = None) -> str:
    """Run, write ``fig4_screwdriver.md`` and ``fig4_screwdriver.png``; return the table."""
    args = parser(__doc__).parse_args(argv)
    demos = assembly_data(args.seed)[TASK]
    folds = range(3) if args.quick else range(len(demos))
    results = parallel_map(fold, [(demos, i, args.seed) for i in folds], args.n_jobs, "folds")
    names = list(PAPER)
    rows = []
    for name in names:
        errors = [r["methods"][name]["error"] for r in results]
        widths = [r["methods"][name]["width"] for r in results]
        rows.append([name, len(errors), mean_std(errors), mean_std(widths), PAPER[name]])
    table = markdown_table(
        [
            "method",
            "folds",
            "final joint error [deg] (mean ± std)",
            "final ±2σ [deg]",
            "paper [deg]",
        ],
        rows,
    )
    plt = pyplot()
    show = results[0]
    test = show["test"]
    fig, axes = plt.subplots(3, 10, figsize=(22, 6.5), sharex="row")
    for r, name in enumerate(names):
        entry = show["methods"][name]
        bands = entry["bands"]
        lower, upper = bands.band(2.0)
        for d in range(10):
            ax = axes[r, d]
            ax.fill_between(bands.t, lower[:, d], upper[:, d], alpha=0.3, color="C0", lw=0)
            ax.plot(bands.t, bands.mean[:, d], color="C0")
            ax.plot(test.t, test.dofs[:, d], color="k", lw=1)
            if d < 3:
                ax.plot(test.t[entry["seen"]], test.human[entry["seen"], d], "o", color="C3", ms=3)
            ax.set_title(("human " + "xyz"[d]) if d < 3 else f"robot q{d - 2}", fontsize=8)
            ax.tick_params(labelsize=6)
        axes[r, 0].set_ylabel(name, fontsize=8)
    fig.suptitle(
        f"{TASK}, held-out demo {show['i']}: ±2σ bands (blue), truth (black), "
        "observed samples (red)"
    )
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "fig4_screwdriver.png", dpi=80)
    plt.close(fig)
    write_result(
        args.out,
        "fig4_screwdriver",
        "Fig. 4 analogue: hold screwdriver, leave-one-out",
        f"Command: `python -m experiments.fig4_screwdriver{' --quick' if args.quick else ''}`\n\n"
        f"{table}\n\n![bands](fig4_screwdriver.png)",
    )
    return table


if __name__ == "__main__":
    main()
