"""Per-sample cost of the online filter against the performance targets, and its scaling.

Problem: K = 3 tasks, A = the grid's default (35) alphas, P = 3, Q = 7, N = 20; trials of
150 samples at 50 Hz (>= 1500 updates per method). Reported: medians (and p99 for the
update), each against its target; the import time and the first update in a fresh process,
with the compile cache empty (cold) and filled (warm); a scaling table of the onset-free
grid update (``onset_step=0``: K x A hypotheses) against K, A and N.

Run: ``OPENBLAS_NUM_THREADS=1 python -m experiments.bench_kernel`` (and without the
variable). ``--quick``: fewer trials, a smaller scaling table and no cold-cache process
(a smoke test).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap

import numpy as np

import phasefilter as pf
from experiments._common import (
    add_out_option,
    blas_threads,
    markdown_table,
    time_call,
    write_bench,
)
from phasefilter._core import kernels as _kernels
from phasefilter.inference import estimator_names
from phasefilter.inference.grid.posterior import DEFAULT_N_ALPHA as A_DEFAULT
from phasefilter.sim.synthetic import make_toy_dataset, toy_trial

N_SAMPLES = 150
TARGETS_MS = {  # the performance issue's targets (ms)
    "grid update": 0.35,
    "grid update p99": 0.6,
    "kalman update per task": 0.1,
    "update, 3 tasks": 1.0,  # the robust-filter issue's budget for the default update
    "robot command": 0.2,  # the robust-filter issue: the next command over the timing belief
    "robot mean, 150 steps": 2.0,  # 150 steps of the robot mean over the timing belief
    "robot mean": 0.05,
    "full predict": 0.3,
    "grid / numpy downdate": 0.2,  # the real-time issue: the grid update against numpy
    "batch recognize m=50": 5.0,
    "import": 500.0,
    "first update, warm cache": 50.0,
}


def update_times(library: pf.TaskLibrary, method: str, trials: list, noise: list, **kw):
    """Seconds of every ``update`` call, a fresh filter per trial."""
    import time

    out = []
    for trial, eps in zip(trials, noise, strict=True):
        online = pf.OnlineFilter(library, method, **kw)
        for j in range(N_SAMPLES):
            y = trial.human[j] + eps[j]
            start = time.perf_counter()
            online.update(trial.t[j], y)
            out.append(time.perf_counter() - start)
    return np.array(out)


def command_times(library: pf.TaskLibrary, method: str, trial, noise, start: int) -> np.ndarray:
    """Seconds of the next robot command (one step ahead, over the timing belief), each
    taken right after an update, as a control loop asks it (nothing cached for the belief)."""
    import time

    online = pf.OnlineFilter(library, method)
    out = []
    for j in range(N_SAMPLES):
        online.update(trial.t[j], trial.human[j] + noise[j])
        if j >= start:
            t_next = np.array([trial.t[j] + 0.02])
            begin = time.perf_counter()
            online.predict_robot_mean(t_next)
            out.append(time.perf_counter() - begin)
    return np.array(out)


def record_kib_per_sample(library: pf.TaskLibrary, method: str, trial, noise) -> float:
    """Memory (KiB) a ``record=True`` filter holds per sample, traced by ``tracemalloc``.

    The same stream through a filter with and without ``record``; the difference of the
    memory each holds after the last sample (their states are the same), per sample.
    """
    import tracemalloc

    held = []
    for record in (True, False):
        tracemalloc.start()
        online = pf.OnlineFilter(library, method, record=record)
        for j in range(N_SAMPLES):
            online.update(trial.t[j], trial.human[j] + noise[j])
        held.append(tracemalloc.get_traced_memory()[0])
        tracemalloc.stop()
        del online
    return (held[0] - held[1]) / N_SAMPLES / 1024.0


def fresh_process_ms(cache_dir: str | None) -> tuple[float, float, float]:
    """Import, filter construction and first update (ms) in a new interpreter.

    ``cache_dir``: numba's compile cache for it (None: the installation's own).
    """
    code = textwrap.dedent(
        """
        import time
        start = time.perf_counter()
        import numpy as np
        import phasefilter as pf
        imported = time.perf_counter() - start
        from phasefilter.sim.synthetic import make_toy_dataset
        # noise_time=0: choosing it streams demonstrations through the grid, which would
        # load (or compile) the kernel inside the fit, before the construction is timed
        library = pf.TaskLibrary.fit(
            make_toy_dataset(np.random.default_rng(0)), obs_noise=0.005, noise_time=0.0
        )
        start = time.perf_counter()
        online = pf.OnlineFilter(library)
        built = time.perf_counter() - start
        start = time.perf_counter()
        online.update(0.1, [0.1, 0.2, 0.3])
        print(imported * 1e3, built * 1e3, (time.perf_counter() - start) * 1e3)
        """
    )
    env = dict(os.environ) if cache_dir is None else dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    imported, built, first = map(float, out.stdout.split())
    return imported, built, first


def renamed_library(base: dict, n_tasks: int, n_basis: int) -> pf.TaskLibrary:
    """``n_tasks`` tasks cycling through the toy tasks' demos (distinct names)."""
    names = list(base)
    demos = {f"task{k}": base[names[k % len(names)]] for k in range(n_tasks)}
    return pf.TaskLibrary.fit(demos, n_basis=n_basis, obs_noise=0.005)


