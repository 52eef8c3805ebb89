"""The end-to-end demonstrations behind ``make demo`` / ``phasefilter demo``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from phasefilter._core.validation import check_scalar
from phasefilter.inference.protocol import DEFAULT_METHOD
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.training.models import TaskLibrary


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def run_sim_demo(
    out: str | Path = "demo-output", seed: int = 0, method: str = DEFAULT_METHOD
) -> list[dict]:
    """The collaborative assembly in simulation, one unseen trial of each task.

    Generates the seeded default dataset (pybullet KUKA iiwa), fits the task library and
    the time-aligned baseline, runs each trial through the closed loop (act on the online
    belief) and the baseline (wait for the end), prints a results table and writes, under
    ``out``, ``handover_<task>.gif``, ``strip_<task>.png`` and ``belief_<task>.png``, and the
    fitted ``library.npz`` and the first trial as ``session.npz`` (for ``phasefilter smooth``).

    Returns
    -------
    list of dict, one row of the printed table per task
    """
    from tqdm import tqdm

    from phasefilter.baselines.time_aligned import TimeAlignedProMP
    from phasefilter.plotting import plot_timeline
    from phasefilter.sim.arm import ArmSimulator
    from phasefilter.sim.assembly import assembly_trial, make_assembly_dataset
    from phasefilter.sim.render import frames_of, save_gif, save_strip
    from phasefilter.sim.scenario import LoopConfig, run_phase_policy, run_wait_policy

    plt = _pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    every = 2
    config = LoopConfig(method=method, record_frames=every)
    rows = []
    with ArmSimulator() as sim:
        start = time.perf_counter()
        data = make_assembly_dataset(seed, sim=sim)
        library = TaskLibrary.fit(data, obs_noise=MOCAP_NOISE)
        aligned = {n: TimeAlignedProMP.fit(d, obs_noise=MOCAP_NOISE) for n, d in data.items()}
        counts = ", ".join(f"{n} {len(d)}" for n, d in data.items())
        print(f"dataset ({counts} demos) and models ready in {time.perf_counter() - start:.1f} s")
        library.save(out / "library.npz")
        rng = np.random.default_rng(seed + 1000)
        for i, name in enumerate(tqdm(library.names, desc="closed loop", unit="task")):
            trial = assembly_trial(sim, name, rng)
            if i == 0:
                _save_demo_session(trial, name, out / "session.npz", seed)
            phase = run_phase_policy(sim, library, trial, name, rng, config)
            images = frames_of(sim, phase, every)
            save_gif(images, out / f"handover_{name}.gif")
            save_strip(images, out / f"strip_{name}.png")
            wait = run_wait_policy(  # the fair baseline: wait, then move as fast as allowed
                sim, library, aligned, trial, name, rng, LoopConfig(method=method), motion="direct"
            )
            axes = plot_timeline(
                phase.t,
                phase.probabilities,
                phase.names,
                phase.phase,
                {
                    "arm starts": phase.reaction_time,
                    "handover": phase.handover_time,
                    "fastest waiting robot: handover": wait.handover_time,
                },
            )
            axes[0].set_title(f"{name}: belief while the person moves ({method} filter)")
            plt.tight_layout()
            plt.savefig(out / f"belief_{name}.png", dpi=90)
            plt.close("all")
            gain = wait.handover_time - phase.handover_time
            rows.append(
                {
                    "task": name,
                    "recognised": phase.task,
                    "duration_s": trial.duration,
                    "start_s": phase.reaction_time,
                    "handover_s": phase.handover_time,
                    "wait_handover_s": wait.handover_time,
                    "gain_s": gain,
                    "gain_pct": 100 * gain / wait.handover_time,
                    "joint_error_deg": phase.final_joint_error_deg,
                    "wait_joint_error_deg": wait.final_joint_error_deg,
                    "distance_cm": phase.handover_distance_cm,
                    "wait_distance_cm": wait.handover_distance_cm,
                }
            )
    header = (
        "task",
        "recognised",
        "human [s]",
        "arm starts [s]",
        "handover [s]",
        "fastest wait: handover [s]",
        "sooner by",
        "joint err [deg]",
        "wait: joint err",
        "hand dist [cm]",
        "wait: dist",
    )
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print(
            f"| {r['task']} | {r['recognised']} | {r['duration_s']:.2f} | {r['start_s']:.2f} | "
            f"{r['handover_s']:.2f} | {r['wait_handover_s']:.2f} | "
            f"{r['gain_s']:.2f} s ({r['gain_pct']:.0f} %) | {r['joint_error_deg']:.2f} | "
            f"{r['wait_joint_error_deg']:.2f} | {r['distance_cm']:.1f} | "
            f"{r['wait_distance_cm']:.1f} |"
        )
    print(f"wrote {len(list(out.glob('*')))} files to {out}/")
    return rows


def _save_demo_session(trial: Any, name: str, path: Path, seed: int) -> None:
    """The trial as a recorded session (25 Hz mocap with gaps, the arm's joints) to smooth."""
    from phasefilter.io.session import Session
    from phasefilter.sim.observe import MocapModel

    rng = np.random.default_rng(seed + 2000)  # its own stream: the demo's results stay put
    t = trial.t[::2]
    y = MocapModel().observe(t, trial.human[::2], rng)
    meta = {"task": name, "source": "phasefilter demo (simulated KUKA iiwa assembly)"}
    Session(t, y, meta, trial.robot[::2]).save(path)


def run_toy_demo(out: str | Path = "demo-output", seed: int = 0, fraction: float = 0.25) -> dict:
    """Fit a 3-task library on seeded synthetic data, recognise one unseen trial per task.

    Pure numpy (no physics engine). Prints task probabilities and alpha, writes
    ``robot_prediction_<task>.png`` under ``out``. Returns a dict of the printed results.
    """
    from phasefilter.plotting import plot_bands, plot_probabilities
    from phasefilter.sim.synthetic import make_toy_dataset, toy_trial

    plt = _pyplot()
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
            f"alpha*={rec.map_alpha[rec.task]:.3f} (true {true_alpha:.3f}), {elapsed * 1e3:.1f} ms"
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
        plot_probabilities(rec.probabilities, ax=fig.add_subplot(grid[1, 4]))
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
            "alpha": rec.map_alpha[rec.task],
            "true_alpha": true_alpha,
            "final_error_deg": err,
            "figure": str(path),
        }
        print(f"  final robot joint error {err:.2f} deg RMS; wrote {path}")
    return results
