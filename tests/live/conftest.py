"""Fixtures of the live-service tests: an onset-trimmed toy library and streams at rest first."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import toy_trial

#: Seconds of rest before each test stream's movement.
REST_S = 0.6


@pytest.fixture(scope="session")
def live_library(toy_data) -> pf.TaskLibrary:
    return pf.TaskLibrary.fit(toy_data, obs_noise=MOCAP_NOISE, trim_onset=True)


def stream_at_rest(name: str, seed: int, rest: float = REST_S) -> tuple[np.ndarray, np.ndarray]:
    """One noisy toy trial of task ``name`` at 50 Hz, after ``rest`` seconds at its start pose."""
    rng = np.random.default_rng(seed)
    demo = toy_trial(name, rng)
    n_rest = int(round(rest / 0.02))
    t = np.concatenate([np.arange(n_rest) * 0.02, demo.t + n_rest * 0.02])
    y = np.concatenate([np.repeat(demo.human[:1], n_rest, axis=0), demo.human])
    return t, y + rng.normal(0.0, MOCAP_NOISE, y.shape)


@pytest.fixture
def unique_name() -> str:
    """A stream name no other test (or process on this machine) uses."""
    return f"pftest-{uuid.uuid4().hex[:10]}"
