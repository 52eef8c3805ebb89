"""Shared seeded fixtures."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import make_toy_dataset


@pytest.fixture(scope="session")
def toy_data() -> dict[str, list[pf.Demonstration]]:
    return make_toy_dataset(np.random.default_rng(12345))


@pytest.fixture(scope="session")
def library(toy_data) -> pf.TaskLibrary:
    return pf.TaskLibrary.fit(toy_data, obs_noise=MOCAP_NOISE)


@pytest.fixture(scope="session")
def small_model() -> pf.InteractionProMP:
    """A small model (P = 2, Q = 2, N = 5) from random smooth demos of different durations."""
    rng = np.random.default_rng(7)
    demos = []
    for _ in range(6):
        duration = rng.uniform(0.8, 1.6)
        t = np.linspace(0.0, duration, 40)
        z = t / duration
        coef = rng.normal(size=(4, 3))
        dofs = np.stack([c[0] + c[1] * z + c[2] * np.sin(3 * z) for c in coef], axis=1)
        demos.append(pf.Demonstration(t, dofs[:, :2], dofs[:, 2:]))
    return pf.InteractionProMP.fit(demos, n_basis=5, obs_noise=0.05)


def random_observations(rng, model, n_obs, alpha, p_missing=0.3):
    """Irregular times inside the movement and random NaN masks."""
    t = np.sort(rng.uniform(0.0, model.duration / alpha, n_obs))
    y = rng.normal(size=(n_obs, model.n_human))
    y[rng.random(y.shape) < p_missing] = np.nan
    return t, y
