"""One glitch anywhere: does the belief stay with its clean twin? Every estimator, defaults.

Seeded streaming sessions (:func:`experiments.harness.sessions.streaming_session`: a time
warp up to 0.8, every 3rd sample, motion capture with 10 % dropped frames and occlusion
bursts, the clock started 0.3-0.6 s before the movement) are fed to two filters of the same
estimator, library defaults: one sees the stream with one sample replaced by a glitch of
100x the stream's range (every axis, random signs), its twin sees the clean stream. The
glitch falls in the rest before the movement (it must not start the movement) or within it
(10-90 % of the phase). From the sample after the glitch to the end of the session, the two
beliefs of the true task are compared: the largest phase difference, the largest difference
of its probability, and the fraction of sessions where the phase ever differs by more than
0.02.

Run: ``python -m experiments.spike [--sessions 40] [--quick] [--n-jobs 2]``.
"""

from __future__ import annotations

import numpy as np

import phasefilter as pf
from experiments._common import markdown_table, parallel_map, parser, toy_library, write_result
from experiments.harness.sessions import streaming_session
from phasefilter.inference import estimator_names

#: The glitch, in multiples of the stream's range per axis.
SIZE = 100.0
#: Where a glitch may fall: ("rest", before the onset) or ("movement", this phase range).
PLACES = ("rest", "movement")
MOVEMENT = (0.1, 0.9)
#: A belief further than this in phase from its twin's counts as moved.
TOLERANCE = 0.02
SESSIONS = 40


def glitch_run(args: tuple) -> dict:
    """One session, one estimator, one place: the twin differences after the glitch."""
    library, method, place, seed = args
    rng = np.random.default_rng(seed)
    name = library.names[seed % len(library)]
    session, z_true = streaming_session(name, rng, early_clock=True)
    t, y = session.t, session.y
    seen = np.isfinite(y).all(axis=1)
    if place == "rest":
        allowed = seen & (z_true <= 0.0)
    else:
        allowed = seen & (z_true >= MOVEMENT[0]) & (z_true <= MOVEMENT[1])
    where = int(rng.choice(np.flatnonzero(allowed)))
    span = np.nanmax(y, axis=0) - np.nanmin(y, axis=0)
    glitched = y.copy()
    glitched[where] = y[where] + SIZE * span * rng.choice([-1.0, 1.0], y.shape[1])
    dropped = y.copy()
    dropped[where] = np.nan
    streams = (glitched, y, dropped)
    filters = [pf.OnlineFilter(library, method) for _ in streams]
    d_phase, d_prob, d_lost = [], [], []
    for j in range(t.size):
        belief, clean, lost = (f.update(t[j], s[j]) for f, s in zip(filters, streams, strict=True))
        if j > where:
            z = belief.phase(task=name).value
            d_phase.append(abs(z - clean.phase(task=name).value))
            d_prob.append(abs(belief.probabilities[name] - clean.probabilities[name]))
            d_lost.append(abs(z - lost.phase(task=name).value))
    return {
        "method": method,
        "place": place,
        "phase": max(d_phase, default=0.0),
        "prob": max(d_prob, default=0.0),
        "lost": max(d_lost, default=0.0),
        "flagged": belief.n_outliers - lost.n_outliers,
        "seed": seed,
    }


def main(argv: list[str] | None = None) -> str:
    """Run, write ``spike.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--sessions", type=int, default=SESSIONS, help="sessions per place")
    args = p.parse_args(argv)
    if args.sessions < 1:
        p.error(f"--sessions must be at least 1, got {args.sessions}")
    n = 2 if args.quick else args.sessions
    library = toy_library()
    methods = estimator_names()
    jobs = [
        (library, m, place, args.seed + 1000 * k + i)
        for m in methods
        for k, place in enumerate(PLACES)
        for i in range(n)
    ]
    runs = parallel_map(glitch_run, jobs, args.n_jobs, "sessions")
    rows = []
    for m in methods:
        for place in PLACES:
            mine = [r for r in runs if r["method"] == m and r["place"] == place]
            phase = np.array([r["phase"] for r in mine])
            prob = np.array([r["prob"] for r in mine])
            flagged = np.array([r["flagged"] for r in mine])
            lost = np.array([r["lost"] for r in mine])
            rows.append(
                [
                    m,
                    place,
                    len(mine),
                    f"{np.mean(flagged >= 1):.2f}",
                    f"{np.median(phase):.1e}",
                    f"{phase.max():.1e}",
                    f"{np.mean(phase > TOLERANCE):.3f}",
                    f"{prob.max():.1e}",
                    f"{lost.max():.1e}",
                ]
            )
    table = markdown_table(
        [
            "method",
            "glitch in",
            "sessions",
            "flagged an outlier",
            "median max |Δ phase|",
            "max |Δ phase|",
            f"fraction > {TOLERANCE}",
            "max |Δ p(true task)|",
            "max |Δ phase| from the dropped twin",
        ],
        rows,
    )
    cmd = "python -m experiments.spike" + (" --quick" if args.quick else "")
    write_result(
        args.out,
        "spike",
        "One glitch of 100x the range: the belief against its clean twin",
        f"Command: `{cmd}`; {n} seeded streaming sessions per estimator and place, library "
        f"defaults; differences of the true task's belief from the sample after the glitch "
        f"to the end of the session.\n\n{table}",
    )
    return table


if __name__ == "__main__":
    main()
