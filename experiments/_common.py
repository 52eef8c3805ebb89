"""Helpers shared by the experiment and benchmark scripts."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np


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
    except ImportError:  # pragma: no cover - threadpoolctl ships with scipy's deps usually
        import os

        return os.environ.get("OPENBLAS_NUM_THREADS", "default")
