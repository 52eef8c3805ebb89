"""Real recorded interactions: NuiSI v2 (Nuitrack skeletons of two people).

Data: ``../shared/data/nuisi_v2/nuisi_v2.npz`` by default (``--data``); it comes from the
public repository souljaboy764/nuisi_dataset (V. Prasad, TU Darmstadt; AGPL-3.0) and is
never copied into this repository. 44 recordings of 4 interactions (waving, handshake,
rocket and parachute fist bumps) at 29.5 Hz with natural speed differences.

Roles: the observed "human" is one agent's wrist (P = 3), the "robot" is the other agent's
arm (collar, shoulder, elbow, wrist: Q = 12); then the roles swapped.

Observation protocol: every frame is kept with probability 1/3 (an irregular stream of
9.8 Hz on average) and occlusion bursts hide all or some components (0.3 bursts per second
of 0.1-0.4 s); the skeleton's own noise is left as it is. A test recording is observed up
to a fraction f of its duration.

Metrics, per fraction: recognition accuracy (4 tasks); the partner's wrist error (cm) as
the RMSE over the not-yet-observed rest of the motion and at the end, for the method and
three baselines, all with the right task: the prior mean at the method's estimated timing,
the prior mean at the true timing (alpha from the true duration), and the time-aligned
(DTW) model conditioned on the last sample (meaningful at f = 1 only); and the alpha error.

Run: ``python experiments/nuisi.py [--quick] [--n-jobs 2] [--data PATH]``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table, parallel_map, parser, pyplot, write_result  # noqa: E402

import phasefilter as pf  # noqa: E402
from phasefilter.sim.observe import MocapModel  # noqa: E402

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "nuisi_v2" / "nuisi_v2.npz"
ROLES = {
    "agent1 observed": (slice(9, 12), slice(12, 24)),
    "agent2 observed": (slice(21, 24), slice(0, 12)),
}
PARTNER_WRIST = slice(3 + 9, 3 + 12)  # columns of the partner's wrist in (human | robot)
FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
STREAM = MocapModel(noise_std=0.0, dropout=2 / 3, burst_rate=0.3)


@dataclass(frozen=True)
class Variant:
    """Settings of the method under test."""

    name: str
    obs_noise: float = 0.0
    shrinkage: float = 0.02
    n_alpha: int = 25
    widen: float = 1.5
    average: bool = False
    method: str = "grid"
    rule: str = "plugin"


VARIANTS = (
    Variant("plain (paper): MAP alpha, 25 pts, widen 1.5, noise = residual"),
    Variant("denser, wider grid: 100 pts, widen 3", n_alpha=100, widen=3.0),
    Variant("+ 3 cm sensor noise", obs_noise=0.03),
    Variant("shrinkage 0.3", shrinkage=0.3),
    Variant("average over the alpha posterior", average=True),
    Variant(
        "3 cm noise + averaging + marginal rule", obs_noise=0.03, average=True, rule="marginal"
    ),
    Variant("kalman filter", method="kalman"),
    Variant("kalman filter + 3 cm noise", method="kalman", obs_noise=0.03),
)


def load_nuisi(
    path: Path, role: str
) -> tuple[list[pf.Demonstration], np.ndarray, np.ndarray, list[str]]:
    """Demonstrations, labels, split and class names of NuiSI v2 for one role assignment."""
    if not Path(path).exists():
        raise FileNotFoundError(
            f"NuiSI v2 not found at {path}; get traj_data.npz from the public repository "
            "souljaboy764/nuisi_dataset (AGPL-3.0) and repack it, or pass --data"
        )
    with np.load(path, allow_pickle=False) as data:
        frames, offsets = data["frames"], data["offsets"]
        labels, split = data["labels"], data["split"]
        names = [str(n) for n in data["class_names"]]
        rate = float(data["frame_rate_hz"])
    human_cols, robot_cols = ROLES[role]
    demos = []
    for i in range(labels.size):
        seg = frames[offsets[i] : offsets[i + 1]]
        demos.append(
            pf.Demonstration(np.arange(seg.shape[0]) / rate, seg[:, human_cols], seg[:, robot_cols])
        )
    return demos, labels, split, names


def _fit(
    demos: list, labels: np.ndarray, names: list[str], keep: np.ndarray, variant: Variant
) -> pf.TaskLibrary:
    by_task = {
        n: [d for d, lab, k in zip(demos, labels, keep, strict=True) if lab == c and k]
        for c, n in enumerate(names)
    }
    return pf.TaskLibrary.fit(by_task, obs_noise=variant.obs_noise, shrinkage=variant.shrinkage)


def _rmse_cm(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(100 * np.sqrt(np.mean(np.sum((pred - truth) ** 2, axis=-1))))


def evaluate_one(args: tuple) -> list[dict]:
    """One test recording, every fraction, one variant."""
    demos, labels, names, train_mask, i, variant, seed, fractions = args
    library = _fit(demos, labels, names, train_mask, variant)
    test, task = demos[i], names[labels[i]]
    model = library[task]
    true_alpha = model.duration / test.duration
    y_all = STREAM.observe(test.t, test.human, np.random.default_rng(seed + 31 * i))
    seen_any = ~np.isnan(y_all).all(axis=1)
    truth = test.dofs[:, PARTNER_WRIST]
    aligned = None
    rows = []
    online = pf.OnlineFilter(library, "kalman") if variant.method == "kalman" else None
    fed = 0
    for f in fractions:
        cut = test.t <= f * test.duration + 1e-9
        idx = np.flatnonzero(cut & seen_any)
        if idx.size == 0:
            continue
        t, y = test.t[idx], y_all[idx]
        rest = np.flatnonzero(~cut)
        if online is not None:
            for j in idx[fed:]:
                belief = online.update(test.t[j], y_all[j])
            fed = idx.size
            recognised = belief.task
            alpha = belief.alpha[task].value
            pred = online.predict(test.t, task).mean[:, PARTNER_WRIST]
        else:
            rec = library.recognize(
                t, y, n_alpha=variant.n_alpha, rule=variant.rule, widen=variant.widen
            )
            recognised = rec.task
            alpha = rec.alpha[task] if not variant.average else rec.phase_posterior(task).mean
            pred = rec.predict(test.t, task, average=variant.average).mean[:, PARTNER_WRIST]
        prior_est = model.predict(test.t, alpha=max(alpha, 1e-3)).mean[:, PARTNER_WRIST]
        prior_true = model.predict(test.t, alpha=true_alpha).mean[:, PARTNER_WRIST]
        row = {
            "i": i,
            "fraction": f,
            "correct": recognised == task,
            "alpha_error": abs(alpha - true_alpha) / true_alpha,
            "end": _rmse_cm(pred[-1], truth[-1]),
            "end_prior_est": _rmse_cm(prior_est[-1], truth[-1]),
            "end_prior_true": _rmse_cm(prior_true[-1], truth[-1]),
        }
        if rest.size:
            row.update(
                rest=_rmse_cm(pred[rest], truth[rest]),
                rest_prior_est=_rmse_cm(prior_est[rest], truth[rest]),
                rest_prior_true=_rmse_cm(prior_true[rest], truth[rest]),
            )
        if f == 1.0:
            if aligned is None:
                keep = [
                    d
                    for d, lab, k in zip(demos, labels, train_mask, strict=True)
                    if lab == labels[i] and k
                ]
                aligned = pf.TimeAlignedProMP.fit(keep, obs_noise=max(variant.obs_noise, 0.01))
            ta = aligned.predict(test.t, aligned.condition(t, y)).mean[:, PARTNER_WRIST]
            row["end_aligned"] = _rmse_cm(ta[-1], truth[-1])
        rows.append(row)
    return rows


def run_protocol(
    demos, labels, split, names, variant, protocol, seed, n_jobs, fractions, limit=None
):
    """All test recordings of one protocol ('split' or 'loo')."""
    n = labels.size
    if protocol == "split":
        tests = np.flatnonzero(split == "test")
        jobs = [
            (demos, labels, names, split == "train", int(i), variant, seed, fractions)
            for i in tests
        ]
    else:
        tests = np.arange(n)
        jobs = [
            (demos, labels, names, np.arange(n) != i, int(i), variant, seed, fractions)
            for i in tests
        ]
    if limit is not None:
        jobs = jobs[:limit]
    return [
        r
        for rs in parallel_map(evaluate_one, jobs, n_jobs, f"{protocol}: {variant.name[:28]}")
        for r in rs
    ]


def _mean(rows, key):
    vals = [r[key] for r in rows if key in r]
    return float(np.mean(vals)) if vals else float("nan")


def main(argv: list[str] | None = None) -> str:
    """Run, write ``nuisi.md`` and figures; return the markdown body."""
    p = parser(__doc__)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    args = p.parse_args(argv)
    fractions = (0.3, 0.6, 1.0) if args.quick else FRACTIONS
    variants = VARIANTS[:1] + VARIANTS[5:6] if args.quick else VARIANTS
    roles = list(ROLES)[:1] if args.quick else list(ROLES)
    limit = 8 if args.quick else None
    sections, summary = [], []
    plain_curves = {}
    for role in roles:
        demos, labels, split, names = load_nuisi(args.data, role)
        for protocol in ("split",) if args.quick else ("split", "loo"):
            rows_v = {
                v.name: run_protocol(
                    demos,
                    labels,
                    split,
                    names,
                    v,
                    protocol,
                    args.seed,
                    args.n_jobs,
                    fractions,
                    limit,
                )
                for v in variants
            }
            plain = rows_v[variants[0].name]
            acc_rows = []
            for v in variants:
                rows = rows_v[v.name]
                acc_rows.append(
                    [v.name]
                    + [
                        f"{_mean([r for r in rows if r['fraction'] == f], 'correct'):.2f}"
                        for f in fractions
                    ]
                )
            err_rows = []
            for f in fractions:
                sel = [r for r in plain if r["fraction"] == f]
                err_rows.append(
                    [
                        f"{f:.0%}",
                        len(sel),
                        f"{_mean(sel, 'correct'):.2f}",
                        f"{_mean(sel, 'rest'):.1f}",
                        f"{_mean(sel, 'rest_prior_est'):.1f}",
                        f"{_mean(sel, 'rest_prior_true'):.1f}",
                        f"{_mean(sel, 'end'):.1f}",
                        f"{_mean(sel, 'end_prior_est'):.1f}",
                        f"{_mean(sel, 'end_prior_true'):.1f}",
                        f"{_mean(sel, 'end_aligned'):.1f}" if f == 1.0 else "n/a",
                        f"{_mean(sel, 'alpha_error'):.3f}",
                    ]
                )
            plain_curves[role, protocol] = [
                (_mean([r for r in plain if r["fraction"] == f], "correct")) for f in fractions
            ]
            gap_rows = []
            mid = [f for f in fractions if 0.25 <= f <= 0.75]
            for v in variants:
                sel = [r for r in rows_v[v.name] if r["fraction"] in mid]
                gap_rows.append(
                    [
                        v.name,
                        f"{_mean(sel, 'correct'):.2f}",
                        f"{_mean(sel, 'rest'):.1f}",
                        f"{_mean(sel, 'rest_prior_est'):.1f}",
                        f"{_mean(sel, 'rest_prior_true'):.1f}",
                        f"{_mean(sel, 'alpha_error'):.3f}",
                    ]
                )
                summary.append(
                    (role, protocol, v.name, _mean(sel, "rest"), _mean(sel, "rest_prior_true"))
                )
            n_tests = len({r["i"] for r in plain})
            sections.append(
                f"## {role}, protocol {protocol} ({n_tests} test recordings)\n\n"
                "Recognition accuracy against the observed fraction:\n\n"
                + markdown_table(["variant"] + [f"{f:.0%}" for f in fractions], acc_rows)
                + "\n\nPartner-wrist error [cm] of the plain method and the baselines "
                "(right task):\n\n"
                + markdown_table(
                    [
                        "observed",
                        "tests",
                        "recognised",
                        "rest: method",
                        "rest: prior @ est. timing",
                        "rest: prior @ true timing",
                        "end: method",
                        "end: prior @ est.",
                        "end: prior @ true",
                        "end: time-aligned",
                        "rel. alpha error",
                    ],
                    err_rows,
                )
                + "\n\nWhat closes the gap (mean over observed fractions "
                + ", ".join(f"{f:.0%}" for f in mid)
                + "):\n\n"
                + markdown_table(
                    [
                        "variant",
                        "recognised",
                        "rest: method [cm]",
                        "rest: prior @ est. [cm]",
                        "rest: prior @ true [cm]",
                        "rel. alpha error",
                    ],
                    gap_rows,
                )
            )
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for (role, protocol), curve in plain_curves.items():
        ax.plot(np.array(fractions) * 100, curve, "o-", label=f"{role}, {protocol}")
    ax.axhline(0.25, color="k", ls=":", lw=1, label="chance")
    ax.set_xlabel("observed part of the interaction [%]")
    ax.set_ylabel("recognition accuracy")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "nuisi_recognition.png", dpi=90)
    plt.close(fig)
    cmd = "python experiments/nuisi.py" + (" --quick" if args.quick else "")
    body = (
        f"Command: `{cmd}`. Data: NuiSI v2 (public repository souljaboy764/nuisi_dataset, "
        "AGPL-3.0), read from the shared folder, not copied here. Stream: each frame kept with "
        "probability 1/3 (≈9.8 Hz, irregular) plus occlusion bursts.\n\n"
        + "\n\n".join(sections)
        + "\n\n![recognition](nuisi_recognition.png)"
    )
    write_result(args.out, "nuisi", "NuiSI v2: real recorded interactions", body)
    return body


if __name__ == "__main__":
    main()
