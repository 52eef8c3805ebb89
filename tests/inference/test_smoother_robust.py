"""The smoother under spikes: the outlier gate in the graph (gtsam's truncated least squares)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import phasefilter as pf
from phasefilter.inference import smoother as sm
from phasefilter.inference.robust import DEFAULT_GATE
from phasefilter.inference.smoother.factors import gate_radius, gated_noise
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import toy_trial

gtsam = pytest.importorskip("gtsam")


def sparse_session(name, seed, n_spikes=0, spike_at=None):
    """Every 2nd sample of a noisy toy trial (z truth alongside), with ``n_spikes`` random
    spikes and one of 1000 at index ``spike_at``."""
    rng = np.random.default_rng(seed)
    demo = toy_trial(name, rng)
    t, truth = demo.t[::2], np.linspace(0.0, 1.0, demo.t.size)[::2]
    y = demo.human[::2] + rng.normal(0.0, MOCAP_NOISE, (t.size, 3))
    spiked = y.copy()
    where = rng.choice(np.arange(3, t.size - 3), n_spikes, replace=False)
    spiked[where] += rng.choice([-1.0, 1.0], (n_spikes, 3)) * rng.uniform(10, 1000, (n_spikes, 1))
    if spike_at is not None:
        spiked[spike_at] = 1000.0
    return pf.Session(t, y), pf.Session(t, spiked), truth


def phase_rmse(result, task, session, truth):
    z = np.array([result.phase(tj, task=task).value for tj in session.t])
    return float(np.sqrt(np.mean((z - truth) ** 2)))


def test_gate_radius_is_the_gates_chi_square_quantile():
    for m in (1, 2, 3):
        expected = np.sqrt(stats.chi2.isf(DEFAULT_GATE, m))
        assert gate_radius(m, DEFAULT_GATE) == pytest.approx(expected, rel=1e-9)
    noise = gated_noise(3, DEFAULT_GATE)
    assert isinstance(noise, gtsam.noiseModel.Robust)


@pytest.mark.slow
def test_robust_factors_change_nothing_on_a_clean_session(library):
    # the right task's errors all lie within the gate's radius: the graph is the Gaussian one
    # (the wrong tasks' do not, and are only down-weighted further)
    name = library.names[0]
    clean, _, _ = sparse_session(name, seed=1)
    robust = sm.smooth(library, clean, tasks="all")
    gaussian = sm.smooth(library, clean, tasks="all", gate=0.0)
    a, b = robust.tasks[name], gaussian.tasks[name]
    np.testing.assert_allclose(a.state_mean, b.state_mean, atol=1e-6)
    np.testing.assert_allclose(a.state_cov, b.state_cov, rtol=1e-4, atol=1e-10)
    np.testing.assert_allclose(a.weights_mean, b.weights_mean, atol=1e-6)
    assert a.log_evidence == pytest.approx(b.log_evidence, abs=1e-4)
    assert robust.task == gaussian.task == name


def test_a_spike_counts_as_a_sample_not_seen(library):
    # zero weight beyond the gate: the MAP is that of the session with the spike removed
    name = library.names[2]
    clean, spiked, _ = sparse_session(name, seed=3, spike_at=25)
    missing = pf.Session(clean.t, np.where(np.arange(clean.t.size)[:, None] == 25, np.nan, clean.y))
    a = sm.smooth(library, spiked, tasks=[name]).tasks[name]
    b = sm.smooth(library, missing, tasks=[name]).tasks[name]
    # (closely, not exactly: the motion noise is evaluated at each run's start values, which
    # the forward filter gives slightly differently; a spike with any weight moves the phase
    # by ~1e-2, Huber's did)
    np.testing.assert_allclose(a.state_mean[:, 0], b.state_mean[:, 0], atol=1e-4)
    np.testing.assert_allclose(a.state_mean[:, 1], b.state_mean[:, 1], atol=1e-3)
    np.testing.assert_allclose(a.weights_mean, b.weights_mean, atol=1e-4)
    np.testing.assert_allclose(a.state_cov, b.state_cov, rtol=1e-2, atol=1e-8)


@pytest.mark.parametrize("method", ["batch", "fixed-lag"])
def test_a_1000_spike_neither_crashes_nor_moves_the_answer(library, method):
    name = library.names[1]
    clean, spiked, truth = sparse_session(name, seed=2, spike_at=40)  # the spike
    result = sm.smooth(library, spiked, method)
    assert result.task == name
    reference = sm.smooth(library, clean, method)
    clean_error = phase_rmse(reference, name, clean, truth)
    assert phase_rmse(result, name, spiked, truth) <= 1.5 * clean_error + 0.005
    z = result.phase(spiked.t[-1], task=name)
    assert np.isfinite(z.value) and z.std > 0


@pytest.mark.slow
def test_two_percent_spikes_keep_the_batch_phase_close_to_the_clean_twin(library):
    worse = []
    for seed in range(4):
        name = library.names[seed % 3]
        clean, spiked, truth = sparse_session(name, seed=10 + seed, n_spikes=2)
        robust = sm.smooth(library, spiked)
        assert robust.task == name
        worse.append(
            phase_rmse(robust, name, spiked, truth)
            / phase_rmse(sm.smooth(library, clean), name, clean, truth)
        )
    assert np.median(worse) <= 1.2, worse
