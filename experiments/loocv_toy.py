"""Leave-one-out task recognition on the seeded synthetic 3-task data.

Run: ``python -m experiments.loocv_toy``. For each observed fraction, every demonstration
of every task is held out in turn (its task refitted without it), and recognised from
every second sample of its first part with 5 mm noise: by a library fitted with the
sensor noise known (``obs_noise=0.005``) and by one fitted with no noise argument (the
defaults, ``obs_noise="auto"``). Prints a markdown table.
"""

from __future__ import annotations

import argparse

import numpy as np

import phasefilter as pf
from experiments._common import markdown_table
from phasefilter.sim.synthetic import make_toy_dataset

NOISE = 0.005


def main(argv: list[str] | None = None) -> str:
    """Run and return the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.25, 0.5])
    args = parser.parse_args(argv)
    data = make_toy_dataset(np.random.default_rng(args.seed))
    full = {name: pf.InteractionProMP.fit(d, obs_noise=NOISE) for name, d in data.items()}
    rows = []
    for fraction in args.fractions:
        rng = np.random.default_rng(42)
        hits = {"plugin": 0, "marginal": 0, "defaults": 0}
        alpha_err, n = [], 0
        for name, demos in data.items():
            for i, demo in enumerate(demos):
                fold = dict(full)
                fold[name] = pf.InteractionProMP.fit(demos[:i] + demos[i + 1 :], obs_noise=NOISE)
                library = pf.TaskLibrary(fold)
                idx = np.arange(0, max(int(fraction * demo.n_steps), 1), 2)
                y = demo.human[idx] + rng.normal(0.0, NOISE, (idx.size, 3))
                for rule in ("plugin", "marginal"):
                    rec = library.recognize(demo.t[idx], y, rule=rule)
                    hits[rule] += rec.task == name
                # library defaults: no noise argument (obs_noise="auto", phasefilter.model.noise)
                fold_demos = {**data, name: demos[:i] + demos[i + 1 :]}
                default = pf.TaskLibrary.fit(fold_demos).recognize(demo.t[idx], y)
                hits["defaults"] += default.task == name
                alpha_err.append(abs(rec.map_alpha[name] - fold[name].duration / demo.duration))
                n += 1
        rows.append(
            [
                f"{fraction:.0%}",
                n,
                f"{hits['plugin'] / n:.3f}",
                f"{hits['marginal'] / n:.3f}",
                f"{np.median(alpha_err):.3f}",
                f"{hits['defaults'] / n:.3f}",
            ]
        )
    table = markdown_table(
        [
            "observed",
            "folds",
            "accuracy plugin",
            "accuracy marginal",
            "median |alpha* - alpha|",
            "accuracy, library defaults (no noise argument)",
        ],
        rows,
    )
    print(table)
    return table


if __name__ == "__main__":
    main()
