"""The end-to-end demonstration behind ``make demo`` / ``phasefilter demo``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from phasefilter._validation import check_scalar
from phasefilter.tasks import TaskLibrary

MOCAP_NOISE = 0.005  # metres


def run_toy_demo(out: str | Path = "demo-output", seed: int = 0, fraction: float = 0.25) -> dict:
    """Fit a 3-task library on seeded synthetic data, recognise one unseen trial per task.

    Prints task probabilities and alpha, writes ``robot_prediction_<task>.png`` under
    ``out``. Returns a dict of the printed results.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from phasefilter.plotting import plot_bands, plot_probabilities
    from phasefilter.sim.synthetic import make_toy_dataset, toy_trial

    fraction = check_scalar(fraction, "fraction", 0.0, 1.0, strict_min=True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    data = make_toy_dataset(rng)
    library = TaskLibrary.fit(data, obs_noise=MOCAP_NOISE)
    print(f"fitted {len(library)} tasks: " + ", ".join(f"{n} ({len(data[n])} demos)" for n in data))
    results = {}
    for name in library.names:
        trial = toy_trial(name, rng)
        n_seen = max(int(fraction * trial.n_steps), 1)
        t_obs = trial.t[:n_seen]
        y_obs = trial.human[:n_seen] + rng.normal(0.0, MOCAP_NOISE, (n_seen, trial.n_human))
        start = time.perf_counter()
        rec = library.recognize(t_obs, y_obs)
        elapsed = time.perf_counter() - start
        true_alpha = library[name].duration / trial.duration
        probs = ", ".join(f"{k}={v:.3f}" for k, v in rec.probabilities.items())
        print(
            f"true {name:<17} -> recognised {rec.task:<17} [{probs}] "
            f"alpha*={rec.alpha[rec.task]:.3f} (true {true_alpha:.3f}), {elapsed * 1e3:.1f} ms"
        )
        dist = rec.predict(trial.t)
        err = np.degrees(np.sqrt(np.mean((dist.robot.mean[-1] - trial.robot[-1]) ** 2)))
        fig = plt.figure(figsize=(13, 6.5))
        grid = fig.add_gridspec(2, 5)
        axes = [fig.add_subplot(grid[i // 4, i % 4]) for i in range(7)]
        plot_bands(
            dist,
            trial,
            part="robot",
            axes=axes,
            labels=[f"robot joint {j + 1} [rad]" for j in range(7)],
        )
        for ax in axes:
            ax.axvline(t_obs[-1], color="C3", ls=":", lw=1)
        plot_probabilities(rec.probabilities, ax=fig.add_subplot(grid[0, 4]))
        fig.suptitle(
            f"{name}: {fraction:.0%} of the movement observed (dotted line); "
            f"final joint error {err:.1f} deg RMS"
        )
        fig.tight_layout()
        path = out / f"robot_prediction_{name}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        results[name] = {
            "task": rec.task,
            "probabilities": rec.probabilities,
            "alpha": rec.alpha[rec.task],
            "true_alpha": true_alpha,
            "final_error_deg": err,
            "figure": str(path),
        }
        print(f"  final robot joint error {err:.2f} deg RMS; wrote {path}")
    return results
