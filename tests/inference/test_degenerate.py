"""Degenerate numerics: near-singular priors, underflowing likelihoods, phases past the end,
dense sampling and long sessions. Every answer stays finite, normalised and PSD."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import estimator_names
from tests.model.test_promp import reference_condition


def _assert_psd(cov, tol=1e-9):
    cov = np.asarray(cov)
    np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2), atol=1e-12)
    assert np.linalg.eigvalsh(cov).min() >= -tol * max(1.0, np.abs(cov).max())


def _assert_normalised(recognition):
    p = np.array(list(recognition.probabilities.values()))
    assert np.isfinite(p).all() and p.sum() == pytest.approx(1.0, abs=1e-9)
    for post in recognition.posteriors:
        assert np.isfinite(post.log_prob).all()
        assert post.prob.sum() == pytest.approx(1.0, abs=1e-9)  # log values ~1e5: ulp 1e-11


def test_near_singular_prior_from_three_demos(toy_data):
    """Three demos give a rank-2 sample covariance of 200 weights: condition number ~1e8."""
    demos = toy_data["plate_handover"][:3]
    model = pf.InteractionProMP.fit(demos, obs_noise=0.005, shrinkage=0.0, jitter=1e-9)
    assert np.linalg.cond(model.cov) > 1e7
    demo = toy_data["plate_handover"][5]
    t, y = demo.t[:60:3], demo.human[:60:3]
    post = model.condition(t, y, 1.0)
    mean, cov, _, _ = reference_condition(model, t, y, 1.0)
    np.testing.assert_allclose(post.mean, mean, atol=1e-6 * np.abs(mean).max())
    _assert_psd(post.cov)
    phase = pf.alpha_posterior(model, t, y)
    assert np.isfinite(phase.log_prob).all() and phase.prob.sum() == pytest.approx(1.0)


def test_observations_far_outside_stay_normalised_and_warn(library, toy_data):
    """The likelihood of every task underflows exp(); log space keeps the posterior sane."""
    demo = toy_data["plate_handover"][0]
    t, y = demo.t[:40:4], demo.human[:40:4]
    for offset in (10.0, 1e3, 1e6):
        with pytest.warns(UserWarning, match="outside every task's"):
            rec = library.recognize(t, y + offset)
        _assert_normalised(rec)
        assert max(p.map_log_likelihood for p in rec.posteriors) < -1e4  # exp() underflows
        assert np.isfinite(rec.predict(np.linspace(0.0, 2.0, 5)).mean).all()


def test_a_person_slower_than_every_demonstration(library, toy_data):
    """Twice as slow: still recognised, alpha found; ten times: a warning at the edge.

    (Three times slower lies at the edge of the default log-spaced grid, ``mu exp(-2.5
    s_w)``; the paper's quantile grid reached that far with nodes 28-89 % apart.)
    """
    demo = toy_data["plate_handover"][0]
    true_alpha = library["plate_handover"].duration / demo.duration
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        slow = library.recognize(2.0 * demo.t[::3], demo.human[::3])
    assert slow.task == "plate_handover"
    assert slow.map_alpha["plate_handover"] == pytest.approx(true_alpha / 2.0, rel=0.05)
    with pytest.warns(UserWarning, match="slower than the grid covers"):
        slower = library.recognize(10.0 * demo.t[::3], demo.human[::3])
    _assert_normalised(slower)
    assert np.isfinite(slower.predict(np.linspace(0.0, 10.0 * demo.duration, 7)).mean).all()


def test_phases_far_beyond_the_end(library, toy_data):
    """Observations at t = 1e6 s (phase 1e6): the final-pose bases, finite and PSD."""
    model = library["plate_handover"]
    end = toy_data["plate_handover"][0].human[-1]
    post = model.condition([1e3, 1e6], [end, end], 1.0)
    mean, cov, _, _ = reference_condition(model, np.array([1e3, 1e6]), np.array([end, end]), 1.0)
    np.testing.assert_allclose(post.mean, mean, atol=1e-9)
    _assert_psd(post.cov)
    pred = model.predict([1e6], post)
    np.testing.assert_allclose(pred.human.mean[0], end, atol=0.02)


@pytest.mark.slow
def test_dense_sampling_stays_in_weight_space(library, toy_data):
    """20 000 samples (60 000 values, 300 weights): no (m, m) matrix, same answer as 2 000.

    With independent samples (``noise_time=0``): the tempered timing of the default takes
    the samples one by one (a recursive pass, no matrix either), and the dense stream then
    pins each alpha's weights harder than the sparse one, so its averaged prediction is not
    the sparse one's to 0.01; it is checked on the 2 000 samples below.
    """
    demo = toy_data["plate_handover"][0]
    t = np.linspace(0.0, demo.t[-1], 20_000)
    y = np.stack([np.interp(t, demo.t, demo.human[:, d]) for d in range(3)], axis=1)
    tempered = library.recognize(t[::10], y[::10])
    _assert_normalised(tempered)
    assert tempered.task == "plate_handover"
    _assert_psd(tempered.weight_posterior().cov)
    library = pf.TaskLibrary({n: replace(library[n], noise_time=0.0) for n in library.names})
    dense = library.recognize(t, y)
    sparse = library.recognize(t[::10], y[::10])
    _assert_normalised(dense)
    assert dense.task == sparse.task == "plate_handover"
    posterior = dense.weight_posterior()
    _assert_psd(posterior.cov)
    np.testing.assert_allclose(
        dense.predict(demo.t[::20]).robot.mean, sparse.predict(demo.t[::20]).robot.mean, atol=0.01
    )


@pytest.mark.slow
@pytest.mark.parametrize("method", estimator_names())
def test_a_long_session_at_rest_after_the_end(small_library, method):
    """5 000 samples, most of them of a person holding the final pose long after the end.

    The tasks differ only in their level, by 3.3 prior stds: the first samples decide, and
    the rest add nothing. This library's held-out recognition tempers its task evidence
    (``task_time`` 0.1 s: held-out people of one task often looked like the other, sure of
    it), so the right task leads at about 0.7 rather than 1.00.
    """
    rng = np.random.default_rng(3)
    model = small_library["a"]
    t = np.arange(5000) * 0.01  # 50 s, the movement lasts about 1.2 s
    y = model.predict(np.minimum(t, model.duration)).human.mean
    y = y + rng.normal(scale=0.05, size=y.shape)
    result = pf.filter_session(small_library, pf.Session(t, y), method)
    prob = np.exp(result.log_probabilities)
    assert np.isfinite(prob).all()
    np.testing.assert_allclose(prob.sum(axis=1), 1.0, atol=1e-12)
    assert small_library["a"].info["task_time"] > 0.0
    assert prob[-1].argmax() == 0 and prob[-1, 0] > 0.6
    assert np.isfinite(result.phase_mean).all() and (result.phase_std >= 0).all()
    _assert_psd(result.filtered_cov[-1])


@pytest.fixture(scope="module")
def small_library(small_model):
    """Two tasks of the small model's size (P = 2, N = 5), the second shifted by one unit."""
    rng = np.random.default_rng(8)
    demos = {"a": [], "b": []}
    for _ in range(6):
        duration = rng.uniform(0.8, 1.6)
        t = np.linspace(0.0, duration, 40)
        z = t / duration
        coef = rng.normal(scale=0.3, size=(4, 3))
        for shift, name in ((0.0, "a"), (1.0, "b")):
            dofs = np.stack([shift + c[0] + c[1] * z + np.sin(3 * z) for c in coef], axis=1)
            demos[name].append(pf.Demonstration(t, dofs[:, :2], dofs[:, 2:]))
    return pf.TaskLibrary.fit(demos, n_basis=5, obs_noise=0.05)


def test_filter_session_drops_covariances_that_would_not_fit(small_library, monkeypatch):
    """Above the storage limit the per-step covariances are not kept, with a warning."""
    import phasefilter.inference.run as run

    session = pf.Session(np.arange(50) * 0.02, np.zeros((50, 2)))
    kept = pf.filter_session(small_library, session, "kalman")
    monkeypatch.setattr(run, "MAX_COV_BYTES", 1000)
    with pytest.warns(UserWarning, match="keeps no per-step covariances"):
        light = pf.filter_session(small_library, session, "kalman")
    assert light.filtered_cov is None and light.predicted_cov is None
    np.testing.assert_array_equal(light.filtered_mean, kept.filtered_mean)
    np.testing.assert_array_equal(light.log_probabilities, kept.log_probabilities)
    forced = pf.filter_session(small_library, session, "kalman", keep_cov=True)
    np.testing.assert_array_equal(forced.filtered_cov, kept.filtered_cov)