def verdict(name: str, value_ms: float) -> str:
    target = TARGETS_MS[name]
    return f"≤ {target:g}: {'met' if value_ms <= target else 'missed'}"


def downdate_times(B: int, n_basis: int, repeats: int) -> tuple[np.ndarray, np.ndarray]:
    """Seconds of one grid-sized downdate with its gate distance: compiled, and plain numpy.

    ``B`` Gaussians over 3 human DoFs of ``n_basis`` weights each, a sample of all three
    components: the compiled :func:`structured_update` filling ``d2`` as it goes, and the
    numpy reference of the same step (:func:`reference_update` and
    :func:`innovation_distance`).
    """
    rng = np.random.default_rng(1)
    n, m = 3 * n_basis, 3
    A = rng.normal(size=(B, n, n)) / np.sqrt(n)
    cov = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(n)
    mean = rng.normal(size=(B, n))
    lead, psi = np.empty((B, m, 0)), rng.random((B, n_basis))
    offsets = np.arange(m) * n_basis
    residual, r_diag = rng.normal(size=(B, m)), np.full((B, m), 0.005**2)
    out, d2 = (np.empty((B, n)), np.empty((B, n, n))), np.empty(B)

    def compiled():
        _kernels.structured_update(mean, cov, lead, psi, offsets, residual, r_diag, out, d2)

    def reference():
        _kernels.innovation_distance(cov, lead, psi, offsets, residual, r_diag)
        _kernels.reference_update(mean, cov, lead, psi, offsets, residual, r_diag, out)

    return time_call(compiled, repeats), time_call(reference, repeats)


