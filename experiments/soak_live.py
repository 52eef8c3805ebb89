"""Soak of the live service: an hour of a 100 Hz stream, every sample answered.

Seeded toy trials of the three tasks, each after a second at rest, observed by motion
capture (5 mm noise, dropouts, occlusion bursts) and stamped at 100 Hz on one continuous
clock, with a reset marker before each trial, fed as fast as it goes through
:class:`phasefilter.live.Service` with the default estimator and a sink that only counts
(a sink that kept the outputs would measure itself). Reported: samples, outputs, trials,
the service's lag statistics (bounded histogram) and the process's resident memory at the
start and the end.

Run: ``python -m experiments.soak_live [--samples 360000] [--quick]`` (``--quick``: 3000
samples, written to ``results/quick``).
"""

from __future__ import annotations

import time

import numpy as np

from experiments._common import markdown_table, parser, toy_library, write_result
from experiments.soak import rss_mb
from phasefilter.live import ArraySource, Service
from phasefilter.sim.observe import MocapModel
from phasefilter.sim.synthetic import toy_trial

RATE_HZ = 100.0
REST_S = 1.0


class CountSink:
    """Counts the outputs and their statuses; keeps nothing else."""

    def __init__(self) -> None:
        self.n, self.status = 0, {}

    def open(self, header) -> None:
        pass

    def write(self, out) -> None:
        self.n += 1
        self.status[out.status] = self.status.get(out.status, 0) + 1

    def close(self) -> None:
        pass


def stream(library, n_samples: int, rng: np.random.Generator):
    """(t, y, markers): trials at rest then moving, on one 100 Hz clock, a marker before each."""
    mocap = MocapModel()
    ys, markers, n = [], [], 0
    names = library.names
    while n < n_samples:
        trial = toy_trial(names[len(markers) % len(names)], rng)
        t_move = np.arange(0.0, trial.duration, 1.0 / RATE_HZ)
        moving = np.stack(
            [np.interp(t_move, trial.t, trial.human[:, d]) for d in range(trial.n_human)], 1
        )
        rest = np.repeat(moving[:1], int(REST_S * RATE_HZ), axis=0)
        markers.append((n / RATE_HZ - 0.5 / RATE_HZ, "reset"))
        truth = np.concatenate([rest, moving])
        ys.append(mocap.observe(np.arange(truth.shape[0]) / RATE_HZ, truth, rng))
        n += rest.shape[0] + moving.shape[0]
    y = np.concatenate(ys)[:n_samples]
    return np.arange(y.shape[0]) / RATE_HZ, y, markers[1:]


def main(argv: list[str] | None = None) -> str:
    """Run and write ``soak_live.md``; return the markdown body."""
    p = parser(__doc__)
    p.add_argument("--samples", type=int, default=360_000)
    args = p.parse_args(argv)
    n = 3000 if args.quick else args.samples
    library = toy_library(trim_onset=True)
    t, y, markers = stream(library, n, np.random.default_rng(args.seed))
    sink = CountSink()
    service = Service(library, ArraySource(t, y, markers=markers), [sink])
    start_rss = rss_mb()
    start = time.perf_counter()
    stats = service.run()
    elapsed = time.perf_counter() - start
    end_rss = rss_mb()
    rows = [
        [
            f"{t.size}",
            f"{t[-1] / 3600:.2f} h",
            f"{sink.n}",
            f"{stats.n_trials}",
            f"{stats.n_rejected}",
            f"{stats.n_filtered}",
            f"{1e3 * stats.lag_median:.2f} / {1e3 * stats.lag_p99:.2f} / {1e3 * stats.lag_max:.1f}",
            f"{t.size / elapsed:.0f}",
            f"{start_rss:.0f} → {end_rss:.0f}",
        ]
    ]
    body = (
        f"Command: `python -m experiments.soak_live --samples {n}`; default estimator, "
        f"{RATE_HZ:.0f} Hz stream fed as fast as it goes, a reset marker before each trial.\n\n"
        + markdown_table(
            [
                "samples",
                "stream time",
                "outputs",
                "trials",
                "rejected",
                "filtered",
                "lag median / p99 / max [ms]",
                "samples/s",
                "RSS start → end [MB]",
            ],
            rows,
        )
    )
    return write_result(args.out, "soak_live", "Soak of the live service", body).read_text()


if __name__ == "__main__":
    main()
