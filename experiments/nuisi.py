"""Real recorded interactions: NuiSI v2 (Nuitrack skeletons of two people).

Data: ``../shared/data/nuisi_v2/nuisi_v2.npz`` by default (``--data``); it comes from the
public repository souljaboy764/nuisi_dataset (V. Prasad, TU Darmstadt; AGPL-3.0) and is
never copied into this repository. 44 recordings of 4 interactions (waving, handshake,
rocket and parachute fist bumps) at 29.5 Hz with natural speed differences.

Two protocols:

1. **Ours** (authors' 33/11 split, both role assignments). Observed: one agent's right wrist
   (P = 3), every 3rd frame of the first fraction f of the recording; predicted: the
   partner's arm (collar, shoulder, elbow, wrist: Q = 12). Metrics per f: recognition
   accuracy (4 tasks), the partner-wrist and whole-arm RMSE [cm] over the not yet observed
   rest (right task), the relative alpha error; reference: the prior mean of the right task
   at the true constant timing. Variants: the noise default of the first round (the fit
   residual), the library defaults (``obs_noise="auto"``), phase-aligned learning, the
   grid (MAP alpha or averaged over the alpha posterior) and the Kalman filter, and time
   measured from the onset detected in the stream (``phasefilter.model.onset``: the first sample
   10 % of the motion's spread away from rest; the same rule trims the training recordings),
   and the grid's latent onset (``onset_step=0.1``) on the raw test stream of a library
   trained from the detected onsets; and the library's timing checked by held-out forecasts
   (``noise_time="forecast"``, :mod:`phasefilter.training.forecast_time`).
   ``experiments.nuisi_timing`` shows the default estimator's forecast at each correlation
   time on the training recordings left out in turn and on the test split.
2. **The dataset authors'** (per action the first 80 % of recordings train, the rest test).
   Observed: one agent's shoulder, elbow and wrist (P = 9), every frame; predicted: the
   partner's same three joints at frames k+5 ... k+9 given the first k+5 frames, for every k.
   Error: the squared 3-D error summed over the axes, averaged over the 5 frames and 3 joints
   [cm^2], per action mean +/- std over all windows of its test recordings; the online
   filter (grid and Kalman) with library defaults, and the prior mean at the true timing.

Run: ``python -m experiments.nuisi [--quick] [--n-jobs 2] [--data PATH]``. A ``--quick`` run
writes to ``experiments/results/quick`` (never over the committed results).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import phasefilter as pf
from experiments._common import markdown_table, parallel_map, parser, pyplot, write_result
from phasefilter.inference import DEFAULT_METHOD, estimator_names
from phasefilter.io import nuisi
from phasefilter.model.onset import default_threshold, detect_onset, trim_to_onset

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "nuisi_v2" / "nuisi_v2.npz"
#: (observed human columns, partner "robot" columns) of each role assignment (docs/data.md).
ROLES = {
    "agent1 observed": (slice(9, 12), slice(12, 24)),
    "agent2 observed": (slice(21, 24), slice(0, 12)),
}
#: The authors' protocol: shoulder, elbow and wrist of each agent.
ARM_ROLES = {
    "agent1 observed": (slice(3, 12), slice(12, 24)),
    "agent2 observed": (slice(15, 24), slice(0, 12)),
}
PARTNER_WRIST = slice(9, 12)  # within the partner's 12 columns
PARTNER_JOINTS = slice(3, 12)  # shoulder, elbow, wrist within the partner's 12 columns
#: Constant alphas (log-spaced over 0.5-2x the truth) searched for the best in hindsight.
HINDSIGHT_ALPHAS = 57
#: The rows of the forecast-error decomposition: (label, row key).
DECOMPOSITION = (
    ("the estimator", "wrist"),
    ("no data: prior mean averaged over the alpha prior", "wrist_no_data"),
    ("prior mean at the estimated alpha", "wrist_prior_estimate"),
    ("prior mean at the true t/T", "wrist_prior"),
    ("conditioned at the true t/T", "wrist_oracle"),
    ("best constant alpha in hindsight, prior mean", "wrist_best_alpha"),
)
#: The fraction observed at which the decomposition is shown.
DECOMPOSITION_FRACTION = 0.5
FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
STEP = 3  # every 3rd frame is observed
#: (column, method, options) of the authors' protocol: the online filter's default first
AUTHORS_METHODS = tuple((m, m, {}) for m in estimator_names()) + (
    ("kalman, temper=True", "kalman", {"temper": True}),
)


@dataclass(frozen=True)
class Variant:
    """Settings of the method under test."""

    name: str
    fit: dict[str, Any] = field(default_factory=dict)
    method: str = "grid"
    average: bool = False
    options: dict[str, Any] = field(default_factory=dict)
    onset: bool = False  # time from the detected onset (phasefilter.model.onset), train and test
    #: with ``onset``: the test stream keeps its own clock (the filter's latent onset finds it)
    raw_test: bool = False
    #: the grid as an OnlineFilter (sample by sample) instead of recognize (the Kalman filter
    #: and the mixture always run online)
    online: bool = False


FIRST_ROUND = {"obs_noise": 0.0, "noise_time": 0.0}
VARIANTS = (
    Variant("first round: noise = fit residual, grid MAP alpha", FIRST_ROUND),
    Variant("first round: noise = fit residual, Kalman", FIRST_ROUND, "kalman"),
    Variant("independent samples (noise_time=0): grid averaged", {"noise_time": 0.0}, average=True),
    Variant("defaults: grid MAP alpha"),
    Variant("defaults: grid averaged over alpha", average=True),
    Variant("defaults: Kalman", method="kalman"),
    Variant("Kalman, tempered timing (temper=True)", method="kalman", options={"temper": True}),
    Variant("defaults: mixture (online)", method="mixture"),
    Variant(
        "coupling='auto' (held-out weight-update guard): mixture", {"coupling": "auto"}, "mixture"
    ),
    Variant(
        "noise_time='forecast' (held-out forecast check): mixture",
        {"noise_time": "forecast"},
        method="mixture",
    ),
    Variant("defaults + detected onset: grid averaged", average=True, onset=True),
    Variant("defaults + detected onset: Kalman", method="kalman", onset=True),
    Variant(
        "trained from the detected onset, raw test clock, latent onset: grid averaged",
        average=True,
        onset=True,
        raw_test=True,
        online=True,
        options={"onset_step": 0.1},
    ),
    Variant(
        "trained from the detected onset, raw test clock, latent onset: mixture",
        method="mixture",
        onset=True,
        raw_test=True,
    ),
    Variant("aligned: grid averaged over alpha", {"phase": "aligned"}, average=True),
    Variant("aligned: Kalman", {"phase": "aligned"}, "kalman"),
    Variant(
        "aligned: Kalman, learnt rate noise",
        {"phase": "aligned"},
        "kalman",
        options={"rate_noise": "learnt"},
    ),
)


def load_nuisi(
    path: Path, role: str, columns: dict = ROLES
) -> tuple[list[pf.Demonstration], np.ndarray, np.ndarray, list[str]]:
    """Demonstrations, labels, split and class names of NuiSI v2 for one role assignment.

    ``columns`` is :data:`ROLES` (the observed agent's wrist) or :data:`ARM_ROLES` (its
    shoulder, elbow and wrist); the partner's arm (12 columns) is the "robot" in both.
    """
    joints = ("wrist",) if columns is ROLES else ("shoulder", "elbow", "wrist")
    return nuisi.load_nuisi(path, role.split()[0], joints)


def authors_split(
    labels: np.ndarray, n_tasks: int, per_action: int | None = None, n_actions: int | None = None
) -> tuple[np.ndarray, list[int]]:
    """The dataset authors' split: per action the first 80 % of its recordings train.

    Returns the training mask (bool, one per recording) and the test recordings' indices,
    action by action: the first ``per_action`` of each of the first ``n_actions`` actions
    (None: all).
    """
    train = np.zeros(labels.size, bool)
    tests: list[int] = []
    for c in range(n_tasks):
        idx = np.flatnonzero(labels == c)
        cut = int(round(0.8 * idx.size))
        train[idx[:cut]] = True
        if n_actions is None or c < n_actions:
            tests += [int(i) for i in idx[cut:][:per_action]]
    return train, tests


def fit_library(
    demos, labels, names, train: np.ndarray, fit: dict, onset: float | None = None
) -> pf.TaskLibrary:
    """One model per task from the training recordings (from their onset, if a threshold)."""
    by_task = {
        n: [d for d, lab, k in zip(demos, labels, train, strict=True) if lab == c and k]
        for c, n in enumerate(names)
    }
    if onset is not None:
        by_task = {n: [trim_to_onset(d, onset) for d in ds] for n, ds in by_task.items()}
    return pf.TaskLibrary.fit(by_task, **fit)


def _rmse_cm(pred: np.ndarray, truth: np.ndarray) -> float:
    """RMS over samples (and joints) of the 3-D distance, in cm; columns are xyz triples."""
    err = (pred - truth).reshape(pred.shape[0], -1, 3)
    return float(100 * np.sqrt(np.mean(np.sum(err**2, axis=-1))))


def evaluate_recording(args: tuple) -> list[dict]:
    """One test recording, every fraction, one variant (protocol 1)."""
    library, test, task, variant, fractions, threshold = args
    model = library[task]
    truth = test.robot
    clock = truth_clock = test.t
    if variant.onset:  # causal: decided on the observed samples alone (every STEP-th frame)
        seen_all = np.arange(0, test.n_steps, STEP)
        onset = detect_onset(test.t[seen_all], test.human[seen_all], threshold)
        truth_clock = test.t - (0.0 if onset is None else onset)
        if not variant.raw_test:
            clock = truth_clock
    true_alpha = model.duration / (truth_clock[-1] if variant.onset else test.duration)
    prior = model.predict(np.maximum(truth_clock, 0.0), alpha=true_alpha).robot.mean
    # the decomposition's references: no data at all (the prior averaged over the alpha
    # prior, on the model's own clock) and the prior mean at every constant alpha of a grid
    # around the truth (the best of them in hindsight, per fraction, below)
    blank = library.recognize(np.empty(0), np.empty((0, model.n_human)))
    no_data = blank.predict(np.maximum(clock, 0.0), task, average=True).robot.mean
    hindsight = [
        model.predict(np.maximum(truth_clock, 0.0), alpha=a).robot.mean
        for a in true_alpha * np.exp(np.linspace(-0.7, 0.7, HINDSIGHT_ALPHAS))
    ]
    online = (
        pf.OnlineFilter(library, variant.method, **variant.options)
        if variant.online or variant.method != "grid"
        else None
    )
    rows, fed = [], 0
    for f in fractions:
        seen = np.arange(0, test.n_steps, STEP)
        seen = seen[(test.t[seen] <= f * test.duration + 1e-9) & (clock[seen] >= 0.0)]
        rest = np.flatnonzero(test.t > f * test.duration + 1e-9)
        t, y = clock[seen], test.human[seen]
        query = np.maximum(clock, 0.0)
        if online is not None:
            belief = online.belief
            for j in seen[fed:]:
                belief = online.update(clock[j], test.human[j])
            fed = seen.size
            recognised, (alpha, alpha_std) = belief.task, belief.alpha[task]
            plug_in = {"average": variant.average} if variant.method == "grid" else {}
            pred = online.predict(query, task, **plug_in).robot.mean
        else:
            rec = library.recognize(t, y)
            recognised = rec.task
            post = rec.alpha_posterior(task)
            alpha = post.mean if variant.average else rec.map_alpha[task]
            alpha_std = post.std
            pred = rec.predict(query, task, average=variant.average).robot.mean
        # the reference that knows the timing: conditioned on the same samples at the true alpha
        known = model.condition(np.maximum(truth_clock[seen], 0.0), y, alpha=true_alpha)
        oracle = model.predict(np.maximum(truth_clock, 0.0), known, alpha=true_alpha).robot.mean
        row = {
            "fraction": f,
            "task": task,
            "correct": recognised == task,
            "alpha_error": abs(alpha - true_alpha) / true_alpha,
            "alpha_covered": abs(alpha - true_alpha) <= 2.0 * alpha_std,
        }
        if rest.size:
            at_estimate = model.predict(query, alpha=alpha).robot.mean

            def wrist_rmse(forecast: np.ndarray, rest: np.ndarray = rest) -> float:
                return _rmse_cm(forecast[rest, PARTNER_WRIST], truth[rest, PARTNER_WRIST])

            row.update(
                wrist_no_data=wrist_rmse(no_data),
                wrist_prior_estimate=wrist_rmse(at_estimate),
                wrist_best_alpha=min(wrist_rmse(h) for h in hindsight),
                wrist=_rmse_cm(pred[rest, PARTNER_WRIST], truth[rest, PARTNER_WRIST]),
                arm=_rmse_cm(pred[rest], truth[rest]),
                wrist_prior=_rmse_cm(prior[rest, PARTNER_WRIST], truth[rest, PARTNER_WRIST]),
                wrist_oracle=_rmse_cm(oracle[rest, PARTNER_WRIST], truth[rest, PARTNER_WRIST]),
                arm_prior=_rmse_cm(prior[rest], truth[rest]),
            )
        rows.append(row)
    return rows


def decomposition_table(results: dict, role: str, variants) -> str:
    """Where the mixture's partner-wrist error lives, per action (markdown).

    One table for the default estimator with library defaults and one for each other
    mixture variant with its own fit and no onset detection. Rows: the estimator; the prior
    with no data; the prior mean at the estimated and at the true timing; the weights
    conditioned at the true timing; the best constant alpha in hindsight. Columns: each
    action and all, at :data:`DECOMPOSITION_FRACTION` observed.
    """
    shown = [v for v in variants if v.method == DEFAULT_METHOD and not v.onset and not v.options]
    shown.sort(key=lambda v: bool(v.fit))  # library defaults first
    parts = []
    for variant in shown:
        rows = [
            r
            for r in results[role, variant.name]
            if r["fraction"] == DECOMPOSITION_FRACTION and "wrist" in r
        ]
        tasks = sorted({r["task"] for r in rows})
        body = [
            [label]
            + [f"{_mean([r for r in rows if r['task'] == t], key):.1f}" for t in tasks]
            + [f"{_mean(rows, key):.1f}"]
            for label, key in DECOMPOSITION
        ]
        parts.append(
            f"\n\nWhere the error lives: partner-wrist RMSE [cm] over the rest at "
            f"{DECOMPOSITION_FRACTION:.0%} observed, {variant.name!r}, right task, per action "
            "(the timing is the gap between the prior at the estimated and at the true t/T; "
            "the weight update is the gap between the prior and the conditioned forecast at "
            "the true t/T):\n\n" + markdown_table(["forecast", *tasks, "all"], body)
        )
    return "".join(parts)


def _label(fit: dict[str, Any]) -> str:
    """Fit settings as ``name=value`` text ("defaults" when empty)."""
    return ", ".join(f"{k}={v!r}" for k, v in sorted(fit.items())) or "defaults"


def _mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if key in r]
    return float(np.mean(vals)) if vals else float("nan")


def protocol_ours(data: Path, variants, roles, fractions, n_jobs: int, limit: int | None):
    """Protocol 1: rows per (role, variant), and the fit times of each variant."""
    results, fit_times = {}, {}
    for role in roles:
        demos, labels, split, names = load_nuisi(data, role)
        train = split == "train"
        tests = np.flatnonzero(~train)[:limit]
        threshold = default_threshold([d for d, k in zip(demos, train, strict=True) if k])
        libraries: dict[str, pf.TaskLibrary] = {}
        for v in variants:
            key = _label(v.fit) + (", from detected onset" if v.onset else "")
            if key not in libraries:
                start = time.perf_counter()
                libraries[key] = fit_library(
                    demos, labels, names, train, v.fit, threshold if v.onset else None
                )
                fit_times[role, key] = time.perf_counter() - start
            jobs = [
                (libraries[key], demos[i], names[labels[i]], v, fractions, threshold) for i in tests
            ]
            rows = parallel_map(evaluate_recording, jobs, n_jobs, f"{role[:6]}: {v.name[:30]}")
            results[role, v.name] = [r for rs in rows for r in rs]
        results[role, "sensor_std"] = {
            key: lib[names[0]].info["sensor_std"][0] for key, lib in libraries.items()
        }
        results[role, "coupling"] = {
            key: {n: lib[n].info.get("coupling", 1.0) for n in names}
            for key, lib in libraries.items()
        }
    return results, fit_times


def protocol_authors(
    data: Path,
    roles,
    n_jobs: int,
    limit: int | None,
    fit: dict,
    noise_scale: float = 1.0,
    reach: float | None = None,
):
    """Protocol 2: per role and action the windows' errors [cm^2] of the filter and prior.

    ``noise_scale`` multiplies every model's observation noise variance after the fit (a
    tempered likelihood); ``reach`` is the grid and mixture's alpha-grid tail option.
    """
    out = {}
    for role in roles:
        demos, labels, _, names = load_nuisi(data, role, ARM_ROLES)
        train, _ = authors_split(labels, len(names))
        library = fit_library(demos, labels, names, train, fit)
        if noise_scale != 1.0:
            scaled = {n: library[n].noise_var * noise_scale for n in names}
            library = pf.TaskLibrary({n: replace(library[n], noise_var=scaled[n]) for n in names})
        tests = np.flatnonzero(~train)[:limit]
        for column, method, options in AUTHORS_METHODS:
            if reach is not None and method != "kalman":
                options = {**options, "reach": reach}
            first = column == AUTHORS_METHODS[0][0]  # the references are the same for all
            jobs = [(library, demos[i], names[labels[i]], method, options, first) for i in tests]
            for one in parallel_map(_authors_one, jobs, n_jobs, f"authors {role[:6]} {column}"):
                entry = out.setdefault((role, one["task"]), {"prior": [], "conditioned": []})
                entry.setdefault(column, []).extend(one["error"])
                entry.setdefault(f"{column} right task", []).extend(one["error given the task"])
                entry.setdefault(f"{column} correct", []).extend(one["correct"])
                if first:
                    entry["prior"] += one["prior"]
                    entry["conditioned"] += one["conditioned"]
    return out


def _authors_one(args: tuple) -> dict[str, Any]:
    """All windows of one test recording: frames k+5..k+9 given frames 0..k+4.

    Returns per window (lists, cm^2): ``error``, the filter's prediction with its most
    probable task; ``error given the task``, the filter's prediction of the right task; with
    ``references`` (else empty) ``prior`` and ``conditioned``, the right task's prior and its
    weights conditioned on the frames seen, both at the true timing; and ``correct``, whether
    the most probable task was right. Also ``task``, the recording's task.
    """
    library, test, task, method, options, references = args
    model = library[task]
    true_alpha = model.duration / test.duration
    prior = model.predict(test.t, alpha=true_alpha).robot.mean
    known = model.prior
    online = pf.OnlineFilter(library, method, **options)
    out: dict[str, Any] = {"task": task}
    out |= {key: [] for key in ("error", "error given the task", "prior", "conditioned")}
    out["correct"] = []

    def window_error(pred: np.ndarray, k: int) -> float:
        frames = slice(k + 5, k + 10)
        diff = (pred[:, PARTNER_JOINTS] - test.robot[frames, PARTNER_JOINTS]).reshape(5, 3, 3)
        return float(1e4 * np.mean(np.sum(diff**2, axis=-1)))  # m^2 -> cm^2

    for j in range(test.n_steps - 5):
        belief = online.update(test.t[j], test.human[j])
        if references:
            known = model.condition(test.t[j : j + 1], test.human[j : j + 1], true_alpha, known)
        k = j - 4  # frames 0..k+4 seen
        if k < 0:
            continue
        frames = slice(k + 5, k + 10)
        out["error"].append(window_error(online.predict_robot_mean(test.t[frames]), k))
        given = online.predict_robot_mean(test.t[frames], task)
        out["error given the task"].append(window_error(given, k))
        out["correct"].append(belief.task == task)
        if references:
            out["prior"].append(window_error(prior[frames], k))
            known_pred = model.predict(test.t[frames], known, alpha=true_alpha).robot.mean
            out["conditioned"].append(window_error(known_pred, k))
    return out


def main(argv: list[str] | None = None) -> str:
    """Run, write ``nuisi.md`` and its figure; return the markdown body."""
    p = parser(__doc__)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument(
        "--authors-only", action="store_true", help="run the dataset authors' protocol only"
    )
    p.add_argument(
        "--noise-scale",
        type=float,
        default=1.0,
        help="authors' protocol: multiply every model's noise variance by this (default 1)",
    )
    p.add_argument(
        "--reach", type=float, default=None, help="authors' protocol: the grid / mixture reach="
    )
    p.add_argument(
        "--noise-time",
        type=float,
        default=None,
        help="authors' protocol: fit with this noise_time (s; 0: independent samples)",
    )
    args = p.parse_args(argv)
    if args.noise_scale <= 0 or (args.reach is not None and args.reach < 1):
        p.error("expected --noise-scale > 0 and --reach >= 1")
    if args.noise_time is not None and args.noise_time < 0:
        p.error("expected --noise-time >= 0")
    variant = (
        args.authors_only
        or args.noise_scale != 1.0
        or args.reach is not None
        or args.noise_time is not None
    )
    authors_fit = {} if args.noise_time is None else {"noise_time": args.noise_time}
    quick = args.quick
    fractions = (0.3, 0.5, 1.0) if quick else FRACTIONS
    variants = (VARIANTS[0], VARIANTS[3], VARIANTS[5], VARIANTS[7]) if quick else VARIANTS
    roles = list(ROLES)[:1] if quick else list(ROLES)
    limit = 4 if quick else None
    out = args.out  # results/quick for --quick (see _common.ExperimentParser)
    start = time.perf_counter()
    results, fit_times = (
        ({}, {})
        if args.authors_only
        else protocol_ours(args.data, variants, roles, fractions, args.n_jobs, limit)
    )
    authors = protocol_authors(
        args.data,
        roles,
        args.n_jobs,
        2 if quick else None,
        authors_fit,
        args.noise_scale,
        args.reach,
    )
    elapsed = time.perf_counter() - start

    sections = []
    for role in [] if args.authors_only else roles:
        acc_rows, err_rows = [], []
        for v in variants:
            rows = results[role, v.name]
            acc_rows.append(
                [v.name]
                + [
                    f"{_mean([r for r in rows if r['fraction'] == f], 'correct'):.2f}"
                    for f in fractions
                ]
            )
            for f in fractions:
                if f not in (0.3, 0.5):
                    continue
                sel = [r for r in rows if r["fraction"] == f]
                err_rows.append(
                    [
                        v.name,
                        f"{f:.0%}",
                        f"{_mean(sel, 'correct'):.2f}",
                        f"{_mean(sel, 'wrist'):.1f}",
                        f"{_mean(sel, 'arm'):.1f}",
                        f"{_mean(sel, 'wrist_prior'):.1f}",
                        f"{_mean(sel, 'wrist_oracle'):.1f}",
                        f"{_mean(sel, 'arm_prior'):.1f}",
                        f"{_mean(sel, 'alpha_error'):.3f}",
                        f"{_mean(sel, 'alpha_covered'):.2f}",
                    ]
                )
        noise = ", ".join(f"{k}: {100 * s:.1f} cm" for k, s in results[role, "sensor_std"].items())
        couplings = "; ".join(
            f"{k}: " + ", ".join(f"{n} {g:g}" for n, g in c.items())
            for k, c in results[role, "coupling"].items()
        )
        decomposition = decomposition_table(results, role, variants)
        sections.append(
            f"## Protocol 1, {role} (authors' 33/11 split)\n\n"
            f"Sensor noise of each fit (`info['sensor_std']`): {noise}.\n\n"
            f"Human-robot coupling of each fit (`info['coupling']`): {couplings}.\n\n"
            "Recognition accuracy against the observed fraction:\n\n"
            + markdown_table(["variant"] + [f"{f:.0%}" for f in fractions], acc_rows)
            + "\n\nPartner error over the not yet observed rest (right task), RMSE [cm]:\n\n"
            + markdown_table(
                [
                    "variant",
                    "observed",
                    "recognised",
                    "wrist",
                    "whole arm",
                    "wrist: prior @ true timing",
                    "wrist: conditioned @ true timing",
                    "arm: prior @ true timing",
                    "rel. alpha error",
                    "true alpha within +-2 std",
                ],
                err_rows,
            )
            + decomposition
        )
    auth_rows = []
    for (role, task), e in sorted(authors.items()):
        pr = np.array(e["prior"])
        cells = [role, task, pr.size]
        for column, _, _ in AUTHORS_METHODS:
            f = np.array(e[column])
            cells += [
                f"{f.mean():.1f} ± {f.std():.1f}",
                f"{np.mean(e[column + ' right task']):.1f}",
                f"{np.mean(e[column + ' correct']):.2f}",
            ]
        kn = np.array(e["conditioned"])
        auth_rows.append(
            cells + [f"{pr.mean():.1f} ± {pr.std():.1f}", f"{kn.mean():.1f} ± {kn.std():.1f}"]
        )
    header = ["roles", "action", "windows"]
    for column, _, _ in AUTHORS_METHODS:
        header += [f"{column} [cm^2]", f"{column}, right task", f"{column}: recognised"]
    sections.append(
        "## Protocol 2: the dataset authors' (first 80 % of each action train)\n\n"
        "Observed: one agent's shoulder, elbow and wrist, every frame; predicted: the partner's "
        "same joints at frames k+5..k+9 given frames 0..k+4, every k. Error: squared 3-D error "
        "summed over the axes, mean over the 5 frames and 3 joints, in cm^2 (mean ± std over "
        "the windows) with the filter's most probable task, and (mean only) with the right "
        "task; recognised: share of windows whose most probable task is right. Online "
        "filter, every registered estimator, library defaults. References: the right task at "
        "the true timing, its prior and its weights conditioned on the frames seen.\n\n"
        + markdown_table(
            header + ["prior @ true timing [cm^2]", "conditioned @ true timing [cm^2]"], auth_rows
        )
    )
    fits = ", ".join(f"{role[:6]} {key}: {s:.1f} s" for (role, key), s in fit_times.items())
    figure = ""
    if not args.authors_only:
        _plot_recognition(out, roles, variants, results, fractions)
        figure = "\n\n![recognition](nuisi_recognition.png)"
    flags = [" --quick"] if quick else []
    flags += [" --authors-only"] if args.authors_only else []
    flags += [f" --noise-scale {args.noise_scale:g}"] if args.noise_scale != 1.0 else []
    flags += [f" --reach {args.reach:g}"] if args.reach is not None else []
    flags += [f" --noise-time {args.noise_time:g}"] if args.noise_time is not None else []
    cmd = "python -m experiments.nuisi" + "".join(flags)
    body = (
        f"Command: `{cmd}` ({elapsed:.0f} s on 2 cores; library fits: {fits or 'none'}). Data: "
        "NuiSI v2 (public repository souljaboy764/nuisi_dataset, AGPL-3.0), read from outside "
        "the repository.\n\n" + "\n\n".join(sections) + figure
    )
    # a variant never writes over the default run's table
    name = "nuisi" if not variant else "nuisi" + "".join(flags).replace(" --", "_").replace(" ", "")
    write_result(out, name, "NuiSI v2: real recorded interactions", body)
    return body


def _plot_recognition(out: Path, roles, variants, results, fractions) -> None:
    """Protocol 1's recognition against the observed fraction, one panel per role."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(roles), figsize=(5.5 * len(roles), 3.4), squeeze=False)
    for ax, role in zip(axes[0], roles, strict=True):
        for v in variants:
            rows = results[role, v.name]
            curve = [_mean([r for r in rows if r["fraction"] == f], "correct") for f in fractions]
            ax.plot(np.array(fractions) * 100, curve, "o-", label=v.name, ms=3)
        ax.axhline(0.25, color="k", ls=":", lw=1, label="chance")
        ax.set_title(role, fontsize=9)
        ax.set_xlabel("observed part of the interaction [%]")
        ax.set_ylabel("recognition accuracy")
        ax.set_ylim(0, 1.02)
    axes[0, -1].legend(fontsize=6)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "nuisi_recognition.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
