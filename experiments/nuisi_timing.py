"""What the timing evidence can tell on NuiSI, and what the training demonstrations choose.

The default estimator's partner-wrist forecast over the not yet observed rest (every 3rd
frame of the first half observed, as ``experiments.nuisi`` protocol 1, right task), per
action, on two sets of people:

- **test**: the dataset authors' split (per action the later 20 % of the recordings);
- **leave-one-out**: each training recording in turn, its task's model refitted on the
  other training recordings (the library's shared sensor noise kept), the other tasks as
  fitted: what a rule that chooses settings on the training demonstrations sees.

Rows: the estimator as fitted (``noise_time="auto"``, chosen per task on the held-out
timing) and at fixed correlation times of the timing evidence (``noise_time``, s: smaller is
sharper); two references that know the rest: the prior mean at the phase now the estimator
reports (the nominal rate after it), and at the best phase now in hindsight (same rate);
and a forecaster that ignores the phase, the training recordings' average partner trajectory
in absolute time. They show that a setting which helps the new people of the test split
(sharp timing) is not the one the training people prefer, and that the handshakes'
remaining error is not in the first half of the movement.

Data: ``../shared/data/nuisi_v2/nuisi_v2.npz`` (``--data``; see ``experiments.nuisi``).

Run: ``python -m experiments.nuisi_timing [--quick] [--n-jobs 2] [--data PATH]``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

import phasefilter as pf
from experiments import nuisi
from experiments._common import markdown_table, parallel_map, parser, write_result
from phasefilter.inference import DEFAULT_METHOD

#: Correlation times (s) of the timing evidence tried besides the fitted one.
NOISE_TIMES = (0.0, 0.03, 0.1, 0.3, 1.0)
FRACTION = 0.5
#: Phases at which the prior mean is tabulated for the hindsight references.
PHASE_GRID = np.linspace(0.0, 1.0, 401)
#: Candidate phases now of the hindsight reference.
PHASES_NOW = np.linspace(0.05, 0.95, 181)


def _at(values: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Columns of ``values`` (tabulated at PHASE_GRID) at phases ``z`` (clipped to [0, 1])."""
    z = np.clip(z, 0.0, 1.0)
    return np.stack([np.interp(z, PHASE_GRID, v) for v in values.T], axis=1)


def _wrist_cm(pred: np.ndarray, demo: pf.Demonstration, rest: np.ndarray) -> float:
    return nuisi._rmse_cm(pred[:, nuisi.PARTNER_WRIST], demo.robot[rest, nuisi.PARTNER_WRIST])


def forecast_errors(args: tuple) -> tuple[str, dict[str, float]]:
    """Every row's partner-wrist RMSE [cm] on one recording: (task, {row: error})."""
    library, task, demo, references, noise_times = args
    seen = np.arange(0, demo.n_steps, nuisi.STEP)
    seen = seen[demo.t[seen] <= FRACTION * demo.duration + 1e-9]
    rest = np.flatnonzero(demo.t > FRACTION * demo.duration + 1e-9)
    t_now = demo.t[seen[-1]]
    out: dict[str, float] = {}
    for tau in (None, *noise_times):
        lib = library
        if tau is not None:
            lib = pf.TaskLibrary(
                {n: dataclasses.replace(library[n], noise_time=tau) for n in library}
            )
        online = pf.OnlineFilter(lib, DEFAULT_METHOD)
        for j in seen:
            belief = online.update(demo.t[j], demo.human[j])
        key = "fitted" if tau is None else f"{tau:g}"
        out[key] = _wrist_cm(online.predict(demo.t[rest], task).robot.mean, demo, rest)
        if tau is None:
            phase_now = float(belief.phase(t_now, task).value)
    model = library[task]
    robot = model.predict_phase(PHASE_GRID).robot.mean
    rate = model.alpha_mean / model.duration

    def from_phase(z_now: float) -> float:
        return _wrist_cm(_at(robot, z_now + rate * (demo.t[rest] - t_now)), demo, rest)

    out["estimated phase now"] = from_phase(phase_now)
    out["best phase now"] = min(from_phase(z) for z in (*PHASES_NOW, phase_now))
    out["absolute time"] = _wrist_cm(
        np.mean([_at_time(r, demo.t[rest]) for r in references], axis=0), demo, rest
    )
    return task, out


