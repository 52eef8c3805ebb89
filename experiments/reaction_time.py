"""Reaction time in the closed loop: act on the online belief, or wait for the end.

Seeded unseen trials of each task are played through the simulated arm
(``phasefilter.sim.scenario``) under three policies, all within the same joint speed and
acceleration limits (the iiwa's, ``phasefilter.sim.limits``):

- *phase*: the online filter (grid, default go thresholds) and the arm following the
  predicted robot motion from the moment the belief is confident;
- *wait, replay*: wait for the end of the human movement, then replay the time-aligned
  model's robot motion at the demonstrated pace;
- *wait, fastest*: wait for the end, then go straight to the same conditioned final pose
  as fast as the limits allow (each joint's time-optimal motion) - the fair baseline.

Reported per task: arm start and handover times (the handover: the arm at its final pose
and the hand arrived), the gain over each baseline (s and % of that baseline's handover
time), joint error and hand distance at the handover, and how often the limits changed the
phase policy's motion. Then the trade-off: the go thresholds (task probability, relative
phase std) swept on the same seeded trials; per threshold the mean handover time, the rate
of starts towards a wrong task and the final hand distance (figure ``tradeoff.png``).

Run: ``python -m experiments.reaction_time [--quick] [--n-jobs 2]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import phasefilter as pf
from experiments._common import (
    markdown_table,
    mean_std,
    parallel_map,
    parser,
    pyplot,
    write_result,
)
from phasefilter.inference import DEFAULT_METHOD, estimator_names
from phasefilter.sim.observe import MOCAP_NOISE

P_THRESHOLDS = (0.5, 0.7, 0.9, 0.97, 0.995)
STD_THRESHOLDS = (0.05, 0.1, 0.2)
DEFAULT = (0.9, 0.1)  # LoopConfig's defaults
#: The arm at its limits, and at a quarter of them (a collaborative speed reduction): the
#: go threshold matters only once the arm's motion is as long as what is left of the human's.
SPEED_SCALES = (1.0, 0.25)


def _summary(result) -> dict:
    return {
        "start": result.reaction_time,
        "handover": result.handover_time,
        "task": result.task,
        "error": result.final_joint_error_deg,
        "distance": result.handover_distance_cm,
        "limited": result.limited_fraction,
    }


def run(args: tuple) -> dict:
    """One trial through the policies asked for (its own simulator: safe in a worker)."""
    from phasefilter.sim.arm import ArmSimulator
    from phasefilter.sim.assembly import assembly_trial
    from phasefilter.sim.scenario import LoopConfig, run_phase_policy, run_wait_policy

    library, aligned, name, seed, method, thresholds, scale = args
    rng = np.random.default_rng(seed)
    out = {"task_true": name, "seed": seed, "thresholds": list(thresholds), "scale": scale}
    with ArmSimulator() as sim:
        trial = assembly_trial(sim, name, rng)
        limits = sim.limits.scaled(scale) if scale != 1.0 else sim.limits
        out["duration"] = trial.duration
        out["limits"] = limits
        for p, s in thresholds:
            config = LoopConfig(
                method=method, p_threshold=p, phase_rel_std_threshold=s, limits=limits
            )
            result = run_phase_policy(
                sim, library, trial, name, np.random.default_rng(seed + 1), config
            )
            out[("phase", p, s)] = _summary(result)
        for motion in ("replay", "direct"):
            result = run_wait_policy(
                sim,
                library,
                aligned,
                trial,
                name,
                np.random.default_rng(seed + 1),
                LoopConfig(method=method, limits=limits),
                motion=motion,
            )
            out[motion] = _summary(result)
    return out


def main_table(results: list[dict], names: tuple[str, ...]) -> str:
    """Per task: the phase policy at the default thresholds against both baselines."""
    rows = []
    key = ("phase", *DEFAULT)
    for name in (*names, "all"):
        sel = [r for r in results if name in ("all", r["task_true"])]
        phase = np.array([r[key]["handover"] for r in sel])
        row = [name, len(sel), f"{np.mean([r[key]['task'] == r['task_true'] for r in sel]):.2f}"]
        row += [mean_std([r["duration"] for r in sel]), mean_std([r[key]["start"] for r in sel])]
        row.append(mean_std(phase))
        for motion in ("replay", "direct"):
            wait = np.array([r[motion]["handover"] for r in sel])
            gain = wait - phase
            row += [mean_std(wait), mean_std(gain), mean_std(100 * gain / wait, 0)]
        row += [
            mean_std([r[key]["error"] for r in sel]),
            mean_std([r["direct"]["error"] for r in sel]),
            mean_std([r[key]["distance"] for r in sel], 1),
            mean_std([100 * r[key]["limited"] for r in sel], 0),
        ]
        rows.append(row)
    return markdown_table(
        [
            "task",
            "trials",
            "recognised",
            "human movement [s]",
            "arm starts [s]",
            "handover [s]",
            "wait, replay: handover [s]",
            "sooner than replay [s]",
            "sooner than replay [%]",
            "wait, fastest: handover [s]",
            "sooner than fastest [s]",
            "sooner than fastest [%]",
            "joint error [deg]",
            "wait, fastest: joint error [deg]",
            "hand distance [cm]",
            "steps limited [%]",
        ],
        rows,
    )


def tradeoff(results: list[dict]) -> tuple[list[dict], str]:
    """Per threshold pair: mean handover, wrong-start rate, hand distance."""
    points = []
    for p in P_THRESHOLDS:
        for s in STD_THRESHOLDS:
            if not all(("phase", p, s) in r for r in results):
                continue
            runs = [r[("phase", p, s)] for r in results]
            handover = np.array([x["handover"] for x in runs])
            started = [x for x in runs if np.isfinite(x["start"])]
            wrong = np.mean([r[("phase", p, s)]["task"] != r["task_true"] for r in results])
            points.append(
                {
                    "p": p,
                    "s": s,
                    "handover": float(np.nanmean(handover)),
                    "reached": float(np.isfinite(handover).mean()),
                    "start": float(np.mean([x["start"] for x in started])) if started else np.nan,
                    "wrong": float(wrong),
                    "distance": float(np.mean([x["distance"] for x in runs])),
                }
            )
    table = markdown_table(
        [
            "p threshold",
            "phase std threshold",
            "arm starts [s]",
            "handover [s]",
            "reached",
            "started towards a wrong task",
            "hand distance [cm]",
        ],
        [
            [
                f"{q['p']:g}" + (" (default)" if (q["p"], q["s"]) == DEFAULT else ""),
                f"{q['s']:g}",
                f"{q['start']:.2f}",
                f"{q['handover']:.2f}",
                f"{q['reached']:.2f}",
                f"{q['wrong']:.3f}",
                f"{q['distance']:.2f}",
            ]
            for q in points
        ],
    )
    return points, table


def plot_tradeoff(
    points: list[dict], baselines: dict[str, float], path: Path, scale: float
) -> None:
    """Per threshold pair: wrong starts and hand distance against the handover time, and
    wrong starts against the start time (which moves even when the handover cannot)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    waits = ", ".join(f"{name} {t:.2f} s" for name, t in baselines.items())
    fig.suptitle(
        f"go thresholds, arm at {100 * scale:.0f} % of its limits (mean handover when waiting: "
        f"{waits})",
        fontsize=9,
    )
    panels = (
        ("handover", "wrong", "mean handover time [s]", "trials started towards a wrong task"),
        ("handover", "distance", "mean handover time [s]", "final hand - end-effector [cm]"),
        ("start", "wrong", "mean time the arm starts [s]", "trials started towards a wrong task"),
    )
    default = next(q for q in points if (q["p"], q["s"]) == DEFAULT)
    for ax, (xkey, ykey, xlabel, ylabel) in zip(axes, panels, strict=True):
        for k, s in enumerate(STD_THRESHOLDS):
            sel = [q for q in points if q["s"] == s]
            ax.plot(
                [q[xkey] for q in sel],
                [q[ykey] for q in sel],
                "o-",
                color=f"C{k}",
                label=f"phase std ≤ {s:g}",
            )
            for q in sel:
                ax.annotate(
                    f"{q['p']:g}",
                    (q[xkey], q[ykey]),
                    fontsize=6,
                    xytext=(2, 2),
                    textcoords="offset points",
                )
        ax.plot(default[xkey], default[ykey], "*", ms=14, color="k", label="default")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.ticklabel_format(axis="x", useOffset=False)
    axes[0].legend(fontsize=7, title="labels: p threshold", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> str:
    """Run, write ``reaction_time.md`` and the figures; return the main table."""
    p = parser(__doc__)
    p.add_argument("--trials", type=int, default=20, help="trials per task (main table)")
    p.add_argument("--sweep-trials", type=int, default=10, help="trials per task (trade-off)")
    p.add_argument("--method", choices=estimator_names(), default=DEFAULT_METHOD)
    args = p.parse_args(argv)
    from phasefilter.sim.assembly import make_assembly_dataset

    data = make_assembly_dataset(args.seed)
    library = pf.TaskLibrary.fit(data, obs_noise=MOCAP_NOISE)
    aligned = {n: pf.TimeAlignedProMP.fit(d, obs_noise=MOCAP_NOISE) for n, d in data.items()}
    n_trials = 1 if args.quick else args.trials
    n_sweep = 1 if args.quick else args.sweep_trials
    sweep = [(q, s) for q in P_THRESHOLDS for s in STD_THRESHOLDS]
    if args.quick:
        sweep = [(0.5, 0.2), DEFAULT, (0.995, 0.05)]
    scales = SPEED_SCALES[:1] if args.quick else SPEED_SCALES  # quick: full speed only
    jobs = []
    for scale in scales:
        for j, name in enumerate(library.names):
            for k in range(n_trials if scale == 1.0 else n_sweep):
                thresholds = sweep if k < n_sweep else [DEFAULT]
                seed = 10_000 + 97 * k + 7919 * j
                jobs.append((library, aligned, name, seed, args.method, thresholds, scale))
    results = parallel_map(run, jobs, args.n_jobs, "closed-loop trials")
    full_speed = [r for r in results if r["scale"] == 1.0]
    limits = full_speed[0]["limits"]
    table = main_table(full_speed, library.names)
    args.out.mkdir(parents=True, exist_ok=True)
    plot_times(full_speed, library.names, args.out / "reaction_time.png")
    sweeps = []
    for scale in scales:
        swept = [r for r in results if r["scale"] == scale and len(r["thresholds"]) == len(sweep)]
        points, sweep_table = tradeoff(swept)
        baselines = {
            "wait, replay": float(np.nanmean([r["replay"]["handover"] for r in swept])),
            "wait, fastest": float(np.nanmean([r["direct"]["handover"] for r in swept])),
        }
        suffix = "" if scale == 1.0 else f"_speed{scale:g}"
        if any((q["p"], q["s"]) == DEFAULT for q in points):
            plot_tradeoff(points, baselines, args.out / f"tradeoff{suffix}.png", scale)
        sweeps.append(
            f"Trade-off of the go thresholds, arm at {100 * scale:.0f} % of its speed and "
            f"acceleration limits ({len(swept)} trials, the same for every pair; the baselines "
            f"on them: wait-replay {baselines['wait, replay']:.2f} s, wait-fastest "
            f"{baselines['wait, fastest']:.2f} s; the person stops at "
            f"{np.mean([r['duration'] for r in swept]):.2f} s):\n\n{sweep_table}\n\n"
            f"![trade-off](tradeoff{suffix}.png)"
        )
    speeds = ", ".join(f"{np.degrees(v):.0f}" for v in limits.velocity)
    accels = ", ".join(f"{a:.2f}" for a in limits.acceleration)
    cmd = "python -m experiments.reaction_time" + (" --quick" if args.quick else "")
    body = (
        f"Command: `{cmd}` (method {args.method}); mean ± std over trials. Joint limits of "
        f"every policy: speed {speeds} deg/s, acceleration {accels} rad/s² ({limits.source}).\n\n"
        f"{table}\n\n![start and handover times](reaction_time.png)\n\n" + "\n\n".join(sweeps)
    )
    write_result(args.out, "reaction_time", "Reaction time in the closed loop", body)
    return table


def plot_times(results: list[dict], names: tuple[str, ...], path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.4))
    key = ("phase", *DEFAULT)
    series = (
        ("arm starts", lambda r: r[key]["start"], "o"),
        ("handover", lambda r: r[key]["handover"], "s"),
        ("wait, fastest: handover", lambda r: r["direct"]["handover"], "^"),
        ("wait, replay: handover", lambda r: r["replay"]["handover"], "x"),
    )
    for k, name in enumerate(names):
        sel = [r for r in results if r["task_true"] == name]
        for c, (label, get, marker) in enumerate(series):
            ax.scatter(
                [get(r) for r in sel],
                np.full(len(sel), k) + 0.12 * (c - 1.5),
                marker=marker,
                color=f"C{c}",
                label=label if k == 0 else None,
                s=14,
            )
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("time since the onset of the human movement [s]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
