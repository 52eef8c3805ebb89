"""Helpers shared by the experiment and benchmark scripts.

Every experiment script takes ``--quick`` (a small seeded version, used by the test suite),
``--n-jobs`` (folds and sweeps run in parallel through joblib) and ``--out`` (default
``experiments/results``), shows a progress bar and writes a markdown table plus PNG
figures there.

Larger sweeps than one machine: joblib's dask backend sends the same ``delayed`` calls to a
Dask cluster without changing the scripts' logic::

    from dask.distributed import Client
    import joblib
    client = Client("tcp://scheduler:8786")
    client.run(sys.path.insert, 0, "/path/to/phasefilter")  # workers import experiments
    with joblib.parallel_config(backend="dask"):
        main(["--n-jobs", "-1"])

The workers need phasefilter installed and the repository root on their path (the
``client.run`` line). ``tests/test_experiments.py`` runs a sweep this way on a local
two-process cluster and checks it gives the same table as ``--n-jobs 1``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 3) -> np.ndarray:
    """Wall-clock seconds of ``repeats`` calls of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - start
    return out


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def blas_threads() -> str:
    """Number of BLAS threads in use, as threadpoolctl (if installed) or the env reports."""
    try:
        from threadpoolctl import threadpool_info

        info = [p for p in threadpool_info() if p.get("user_api") == "blas"]
        return ",".join(str(p["num_threads"]) for p in info) or "?"
    except ImportError:  # pragma: no cover
        return os.environ.get("OPENBLAS_NUM_THREADS", "default")


class ExperimentParser(argparse.ArgumentParser):
    """Arguments of an experiment; ``--quick`` without ``--out`` writes to ``results/quick``.

    A quick run (a smoke test) must never write over the committed full results.
    """

    def parse_args(self, args: Sequence[str] | None = None, namespace: Any = None) -> Any:  # type: ignore[override]
        parsed = super().parse_args(args, namespace)
        if getattr(parsed, "quick", False) and parsed.out is None:
            parsed.out = RESULTS / "quick"
        elif parsed.out is None:
            parsed.out = RESULTS
        return parsed


def add_out_option(parser: argparse.ArgumentParser, name: str) -> None:
    """A benchmark's ``--out [FOLDER]``: also write ``<name>.md`` there (default results/)."""
    parser.add_argument(
        "--out",
        type=Path,
        nargs="?",
        const=RESULTS,
        default=None,
        help=f"also write {name}.md there (default folder: experiments/results)",
    )


def write_bench(args: argparse.Namespace, name: str, title: str, text: str) -> str:
    """Print a benchmark's ``text``; with ``--out`` (and not ``--quick``) write it too.

    The written file names the command that made it, with the BLAS thread variable when it
    was set to one thread.
    """
    print(text)
    if getattr(args, "out", None) is not None and not getattr(args, "quick", False):
        one = os.environ.get("OPENBLAS_NUM_THREADS") == "1"
        command = ("OPENBLAS_NUM_THREADS=1 " if one else "") + f"python -m experiments.{name} --out"
        out = args.out
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"{name}.md"
        path.write_text(f"# {title}\n\nCommand: `{command}`\n\n{text}\n\n{run_stamp()}\n")
    return text


def parser(description: str) -> argparse.ArgumentParser:
    """The arguments every experiment takes."""
    p = ExperimentParser(description=description)
    p.add_argument("--quick", action="store_true", help="small seeded version (smoke test)")
    p.add_argument("--n-jobs", type=int, default=1, help="joblib workers for folds / sweeps")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for tables and figures (default experiments/results; "
        "experiments/results/quick with --quick)",
    )
    p.add_argument("--seed", type=int, default=0)
    return p


def parallel_map(fn: Callable[..., Any], items: Iterable[Any], n_jobs: int, desc: str) -> list:
    """``[fn(item) for item in items]`` through joblib, with a tqdm progress bar."""
    from joblib import Parallel, delayed
    from tqdm import tqdm

    items = list(items)
    results = Parallel(n_jobs=n_jobs, return_as="generator")(delayed(fn)(item) for item in items)
    return list(tqdm(results, total=len(items), desc=desc, unit="run"))


def run_stamp() -> str:
    """When, at which commit and on what machine this run was made (one markdown line)."""
    import datetime
    import platform
    import subprocess

    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        try:
            return subprocess.run(
                ["git", *args], cwd=root, capture_output=True, text=True, timeout=10, check=True
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    if git("status", "--porcelain", "--untracked-files=no"):
        commit += " with local changes"
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        memory = f", {pages / 2**30:.0f} GiB"
    except (ValueError, OSError, AttributeError):
        memory = ""
    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (
        f"Run: {date}, commit {commit}; {platform.system()} {platform.machine()}, "
        f"{os.cpu_count()} cores ({cpu}){memory}, BLAS threads {blas_threads()}, "
        f"Python {platform.python_version()}."
    )


def write_result(out: Path, name: str, title: str, body: str) -> Path:
    """Write ``<out>/<name>.md`` (title, the body, the run's stamp) and return it."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.md"
    path.write_text(f"# {title}\n\n{body}\n\n{run_stamp()}\n")
    print(body)
    return path


def rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    """RMS over the last axis of ``a - b`` (radians in), in degrees."""
    return float(np.degrees(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2, axis=-1))))


def mean_std(values: Sequence[float], digits: int = 2) -> str:
    """``"m +/- s"`` of finite values."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "n/a"
    return f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


def assembly_data(seed: int = 0) -> dict:
    """The default simulated assembly dataset (15 / 20 / 13 demonstrations)."""
    from phasefilter.sim.assembly import make_assembly_dataset

    return make_assembly_dataset(seed)


#: Seed of the toy tasks' demonstrations every toy-task experiment fits its library on.
TOY_SEED = 12345


def toy_library(**fit: Any) -> Any:
    """``TaskLibrary.fit`` on the seeded toy tasks (``phasefilter.sim.synthetic``), ``fit``
    passed on (e.g. ``obs_noise``)."""
    import phasefilter as pf
    from phasefilter.sim.synthetic import make_toy_dataset

    return pf.TaskLibrary.fit(make_toy_dataset(np.random.default_rng(TOY_SEED)), **fit)


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
