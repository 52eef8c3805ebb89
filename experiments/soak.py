"""Soak: the online filter over >= 100 000 samples of many trials, every method.

Two streams per method. *Trials*: seeded toy trials of the three tasks (a new one after
each), observed by motion capture (5 mm noise, dropouts, occlusion bursts) at the trial's
own rate, fed to one ``OnlineFilter`` reset between trials. *One session*: a single trial,
then the person holds the final pose, observed at 100 Hz, all in one session (no reset):
phases far beyond the end of every demonstration, and the longest session the filter sees.

Checked: no NaN or inf in any belief (task probabilities, phase and alpha with their
stds); every covariance of the estimator's state positive semi-definite at the end of every
trial (smallest eigenvalue reported); the process's resident memory at the start and the
end; the update latency, median of the first and of the last 10 % of the samples (drift),
and its 99th percentile.

Run: ``python -m experiments.soak [--samples 100000] [--quick]`` (``--quick``: 600
samples per method, written to ``results/quick``).
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np

import phasefilter as pf
from experiments._common import markdown_table, parser, toy_library, write_result
from phasefilter.inference import estimator_names
from phasefilter.sim.observe import MOCAP_NOISE, MocapModel
from phasefilter.sim.synthetic import toy_trial

METHODS = estimator_names()


def rss_mb() -> float:
    """Resident memory of this process now (MB), from /proc (0 where unavailable)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0.0
    return pages * 4096 / 2**20


def trial_stream(library: pf.TaskLibrary, rng: np.random.Generator):
    """Back-to-back seeded trials, each observed by motion capture: (t, y, new_trial)."""
    mocap = MocapModel(noise_std=MOCAP_NOISE)
    names = library.names
    for trial_index in itertools.count():
        trial = toy_trial(names[trial_index % len(names)], rng)
        y = mocap.observe(trial.t, trial.human, rng)
        for j, (t, yj) in enumerate(zip(trial.t, y, strict=True)):
            yield t, yj, j == 0


def one_session_stream(library: pf.TaskLibrary, rng: np.random.Generator):
    """One trial, then the person holds the final pose, observed at 100 Hz for ever."""
    mocap = MocapModel(noise_std=MOCAP_NOISE)
    trial = toy_trial(library.names[0], rng)
    y = mocap.observe(trial.t, trial.human, rng)
    for j, (t, yj) in enumerate(zip(trial.t, y, strict=True)):
        yield t, yj, j == 0
    for k in itertools.count(1):
        t = trial.t[-1] + 0.01 * k
        yield t, trial.human[-1] + rng.normal(scale=MOCAP_NOISE, size=library.n_human), False


def soak(library: pf.TaskLibrary, method: str, n_samples: int, seed: int, stream=trial_stream):
    """Feed ``n_samples`` samples of ``stream`` (reset at each new trial); return the checks."""
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    online = pf.OnlineFilter(library, method)
    latency = np.empty(n_samples)
    bad, min_eig, trials = 0, np.inf, 0
    names = library.names
    start_rss = rss_mb()

    def check_covariances() -> float:
        _, covs = online.estimator.moments(online.state)
        return float(np.linalg.eigvalsh(covs).min())

    bar = tqdm(total=n_samples, desc=method, unit="sample", mininterval=1.0)
    for fed, (t, yj, new_trial) in enumerate(itertools.islice(stream(library, rng), n_samples)):
        if new_trial:
            if fed:
                min_eig = min(min_eig, check_covariances())
            online.reset()
            trials += 1
        begin = time.perf_counter()
        belief = online.update(t, yj)
        latency[fed] = time.perf_counter() - begin
        values = [belief.probabilities[n] for n in names]
        for n in names:
            values += [*belief.phase(task=n), *belief.alpha[n]]
        bad += not np.isfinite(values).all()
        if fed % 1000 == 999:
            bar.update(1000)
    bar.close()
    min_eig = min(min_eig, check_covariances())
    tenth = max(n_samples // 10, 1)
    return {
        "method": method,
        "samples": n_samples,
        "trials": trials,
        "bad": bad,
        "min_eig": min_eig,
        "rss": (start_rss, rss_mb()),
        "first": float(np.median(latency[:tenth])) * 1e3,
        "last": float(np.median(latency[-tenth:])) * 1e3,
        "p99": float(np.percentile(latency, 99)) * 1e3,
        "final_t": float(t),
    }


#: Samples per method and stream of ``--quick`` (a smoke test: about four trials).
QUICK_SAMPLES = 600


def main(argv: list[str] | None = None) -> str:
    """Run every method, write ``soak.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--samples", type=int, default=100_000, help="samples per method")
    args = p.parse_args(argv)
    n = QUICK_SAMPLES if args.quick else args.samples
    library = toy_library()
    rows = []
    for stream, label in ((trial_stream, "trials"), (one_session_stream, "one session")):
        for method in METHODS:
            r = soak(library, method, n, args.seed, stream)
            rows.append(
                [
                    label,
                    r["method"],
                    r["samples"],
                    r["trials"],
                    r["bad"],
                    f"{r['min_eig']:.3g}",
                    f"{r['rss'][0]:.0f} → {r['rss'][1]:.0f}",
                    f"{r['first']:.3f} / {r['last']:.3f}",
                    f"{r['p99']:.3f}",
                ]
            )
    table = markdown_table(
        [
            "stream",
            "method",
            "samples",
            "trials",
            "beliefs with NaN/inf",
            "smallest covariance eigenvalue",
            "RSS start → end [MB]",
            "update median, first / last 10 % [ms]",
            "p99 [ms]",
        ],
        rows,
    )
    cmd = "python -m experiments.soak" + (" --quick" if args.quick else "")
    write_result(args.out, "soak", "Soak of the online filter", f"Command: `{cmd}`.\n\n{table}")
    return table


if __name__ == "__main__":
    main()