def _at_time(reference: pf.Demonstration, t: np.ndarray) -> np.ndarray:
    """A training recording's partner at times ``t`` (s; its last pose after its end)."""
    return np.stack([np.interp(t, reference.t, v) for v in reference.robot.T], axis=1)


def jobs_for(data: Path, role: str, noise_times, limit: int | None):
    """The test and leave-one-out jobs of one role assignment, and the fit time (s)."""
    demos, labels, split, names = nuisi.load_nuisi(data, role)
    train = split == "train"
    start = time.perf_counter()
    library = nuisi.fit_library(demos, labels, names, train, {})
    fit_s = time.perf_counter() - start
    by_task = {c: np.flatnonzero(train & (labels == c)) for c in range(len(names))}
    references = {c: [demos[i] for i in idx] for c, idx in by_task.items()}
    test = [
        (library, names[labels[i]], demos[i], references[labels[i]], noise_times)
        for i in np.flatnonzero(~train)[:limit]
    ]
    loo = []
    for c, idx in by_task.items():
        name = names[c]
        for j in idx[:limit]:
            model = pf.InteractionProMP.fit([demos[i] for i in idx if i != j])
            model = model.with_sensor_noise(library[name].info["sensor_std"])
            folded = pf.TaskLibrary({n: model if n == name else library[n] for n in names})
            others = [demos[i] for i in idx if i != j]
            loo.append((folded, name, demos[j], others, noise_times))
    return test, loo, library, fit_s


def table(rows: list[tuple[str, dict[str, float]]], noise_times) -> str:
    """Markdown: one row per forecast, one column per action and all."""
    tasks = sorted({task for task, _ in rows})
    labels = [("the estimator as fitted (noise_time auto)", "fitted")]
    labels += [(f"the estimator, noise_time = {tau:g} s", f"{tau:g}") for tau in noise_times]
    labels += [
        ("prior mean at the estimated phase now, nominal rate", "estimated phase now"),
        ("prior mean at the best phase now in hindsight, nominal rate", "best phase now"),
        ("training recordings' mean partner in absolute time", "absolute time"),
    ]
    body = []
    for label, key in labels:
        cells = [np.mean([e[key] for task, e in rows if task == t]) for t in tasks]
        body.append(
            [label, *(f"{c:.1f}" for c in cells), f"{np.mean([e[key] for _, e in rows]):.1f}"]
        )
    return markdown_table(["forecast", *tasks, "all"], body)


def main(argv: list[str] | None = None) -> str:
    """Run, write ``nuisi_timing.md``; return the markdown body."""
    p = parser(__doc__)
    p.add_argument("--data", type=Path, default=nuisi.DEFAULT_DATA)
    args = p.parse_args(argv)
    quick = args.quick
    noise_times = (0.03, 1.0) if quick else NOISE_TIMES
    roles = list(nuisi.ROLES)[:1] if quick else list(nuisi.ROLES)
    limit = 2 if quick else None
    start = time.perf_counter()
    parts = []
    for role in roles:
        test, loo, library, fit_s = jobs_for(args.data, role, noise_times, limit)
        fitted = ", ".join(f"{n} {library[n].noise_time:.2g} s" for n in library)
        done = {}
        for label, jobs in (("test", test), ("leave-one-out", loo)):
            done[label] = parallel_map(forecast_errors, jobs, args.n_jobs, f"{role[:6]} {label}")
        parts.append(
            f"## {role}\n\nFitted noise_time per task: {fitted} (library fit {fit_s:.1f} s).\n\n"
            f"Test split ({len(test)} recordings), partner-wrist RMSE [cm] over the rest at "
            f"{FRACTION:.0%} observed:\n\n{table(done['test'], noise_times)}\n\n"
            f"Leave-one-out over the training recordings ({len(loo)}):\n\n"
            f"{table(done['leave-one-out'], noise_times)}"
        )
    elapsed = time.perf_counter() - start
    flags = " --quick" if quick else ""
    body = (
        f"Command: `python -m experiments.nuisi_timing{flags}` ({elapsed:.0f} s, "
        f"{args.n_jobs} job(s)). Data: NuiSI v2 (public repository "
        "souljaboy764/nuisi_dataset, AGPL-3.0), read from outside the repository.\n\n"
        + "\n\n".join(parts)
    )
    write_result(args.out, "nuisi_timing", "NuiSI: what the timing evidence can tell", body)
    return body


if __name__ == "__main__":
    main()
