"""Are the estimators' task probabilities honest on real skeletons? NuiSI protocol 2.

The dataset authors' protocol of :mod:`experiments.nuisi` (per action the first 80 % of the
recordings train, the rest test; one agent's shoulder, elbow and wrist observed every
frame), library defaults, every registered estimator's beliefs after every frame
(``--quick``: the default's only). Reported: how often the most probable task is right,
grouped by the probability a belief gives it (a reliability table: an honest p = 0.9 is
right about 90 % of the time), and how many wrong answers carry p >= 0.99.

Two beliefs of one run: the task evidence untempered (``temper_tasks=False``, the default
before this experiment) and raised to the stream's evidence power (``temper_tasks=True``,
the default now: the mean timing weight of its intervals with the library's held-out
``task_time``, :class:`phasefilter.model.correlation.EvidenceCount`). The second is the
default filter's belief; the first is read off the same run as
``softmax(task_scores / power + log prior)``, what ``temper_tasks=False`` returns
(``tests/inference/test_task_tempering.py``).

Data: as :mod:`experiments.nuisi` (``--data``). Run: ``python -m experiments.task_confidence
[--quick] [--n-jobs 2]`` (about 2 min on 2 cores). ``--quick``: agent 1, one test recording
of each of two actions, written to ``experiments/results/quick``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import phasefilter as pf
from experiments import nuisi
from experiments._common import markdown_table, parallel_map, parser, write_result
from phasefilter.inference import DEFAULT_METHOD, estimator_names
from phasefilter.model.phase_map import log_normalize

#: Probability bins of the reliability table (lower edges; the last bin ends at 1).
BINS = (0.0, 0.5, 0.9, 0.99, 0.999)
LABELS = ("temper_tasks=False", "temper_tasks=True (the default)")


def stream(args: tuple) -> tuple[str, np.ndarray]:
    """One test recording through one estimator: per frame (right?, p) of the belief and of
    the tempered task evidence. ``args``: library, recording, its task, the method.

    Returns the task and an array (n_frames, 4): untempered right, its p; the default's
    (tempered) right, its p.
    """
    library, test, task, method = args
    online = pf.OnlineFilter(library, method)
    k_true = library.names.index(task)
    rows = []
    for j in range(test.n_steps):
        belief = online.update(test.t[j], test.human[j])
        state = online.state  # a power of 0 (every sample at one time) would carry nothing
        scores = online.estimator.task_scores(state) / max(state.evidence.power, 1e-300)
        p = np.exp(log_normalize(scores + library.log_prior))
        q = np.exp(belief.log_probabilities)
        rows.append((p.argmax() == k_true, p.max(), q.argmax() == k_true, q.max()))
    return task, np.array(rows, dtype=float)


def reliability(right: np.ndarray, p: np.ndarray) -> list[str]:
    """Per bin of ``p``: frames and the share right (``-`` where empty)."""
    edges = (*BINS, np.inf)
    cells = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (p >= lo) & (p < hi)
        cells.append(f"{sel.sum()}: {right[sel].mean():.3f}" if sel.any() else "-")
    return cells


def summary(runs: np.ndarray, c: int) -> str:
    """``right / wrong with p >= 0.99`` (shares of the frames) of column pair ``c``."""
    right, prob = runs[:, 2 * c] == 1, runs[:, 2 * c + 1]
    return f"{right.mean():.2f} / {(~right & (prob >= 0.99)).mean():.3f}"


def main(argv: list[str] | None = None) -> str:
    """Run, write ``task_confidence.md``; return the body."""
    p = parser(__doc__)
    p.add_argument("--data", type=Path, default=nuisi.DEFAULT_DATA)
    args = p.parse_args(argv)
    roles = list(nuisi.ARM_ROLES)[:1] if args.quick else list(nuisi.ARM_ROLES)
    methods = (DEFAULT_METHOD,) if args.quick else estimator_names()
    start = time.perf_counter()
    frames: dict = {}
    for role in roles:
        demos, labels, _, names = nuisi.load_nuisi(args.data, role, nuisi.ARM_ROLES)
        quick = (1, 2) if args.quick else (None, None)
        train, tests = nuisi.authors_split(labels, len(names), *quick)
        library = nuisi.fit_library(demos, labels, names, train, {})
        for method in methods:
            jobs = [(library, demos[i], names[labels[i]], method) for i in tests]
            for task, rows in parallel_map(stream, jobs, args.n_jobs, f"{role} {method}"):
                frames.setdefault((method, role, task), []).append(rows)
    bins = [f"p in [{lo}, {hi})" for lo, hi in zip(BINS, (*BINS[1:], 1), strict=True)]
    header = ["estimator", "task probabilities", "frames", "right", "wrong with p >= 0.99"]
    rows = []
    for method in methods:
        every = np.concatenate(
            [r for key, runs in frames.items() if key[0] == method for r in runs]
        )
        for c, label in enumerate(LABELS):
            right, prob = every[:, 2 * c] == 1, every[:, 2 * c + 1]
            wrong_sure = int((~right & (prob >= 0.99)).sum())
            rows.append(
                [method, label, str(right.size), f"{right.mean():.3f}"]
                + [f"{wrong_sure} of {int((~right).sum())}", *reliability(right, prob)]
            )
    per_cell = [
        [f"{role.split()[0]} {task}", *(summary(np.concatenate(parts), c) for c in (0, 1))]
        for (method, role, task), parts in sorted(frames.items())
        if method == DEFAULT_METHOD
    ]
    cmd = "python -m experiments.task_confidence" + (" --quick" if args.quick else "")
    body = (
        f"Command: `{cmd}` ({time.perf_counter() - start:.0f} s on {args.n_jobs} worker(s)). "
        "NuiSI protocol 2 (the dataset authors'), every registered estimator with its "
        "defaults, its beliefs after every frame. Reliability: per bin of the most probable "
        "task's p, `frames: share right`.\n\n"
        + markdown_table(header + bins, rows)
        + f"\n\nThe default ({DEFAULT_METHOD}) per observed agent and action, `right / wrong "
        "with p >= 0.99` (shares of the frames):\n\n" + markdown_table(["cell", *LABELS], per_cell)
    )
    write_result(args.out, "task_confidence", "NuiSI: how honest the task probabilities are", body)
    return body


if __name__ == "__main__":
    main()
