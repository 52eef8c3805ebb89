"""The outlier gate: exact against dense algebra, and every estimator shrugs off spikes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import phasefilter as pf
from phasefilter._core.kernels import innovation_distance, structured_rows, structured_update
from phasefilter.inference import estimator_names
from phasefilter.inference.robust import gate_threshold
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import toy_trial


def test_innovation_distance_equals_the_dense_mahalanobis_distance():
    rng = np.random.default_rng(0)
    B, L, N, n_dofs, m = 4, 2, 5, 3, 2
    n = L + n_dofs * N
    A = rng.normal(size=(B, n, n))
    cov = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(n)
    lead, psi = rng.normal(size=(B, m, L)), rng.random((B, N))
    offsets = L + np.array([0, 2]) * N
    residual, r_diag = rng.normal(size=(B, m)), rng.random((B, m)) + 0.1
    H = structured_rows(lead, psi, offsets, n)
    for b in range(B):
        S = H[b] @ cov[b] @ H[b].T + np.diag(r_diag[b])
        want = residual[b] @ np.linalg.solve(S, residual[b])
        got = innovation_distance(cov, lead, psi, offsets, residual, r_diag)[b]
        assert got == pytest.approx(want, rel=1e-10)
        # the update's own d^2 (compiled kernel, or the numpy fallback), which the gate reads
        d2 = np.empty(B)
        structured_update(np.zeros((B, n)), cov, lead, psi, offsets, residual, r_diag, d2=d2)
        assert d2[b] == pytest.approx(want, rel=1e-10)


@pytest.mark.parametrize("m", [1, 2, 3])
@pytest.mark.parametrize("tail", [1e-9, 1e-20])
def test_gate_threshold_is_the_chi_square_quantile(m, tail):
    assert gate_threshold(m, tail) == pytest.approx(stats.chi2.isf(tail, m), rel=1e-9)


def _stream(seed):
    rng = np.random.default_rng(seed)
    trial = toy_trial("screw_handover", rng)
    t = trial.t[::3]
    y = trial.human[::3] + rng.normal(0.0, MOCAP_NOISE, (t.size, 3))
    return trial, t, y


@pytest.mark.parametrize("method", estimator_names())
@pytest.mark.parametrize(("where", "size"), [(0, 1000.0), (12, 100.0), (25, 10.0)])
def test_one_spike_is_kept_out_and_the_belief_equals_its_clean_twin(library, method, where, size):
    _, t, y = _stream(1)
    spiked = y.copy()
    spiked[where, 1] += size  # a marker swap: metres off on one axis
    online, twin = pf.OnlineFilter(library, method), pf.OnlineFilter(library, method)
    for j, (tj, yj) in enumerate(zip(t, spiked, strict=True)):
        belief = online.update(tj, yj)
        if j != where:
            clean = twin.update(tj, y[j])
        if j > where:  # equal to rounding: the twin predicts over the gap in one step
            for name, prob in clean.probabilities.items():
                assert belief.probabilities[name] == pytest.approx(prob, rel=1e-9, abs=1e-300)
            assert belief.phase().value == pytest.approx(clean.phase().value, abs=1e-12)
            assert belief.phase().std == pytest.approx(clean.phase().std, rel=1e-9)
    assert belief.n_outliers == 1 and clean.n_outliers == 0
    assert np.isfinite(list(belief.probabilities.values())).all()


@pytest.mark.parametrize("method", estimator_names())
def test_two_percent_spikes_change_nothing_that_matters(library, method):
    """2 % of samples replaced by spikes of 10-1000x the range: recognition and phase hold."""
    for seed in range(3):
        trial, t, y = _stream(seed)
        rng = np.random.default_rng(100 + seed)
        spiked = y.copy()
        hit = rng.choice(t.size, max(1, t.size // 50), replace=False)
        spiked[hit] = y[hit] + rng.choice([-1, 1], (hit.size, 3)) * 10.0 ** rng.uniform(
            1, 3, (hit.size, 1)
        )
        half = t.size // 2
        beliefs = []
        for data in (y, spiked):
            online = pf.OnlineFilter(library, method)
            for tj, yj in zip(t[:half], data[:half], strict=True):
                belief = online.update(tj, yj)
            beliefs.append(belief)
        clean, dirty = beliefs
        assert dirty.task == clean.task == "screw_handover"
        z_true = t[half - 1] / trial.duration
        err_clean = abs(clean.phase().value - z_true)
        err_dirty = abs(dirty.phase().value - z_true)
        assert err_dirty <= 1.1 * err_clean + 0.01
        assert dirty.n_outliers == np.count_nonzero(hit < half)


@pytest.mark.xfail(
    strict=True,
    reason="the Kalman filter's gate locks it out: 3 of 40 clean streaming sessions "
    "(experiments.spike); one Gaussian per task cannot re-acquire the phase",
)
def test_the_kalman_filter_keeps_the_track_on_a_clean_stream_started_early():
    """A clean streaming session (early clock, every 3rd sample, dropouts), library defaults.

    The filter's phase falls 3 stds behind as the movement starts; from then on the gate
    rejects every true sample (d^2 > 96), and at the end the true task has lost its lead.
    """
    from experiments._common import toy_library
    from experiments.harness.sessions import streaming_session

    library = toy_library()
    rng = np.random.default_rng(25)
    name = library.names[25 % len(library)]
    session, z_true = streaming_session(name, rng, early_clock=True)
    online = pf.OnlineFilter(library, "kalman")
    for tj, yj in zip(session.t, session.y, strict=True):
        belief = online.update(tj, yj)
    assert belief.n_outliers <= 2
    assert abs(belief.phase(task=name).value - z_true[-1]) < 0.1
    assert belief.probabilities[name] > 0.5


def test_the_gate_asks_the_heaviest_of_every_task_ties_by_index():
    """``candidates`` (compiled when numba is there) against a plain rank-within-group rule."""
    from phasefilter.inference.robust import candidates

    rng = np.random.default_rng(3)
    for _ in range(300):
        B = int(rng.integers(1, 80))
        group = rng.integers(0, 4, B)
        weight = np.round(rng.normal(0.0, 3.0, B))  # ties
        weight[rng.random(B) < 0.1] = -np.inf
        per = int(rng.integers(1, 10))
        want = []
        for g in np.unique(group):
            members = np.flatnonzero(group == g)
            ranked = sorted(members, key=lambda i: (-weight[i], i))
            want += ranked[:per]
        np.testing.assert_array_equal(candidates(weight, group, per), np.sort(want))
