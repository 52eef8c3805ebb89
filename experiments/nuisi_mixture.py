"""Why the Gaussian-sum estimator loses to the grid on real skeletons: its variants on NuiSI.

The dataset authors' protocol of :mod:`experiments.nuisi` (per action the first 80 % of the
recordings train, the rest test; one agent's shoulder, elbow and wrist observed every frame,
the partner's same joints predicted 5-9 frames ahead; error in cm^2, mean over all windows of
a cell), library defaults, streamed through the grid and through variants of
``method="mixture"`` that take its ingredients away one by one: the drifting motion model,
the rate spread of each component's alpha cell (``spread``), the phase spread at its onset
(``onset_std``), the late-onset hypotheses, and finally everything (its grid limit); and
two that change it: the plain (untempered) timing update of each component, and a steady
model with some rate noise.

Data: ``../shared/data/nuisi_v2/nuisi_v2.npz`` by default (``--data``; see
:mod:`experiments.nuisi`). Run: ``python -m experiments.nuisi_mixture [--quick] [--n-jobs 2]``
(23 min on 2 cores). ``--quick``: agent 1 observed, one test recording of each of two
actions, two variants, written to ``experiments/results/quick``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from experiments import nuisi
from experiments._common import markdown_table, parallel_map, parser, write_result

LIMIT = {"spread": False, "onset_std": 0.0}
#: (label, method, options)
VARIANTS = (
    ("grid, onset_step=0 (the paper's)", "grid", {"onset_step": 0.0}),
    ("grid (default, latent onset)", "grid", {}),
    ("mixture (default)", "mixture", {}),
    (
        "mixture, fixed onsets 0 and 0.3 s (the default before the latent onset)",
        "mixture",
        {"onsets": (0.0, 0.3)},
    ),
    ("mixture, components' timing not tempered (temper=False)", "mixture", {"temper": False}),
    ("mixture, steady model with a quarter of the rate noise", "mixture", {"steady": 0.25}),
    ("mixture, constant speed only", "mixture", {"motion": "constant"}),
    ("mixture, drifting rate only", "mixture", {"motion": "drift"}),
    ("mixture, no rate spread", "mixture", {"spread": False}),
    ("mixture, no onset phase spread", "mixture", {"onset_std": 0.0}),
    ("mixture, neither spread", "mixture", LIMIT),
    ("mixture, constant speed, neither spread", "mixture", {"motion": "constant", **LIMIT}),
    (
        "mixture, constant, neither spread, one onset, 35 log nodes (the grid's limit)",
        "mixture",
        {
            "motion": "constant",
            "onsets": (0.0,),
            "n_alpha": 35,
            "spacing": "log",
            "prune": float("inf"),
            **LIMIT,
        },
    ),
)
QUICK = (0, 2)  # the variants of a --quick run
#: The references of the right task at the true timing: its prior, and its weights
#: conditioned on the frames seen.
REFERENCES = ("prior @ true timing", "conditioned @ true timing")


def cells(
    data: Path, variants, roles, n_jobs: int, per_action: int | None, n_actions: int | None
) -> tuple[dict, list]:
    """Per (role, action) the mean window error of each variant and of the true-timing prior.

    ``per_action`` test recordings of each of the first ``n_actions`` actions (None: all).
    """
    out: dict = {}
    seconds = []
    for role in roles:
        demos, labels, _, names = nuisi.load_nuisi(data, role, nuisi.ARM_ROLES)
        train, tests = nuisi.authors_split(labels, len(names), per_action, n_actions)
        library = nuisi.fit_library(demos, labels, names, train, {})
        for label, method, options in variants:
            start = time.perf_counter()
            first = label == variants[0][0]  # the references are the same for all
            jobs = [(library, demos[i], names[labels[i]], method, options, first) for i in tests]
            for one in parallel_map(nuisi._authors_one, jobs, n_jobs, f"{role[:6]} {label[:30]}"):
                entry = out.setdefault((role, one["task"]), {})
                entry.setdefault(label, []).extend(one["error"])
                if first:
                    entry.setdefault(REFERENCES[0], []).extend(one["prior"])
                    entry.setdefault(REFERENCES[1], []).extend(one["conditioned"])
            seconds.append(time.perf_counter() - start)
    return out, seconds


def main(argv: list[str] | None = None) -> str:
    """Run, write ``nuisi_mixture.md``; return the table."""
    p = parser(__doc__)
    p.add_argument("--data", type=Path, default=nuisi.DEFAULT_DATA)
    args = p.parse_args(argv)
    variants = tuple(VARIANTS[i] for i in QUICK) if args.quick else VARIANTS
    roles = list(nuisi.ARM_ROLES)[:1] if args.quick else list(nuisi.ARM_ROLES)
    limits = (1, 2) if args.quick else (None, None)
    results, seconds = cells(args.data, variants, roles, args.n_jobs, *limits)
    keys = sorted(results)
    header = ["variant"] + [f"{role.split()[0]} {action}" for role, action in keys]
    labels = [v[0] for v in variants] + list(REFERENCES)
    rows = [[label] + [f"{np.mean(results[key][label]):.1f}" for key in keys] for label in labels]
    table = markdown_table(header, rows)
    cmd = "python -m experiments.nuisi_mixture" + (" --quick" if args.quick else "")
    body = (
        f"Command: `{cmd}` ({sum(seconds):.0f} s on {args.n_jobs} worker(s)). Protocol 2 of "
        "`experiments/nuisi.py` (the dataset authors'); mean squared error of the partner's "
        "shoulder, elbow and wrist 5-9 frames ahead [cm^2] per observed agent and action, "
        "library defaults.\n\n" + table
    )
    write_result(args.out, "nuisi_mixture", "NuiSI: the Gaussian-sum estimator's variants", body)
    return body


if __name__ == "__main__":
    main()
