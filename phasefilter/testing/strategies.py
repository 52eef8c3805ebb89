"""Hypothesis strategies for property tests of phasefilter (and of code built on it).

Needs ``hypothesis`` (the ``dev`` extra). Every strategy draws seeded numpy data, so a
failing example is reproduced from hypothesis' own report.

- :func:`spd_matrices`: symmetric positive definite covariances with bounded conditioning;
- :func:`demonstration_sets`: a few smooth demonstrations of one task at different speeds;
- :func:`observation_sets`: irregular observation times inside a movement with values and
  random occlusion masks (NaN).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

from phasefilter.model.demonstration import Demonstration


@st.composite
def spd_matrices(draw: Any, n: int, min_eig: float = 1e-3, max_eig: float = 10.0) -> np.ndarray:
    """An (n, n) SPD matrix with eigenvalues in [min_eig, max_eig]."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    eig = rng.uniform(min_eig, max_eig, n)
    out = (q * eig) @ q.T
    return 0.5 * (out + out.T)


@st.composite
def demonstration_sets(
    draw: Any,
    n_human: int = 2,
    n_robot: int = 1,
    min_demos: int = 3,
    max_demos: int = 6,
    shape_seed: int | None = None,
) -> list[Demonstration]:
    """Smooth demonstrations of one task (a shared shape plus variation) at 0.8-1.6 s."""
    n_demos = draw(st.integers(min_demos, max_demos))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    base = np.random.default_rng(shape_seed if shape_seed is not None else seed).normal(
        size=(n_human + n_robot, 3)
    )
    demos = []
    for _ in range(n_demos):
        duration = rng.uniform(0.8, 1.6)
        t = np.linspace(0.0, duration, 40)
        z = t / duration
        coef = base + 0.1 * rng.normal(size=base.shape)
        dofs = np.stack([c[0] + c[1] * z + c[2] * np.sin(3 * z) for c in coef], axis=1)
        dofs = dofs + rng.normal(0.0, 0.003, dofs.shape)
        demos.append(Demonstration(t, dofs[:, :n_human], dofs[:, n_human:]))
    return demos


@st.composite
def observation_sets(
    draw: Any, n_human: int, duration: float = 1.2, max_obs: int = 8, p_missing: float = 0.3
) -> tuple[np.ndarray, np.ndarray]:
    """Sorted times in (0, duration) and values with NaN occlusions, shapes (m,), (m, P)."""
    m = draw(st.integers(1, max_obs))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.02, duration, m))
    y = rng.normal(size=(m, n_human))
    y[rng.random(y.shape) < p_missing] = np.nan
    return t, y