def main(argv: list[str] | None = None) -> str:
    """Run the benchmark; print and return the tables."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=10, help="trials per method")
    parser.add_argument("--quick", action="store_true", help="smoke test: small and fast")
    add_out_option(parser, "bench_kernel")
    args = parser.parse_args(argv)
    repeats = 2 if args.quick else args.repeats
    rng = np.random.default_rng(0)
    data = make_toy_dataset(rng)
    library = pf.TaskLibrary.fit(data, n_basis=20, obs_noise=0.005)
    trials = [
        toy_trial(library.names[i % 3], rng, duration=(N_SAMPLES - 1) / 50.0)
        for i in range(repeats)
    ]
    noise = [rng.normal(0.0, 0.005, (N_SAMPLES, 3)) for _ in trials]
    t_query = np.linspace(0.0, trials[0].duration, 150)
    trial, m = trials[0], 50
    rows = []

    def row(name, value_ms, target=None):
        rows.append([name, f"{value_ms:.3f}", verdict(target, value_ms) if target else ""])

    grid = update_times(library, "grid", trials, noise)
    paper = update_times(library, "grid", trials, noise, onset_step=0.0)
    kalman = update_times(library, "kalman", trials, noise)
    row(f"grid update (median of {grid.size})", np.median(grid) * 1e3, "grid update")
    row("grid update p99", np.percentile(grid, 99) * 1e3, "grid update p99")
    row("grid update, onset_step=0 (the paper's clock)", np.median(paper) * 1e3, "grid update")
    row("grid update, onset_step=0, p99", np.percentile(paper, 99) * 1e3, "grid update p99")
    B = len(library) * A_DEFAULT
    kernel_s, numpy_s = downdate_times(B, 20, 50 if args.quick else 500)
    row(f"numpy reference downdate with its gate distance, B = {B}", np.median(numpy_s) * 1e3)
    row("compiled downdate with its gate distance", np.median(kernel_s) * 1e3)
    row(
        "compiled downdate / numpy reference (ratio, not ms)",
        np.median(kernel_s) / np.median(numpy_s),
        "grid / numpy downdate",
    )
    row(
        "grid update, onset_step=0 / numpy reference downdate (ratio, not ms)",
        np.median(paper) / np.median(numpy_s),
        "grid / numpy downdate",
    )
    per_task = np.median(kalman) * 1e3 / len(library)
    row(f"kalman update per task (median of {kalman.size})", per_task, "kalman update per task")
    row("kalman update p99 (3 tasks)", np.percentile(kalman, 99) * 1e3)
    for label, options in (("", {}), (", temper=False", {"temper": False})):
        mixture = update_times(library, "mixture", trials, noise, **options)
        row(f"mixture update{label} (median, 3 tasks)", np.median(mixture) * 1e3, "update, 3 tasks")
        row(f"mixture update{label} p99", np.percentile(mixture, 99) * 1e3)
    for method in estimator_names():
        online = pf.OnlineFilter(library, method)
        for j in range(m):
            online.update(trial.t[j], trial.human[j])
        for average, label in ((True, "over the timing belief"), (False, "at the MAP timing")):
            mean_ms = np.median(
                time_call(lambda o=online, a=average: o.predict_robot_mean(t_query, average=a), 200)
            )
            row(f"{method}: robot mean, 150 steps, {label}", mean_ms * 1e3, "robot mean")
            if average:
                row(
                    f"{method}: robot mean, 150 steps, {label} (robust-filter issue)",
                    mean_ms * 1e3,
                    "robot mean, 150 steps",
                )
            full_ms = np.median(
                time_call(lambda o=online, a=average: o.predict(t_query, average=a), 50)
            )
            row(f"{method}: full predict, 150 steps, {label}", full_ms * 1e3, "full predict")
    memory = []
    for method in estimator_names():
        command = np.concatenate(
            [
                command_times(library, method, tr, eps, 10)
                for tr, eps in zip(trials, noise, strict=True)
            ]
        )
        row(
            f"{method}: next robot command (1 step over the timing belief, after each update)",
            np.median(command) * 1e3,
            "robot command",
        )
        memory.append(
            [method, f"{record_kib_per_sample(library, method, trials[0], noise[0]):.2f}"]
        )
    recognize = time_call(lambda: library.recognize(trial.t[:m], trial.human[:m]), 30)
    row(
        f"batch recognize, 3 x {A_DEFAULT}, m = 50",
        np.median(recognize) * 1e3,
        "batch recognize m=50",
    )
    if args.quick:  # one fresh process on the installation's cache, warm by now
        cold, warm = None, np.array(fresh_process_ms(None))
    else:
        with tempfile.TemporaryDirectory() as cache:
            cold = fresh_process_ms(cache)
            warm = np.median([fresh_process_ms(cache) for _ in range(5)], axis=0)
    row("import phasefilter (fresh process, median)", warm[0], "import")
    if cold is not None:
        row("OnlineFilter construction, compile cache empty (compiles the kernel)", cold[1])
    row("OnlineFilter construction, compile cache warm (loads it)", warm[1])
    if cold is not None:
        row("first update after a cold start", cold[2])
    row("first update, compile cache warm", warm[2], "first update, warm cache")
    kernel = "numba" if _kernels.kernel_available() else "numpy (numba missing or switched off)"
    problem = f"K=3, A={A_DEFAULT}, P=3, Q=7, N=20"
    head = f"{problem}; BLAS threads: {blas_threads()}; bank kernel: {kernel}"
    table = markdown_table(["quantity", "ms", "target"], rows)

    scaling = []
    sizes = (
        [("K", k, 25, 20) for k in (1, 3)] + [("A", 3, a, 20) for a in (10, 25)]
        if args.quick
        else [("K", k, 25, 20) for k in (1, 2, 3, 5, 10)]
        + [("A", 3, a, 20) for a in (10, 25, 35, 50, 100)]
        + [("N", 3, 25, n) for n in (10, 20, 30, 40)]
    )
    short = trials[:2]
    for varied, K, A, N in sizes:
        lib = renamed_library(data, K, N)
        times = update_times(lib, "grid", short, noise[:2], n_alpha=A, onset_step=0.0)
        ms = float(np.median(times)) * 1e3
        scaling.append([varied, K, A, N, K * A, f"{ms:.3f}", f"{ms / (K * A) * 1e3:.2f}"])
    scale_table = markdown_table(
        ["varied", "K", "A", "N", "K·A", "grid update [ms]", "per hypothesis [µs]"], scaling
    )
    scale_head = "Grid update against the problem size (onset-free, onset_step=0):"
    memory_table = markdown_table(["method", "KiB per sample (target ≤ 4)"], memory)
    memory_head = (
        "Memory a `record=True` filter keeps per sample (tracemalloc, less `record=False`):"
    )
    text = f"{head}\n\n{table}\n\n{memory_head}\n\n{memory_table}\n\n{scale_head}\n\n{scale_table}"
    return write_bench(args, "bench_kernel", "Per-sample cost of the online filters", text)


if __name__ == "__main__":
    main()
