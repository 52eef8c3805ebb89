"""The estimators with the onset at t = 0 against their latent onsets (``onset_step``).

The grid, the paper's with the onset at t = 0 and the default with a latent onset; the
mixture with the fixed onset delays it had before (0 and 0.3 s) and its default latent onset
(:mod:`phasefilter.inference.mixture.onsets`); the Kalman filter, which has none, and the
mixture configured as the Kalman filter with a latent onset (one speed node, the drifting
rate).

Toy tasks (the seeded toy data set), streams of every 2nd sample (25 Hz) with motion-capture
noise: the clock at the onset, and the clock started 0.2-3 s early with the person at rest
(:func:`phasefilter.sim.synthetic.delay_onset`). The phase of the true task is checked at
30 / 60 / 90 % of the movement: how often the truth lies within two reported stds, the
median of |error| / std, the recognition, the onset error (latent onset only, in samples, at
90 %) and the time of one update (3 tasks). An early clock's phase is also checked at 80 % of
the rest (truth 0), and the streams are counted on which the estimator warned that the person
moves slower or faster than every demonstration (none does here).

Run: ``python -m experiments.latent_onset [--quick]``.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

import phasefilter as pf
from experiments._common import markdown_table, parser, toy_library, write_result
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import delay_onset, toy_trial

CHECKS = (0.3, 0.6, 0.9)
STEP = 2  # every 2nd sample of 50 Hz
#: An early clock's phase is also checked this far into the rest (truth: 0).
REST_CHECK = 0.8


#: The Kalman filter with a latent onset: the mixture with one speed hypothesis (the prior's
#: mean with its rate variance) and the drifting rate only, whose clock's own onset slot is
#: the Kalman filter exactly.
KALMAN_ONSET = {"n_alpha": 1, "motion": "drift"}
#: (label, method, options) of each estimator variant.
VARIANTS = (
    ("grid, onset_step=0", "grid", {"onset_step": 0.0}),
    ("grid (default)", "grid", {}),
    ("mixture, onsets=(0, 0.3)", "mixture", {"onsets": (0.0, 0.3)}),
    ("mixture (default)", "mixture", {}),
    ("kalman (default)", "kalman", {}),
    ("kalman with a latent onset (mixture, n_alpha=1, motion=drift)", "mixture", KALMAN_ONSET),
)


def run(library: pf.TaskLibrary, seed: int, at_rest: bool, method: str, options: dict) -> dict:
    """One stream through one estimator; the checks' numbers."""
    rng = np.random.default_rng(100 + seed)
    delay = float(rng.uniform(0.2, 3.0)) if at_rest else 0.0
    task = library.names[seed % len(library.names)]
    trial = toy_trial(task, rng)
    seen = delay_onset(trial, delay)
    shift = float(seen.t[-1] - trial.t[-1])  # the delay on the sample lattice
    t = seen.t[::STEP]
    y = seen.human[::STEP] + rng.normal(0.0, MOCAP_NOISE, seen.human[::STEP].shape)
    phase = np.clip((t - shift) / trial.duration, 0.0, 1.0)
    marks = {int(np.searchsorted(t, shift + f * trial.duration)) - 1 for f in CHECKS}
    rest = int(np.searchsorted(t, REST_CHECK * shift)) - 1 if at_rest else -1
    online = pf.OnlineFilter(library, method, **options)
    z, correct, times, z_rest = [], [], [], np.nan
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # onset-free estimators warn about slow people
        for j in range(max(marks) + 1):
            start = time.perf_counter()
            belief = online.update(float(t[j]), y[j])
            times.append(time.perf_counter() - start)
            if j in marks:
                e = belief.phase(task=task)
                z.append(abs(e.value - phase[j]) / max(e.std, 1e-12))
                correct.append(belief.task == task)
            if j == rest:
                e = belief.phase(task=task)
                z_rest = abs(e.value) / max(e.std, 1e-12)
    speed_warned = any("demonstrat" in str(w.message) for w in caught)
    onset_error = np.nan
    if (
        getattr(online.estimator, "onset_prior", None) is not None
        and online.estimator.onset_prior.latent
    ):
        onsets, prob = online.estimator.onset_posterior(online.state, library.names.index(task))
        finite = np.isfinite(onsets)
        estimate = prob[finite] @ onsets[finite] / prob[finite].sum()
        onset_error = abs(estimate - shift) / float(t[1] - t[0])
    return {
        "z": z,
        "correct": correct,
        "times": times,
        "onset_error": onset_error,
        "z_rest": z_rest,
        "warned": speed_warned,
    }


def main(argv: list[str] | None = None) -> str:
    """Run, write ``latent_onset.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--streams", type=int, default=20, help="streams per case")
    args = p.parse_args(argv)
    library = toy_library(obs_noise=MOCAP_NOISE)
    n = 3 if args.quick else args.streams
    rows = []
    for at_rest in (False, True):
        for label, method, options in VARIANTS:
            runs = [run(library, args.seed + s, at_rest, method, options) for s in range(n)]
            z = np.concatenate([r["z"] for r in runs])
            times = 1e3 * np.concatenate([r["times"] for r in runs])
            errors = [r["onset_error"] for r in runs]
            rows.append(
                [
                    "0.2-3 s early" if at_rest else "at the onset",
                    label,
                    n,
                    f"{np.mean(z <= 2.0):.2f}",
                    f"{np.median(z):.2f}",
                    f"{np.mean(np.concatenate([r['correct'] for r in runs])):.2f}",
                    f"{np.mean([r['z_rest'] <= 2.0 for r in runs]):.2f}" if at_rest else "–",
                    sum(r["warned"] for r in runs),
                    "–"
                    if np.isnan(errors).all()
                    else f"{np.median(errors):.1f} / {np.max(errors):.1f}",
                    f"{np.median(times):.2f} / {np.percentile(times, 90):.2f}",
                ]
            )
    table = markdown_table(
        [
            "clock",
            "estimator",
            "streams",
            "phase within 2 std",
            "median abs error / std",
            "task recognised",
            "at rest: phase 0 within 2 std",
            "streams warned slower / faster than the demos",
            "onset error [samples] median / max",
            "update [ms] median / p90",
        ],
        rows,
    )
    cmd = "python -m experiments.latent_onset" + (" --quick" if args.quick else "")
    write_result(
        args.out,
        "latent_onset",
        "The latent onset of each estimator",
        f"Command: `{cmd}`; phase checked at 30 / 60 / 90 % of each movement.\n\n{table}",
    )
    return table


if __name__ == "__main__":
    main()
