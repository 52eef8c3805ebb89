"""Soak: the online filter over >= 100 000 samples of many trials, every method.

Seeded toy trials of the three tasks (a new one after each), observed by motion capture
(5 mm noise, dropouts, occlusion bursts) at the trial's own rate, are fed to one
``OnlineFilter`` per method, reset between trials. Checked: no NaN or inf in any belief
(task probabilities, phase and alpha with their stds); every covariance of the estimator's
state positive semi-definite at the end of every trial (smallest eigenvalue reported); the
process's resident memory at the start and the end; the update latency, median of the first
and of the last 10 % of the samples (drift), and its 99th percentile.

Run: ``python experiments/soak.py [--samples 100000] [--quick]`` (``--quick``: 3000
samples per method, written to ``results/quick``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import MOCAP_NOISE, markdown_table, parser, write_result  # noqa: E402

import phasefilter as pf  # noqa: E402
from phasefilter.sim.observe import MocapModel  # noqa: E402
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial  # noqa: E402

METHODS = ("grid", "kalman")


def rss_mb() -> float:
    """Resident memory of this process now (MB), from /proc (0 where unavailable)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0.0
    return pages * 4096 / 2**20


def soak(library: pf.TaskLibrary, method: str, n_samples: int, seed: int) -> dict:
    """Feed ``n_samples`` samples of back-to-back trials; return the checks."""
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    mocap = MocapModel(noise_std=MOCAP_NOISE)
    online = pf.OnlineFilter(library, method)
    latency = np.empty(n_samples)
    bad, min_eig, trials, fed = 0, np.inf, 0, 0
    names = library.names
    start_rss = rss_mb()
    bar = tqdm(total=n_samples, desc=method, unit="sample", mininterval=1.0)
    while fed < n_samples:
        trial = toy_trial(names[trials % len(names)], rng)
        y = mocap.observe(trial.t, trial.human, rng)
        online.reset()
        for t, yj in zip(trial.t, y, strict=True):
            if fed == n_samples:
                break
            begin = time.perf_counter()
            belief = online.update(t, yj)
            latency[fed] = time.perf_counter() - begin
            values = [belief.probabilities[n] for n in names]
            for n in names:
                values += [*belief.phase[n], *belief.alpha[n]]
            bad += not np.isfinite(values).all()
            fed += 1
        bar.update(fed - bar.n)
        _, covs = online.estimator.moments(online.state)
        min_eig = min(min_eig, float(np.linalg.eigvalsh(covs).min()))
        trials += 1
    bar.close()
    tenth = max(n_samples // 10, 1)
    return {
        "method": method,
        "samples": fed,
        "trials": trials,
        "bad": bad,
        "min_eig": min_eig,
        "rss": (start_rss, rss_mb()),
        "first": float(np.median(latency[:tenth])) * 1e3,
        "last": float(np.median(latency[-tenth:])) * 1e3,
        "p99": float(np.percentile(latency, 99)) * 1e3,
    }


def main(argv: list[str] | None = None) -> str:
    """Run every method, write ``soak.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--samples", type=int, default=100_000, help="samples per method")
    args = p.parse_args(argv)
    n = 3000 if args.quick else args.samples
    library = pf.TaskLibrary.fit(make_toy_dataset(np.random.default_rng(12345)))
    rows = []
    for method in METHODS:
        r = soak(library, method, n, args.seed)
        rows.append(
            [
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
    cmd = "python experiments/soak.py" + (" --quick" if args.quick else "")
    write_result(args.out, "soak", "Soak of the online filter", f"Command: `{cmd}`.\n\n{table}")
    return table


if __name__ == "__main__":
    main()
