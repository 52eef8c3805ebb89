"""Every registered estimator keeps the protocol, and every result reads the same way.

Parametrised over the registry (:func:`phasefilter.inference.estimator_names`), so a new
estimator is checked here the moment it is registered.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import (
    DEFAULT_METHOD,
    Estimator,
    EstimatorState,
    TaskPosterior,
    estimator_names,
    make_estimator,
)
from phasefilter.model.phase_map import PhaseMap
from phasefilter.model.posterior import WeightPosterior


def _stream(toy_data, n=24, step=3):
    demo = toy_data["screw_handover"][2]
    rng = np.random.default_rng(3)
    idx = np.arange(0, n * step, step)
    y = demo.human[idx] + rng.normal(0.0, 0.005, (idx.size, demo.n_human))
    y[5, 1] = np.nan  # one occluded component
    y[9] = np.nan  # one dropped frame
    return demo.t[idx], y


def _arrays(state):
    return {
        f.name: np.array(getattr(state, f.name), copy=True)
        for f in dataclasses.fields(state)
        if isinstance(getattr(state, f.name), np.ndarray)
    }


def test_the_registry_is_not_empty_and_holds_the_default():
    assert DEFAULT_METHOD in estimator_names()
    assert len(set(estimator_names())) == len(estimator_names())


@pytest.mark.parametrize("method", estimator_names())
def test_estimator_keeps_the_protocol(library, toy_data, method):
    models = tuple(library[n] for n in library.names)
    est = make_estimator(method, models)
    assert isinstance(est, Estimator) and est.name == method
    signature = inspect.signature(type(est))
    assert set(est.option_names) <= set(signature.parameters)
    K, n_h = len(models), models[0].n_human_weights
    state = est.init()
    assert isinstance(state, EstimatorState) and state.t == 0.0 and state.n_observed == 0
    evidence0 = est.log_evidence(state)
    np.testing.assert_allclose(evidence0, 0.0, atol=1e-12)  # nothing seen: log p = 0
    t, y = _stream(toy_data)
    for tj, yj in zip(t, y, strict=True):
        before = _arrays(state)
        new = est.update(state, float(tj), yj)
        for name, value in _arrays(state).items():  # the input state is never modified
            np.testing.assert_array_equal(value, before[name], err_msg=name)
        assert new.t == pytest.approx(tj)
        state = new
    assert state.n_observed == int(np.sum(~np.isnan(y)))
    assert est.log_evidence(state).shape == (K,) and est.task_scores(state).shape == (K,)
    assert np.isfinite(est.log_evidence(state)).all()
    mean, cov = est.moments(state)
    n_state = len(est.state_names) + n_h
    assert mean.shape == (K, n_state) and cov.shape == (K, n_state, n_state)
    t_query = np.linspace(0.0, 3.0, 9)
    for k in range(K):
        assert isinstance(est.phase_map(state, k), PhaseMap)
        for average in (True, False):
            post = est.weight_posterior(state, k, average)
            assert isinstance(post, WeightPosterior)
            robot = models[k].predict(t_query, post, min_weight=0.0).robot.mean
            np.testing.assert_allclose(est.robot_mean(state, k, t_query, average), robot, atol=1e-9)
            # without components: the same overall moments, formed from one full covariance
            moments = est.weight_posterior(state, k, average, components=False)
            assert moments.component_means is None
            np.testing.assert_allclose(moments.mean, post.mean, rtol=0, atol=1e-12)
            scale = np.abs(post.cov).max()
            np.testing.assert_allclose(moments.cov, post.cov, rtol=0, atol=1e-10 * scale)
    # time passes without a sample: the evidence does not move; an all-NaN sample neither
    later = est.propagate(state, float(t[-1]) + 0.1)
    np.testing.assert_array_equal(est.log_evidence(later), est.log_evidence(state))
    blind = est.update(state, float(t[-1]) + 0.1, np.full(library.n_human, np.nan))
    np.testing.assert_array_equal(est.log_evidence(blind), est.log_evidence(state))
    # the old name of the time update warns and gives the same state
    with pytest.warns(DeprecationWarning, match="propagate"):
        old = est.predict(state, float(t[-1]) + 0.1)
    np.testing.assert_array_equal(est.log_evidence(old), est.log_evidence(later))
    np.testing.assert_array_equal(est.moments(old)[0], est.moments(later)[0])


def _check_posterior(post, library, t_query):
    assert isinstance(post, TaskPosterior)
    assert sum(post.probabilities.values()) == pytest.approx(1.0, abs=1e-12)
    assert post.task in library.names and set(post.alpha) == set(library.names)
    for name in library.names:
        alpha = post.alpha[name]
        assert isinstance(alpha, pf.Estimate) and alpha.std >= 0.0
        z = post.phase(task=name)  # at the latest sample
        assert isinstance(z.value, float) and 0.0 <= z.value <= 1.0 and z.std >= 0.0
        zs = post.phase(t_query, name)
        assert zs.value.shape == t_query.shape and zs.std.shape == t_query.shape
    dist = post.predict(t_query)
    default = post.predict(t_query, average=True)
    np.testing.assert_array_equal(dist.mean, default.mean)  # average=True is the default
    assert dist.mean.shape == (t_query.size, library[post.task].n_dofs)
    final = post.final_pose(full_cov=True)
    assert final.mean.shape == (1, library[post.task].n_dofs)
    # from the moments alone: what the full weight posterior gives
    model = library[post.task]
    full = model.final_pose(post.weight_posterior(), full_cov=True)
    np.testing.assert_allclose(final.mean, full.mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(final.cov, full.cov, rtol=0, atol=1e-10 * np.abs(full.cov).max())
    with pytest.raises(ValueError, match="Unknown task"):
        post.predict(t_query, "nope")


@pytest.mark.parametrize("method", estimator_names())
def test_belief_and_filter_result_read_as_one_posterior(library, toy_data, method):
    t, y = _stream(toy_data)
    online = pf.OnlineFilter(library, method)
    for tj, yj in zip(t, y, strict=True):
        belief = online.update(tj, yj)
    result = pf.filter_session(library, pf.Session(t, y), method)
    t_query = np.linspace(0.0, 3.0, 7)
    for post in (belief, result):
        _check_posterior(post, library, t_query)
    assert result.task == belief.task and result.probabilities == belief.probabilities
    assert result.phase() == belief.phase() and result.alpha == belief.alpha
    np.testing.assert_array_equal(result.predict(t_query).mean, belief.predict(t_query).mean)
    np.testing.assert_array_equal(online.predict(t_query).mean, belief.predict(t_query).mean)


def test_recognition_reads_as_the_grid_belief(library, toy_data):
    """Batch recognition and the recursive grid: the same posterior through one interface."""
    t, y = _stream(toy_data)
    rec = library.recognize(t, y)
    online = pf.OnlineFilter(library, "grid", onset_step=0.0)  # the batch's clock
    for tj, yj in zip(t, y, strict=True):
        belief = online.update(tj, yj)
    t_query = np.linspace(0.0, 3.0, 7)
    _check_posterior(rec, library, t_query)
    assert rec.task == belief.task and rec.n_samples == belief.n_samples == t.size
    for name in library.names:
        assert rec.phase(task=name).value == pytest.approx(belief.phase(task=name).value, 1e-9)
        assert rec.alpha[name].std == pytest.approx(belief.alpha[name].std, rel=1e-9)
    for average in (True, False):
        np.testing.assert_allclose(
            rec.predict(t_query, average=average).mean,
            belief.predict(t_query, average=average).mean,
            atol=1e-8,
        )


def test_a_belief_copy_keeps_its_timing_and_refuses_weights_clearly(library, toy_data):
    t, y = _stream(toy_data)
    online = pf.OnlineFilter(library)
    for tj, yj in zip(t, y, strict=True):
        belief = online.update(tj, yj)
    clone = copy.deepcopy(belief)
    assert clone.phase() == belief.phase()
    with pytest.raises(ValueError, match="copied or unpickled"):
        clone.predict([0.0, 1.0])


def test_one_default_everywhere():
    """The method and the timing average have one default, read from one place."""
    from phasefilter.inference.task_posterior import DEFAULT_AVERAGE, TaskPosterior

    assert inspect.signature(pf.OnlineFilter).parameters["method"].default == DEFAULT_METHOD
    assert inspect.signature(pf.filter_session).parameters["method"].default == DEFAULT_METHOD
    for func in (TaskPosterior.predict, TaskPosterior.weight_posterior, TaskPosterior.final_pose):
        assert inspect.signature(func).parameters["average"].default == DEFAULT_AVERAGE
    for cls in (pf.Belief, pf.Recognition, pf.FilterResult, pf.SmoothResult):
        assert issubclass(cls, TaskPosterior)
        for name in ("predict", "weight_posterior", "final_pose"):
            assert getattr(cls, name) is getattr(TaskPosterior, name), (cls, name)


def test_an_estimator_without_the_components_argument_still_gives_a_final_pose(library, toy_data):
    """A user's estimator written before ``weight_posterior`` took ``components`` keeps
    working: the belief asks it for the full posterior."""
    from phasefilter.inference import GridBank
    from phasefilter.inference.belief import Belief

    class Older(GridBank):
        def weight_posterior(self, state, k, average=True):
            assert isinstance(average, bool)
            return GridBank.weight_posterior(self, state, k, average)

    models = tuple(library[n] for n in library.names)
    t, y = _stream(toy_data)
    beliefs = []
    for est in (Older(models), GridBank(models)):
        state = est.init()
        for tj, yj in zip(t, y, strict=True):
            state = est.update(state, tj, yj)
        beliefs.append(Belief.from_state(est, state, library.names, np.zeros(len(models)), 9))
    old, new = (b.final_pose(full_cov=True) for b in beliefs)
    np.testing.assert_allclose(old.mean, new.mean, atol=1e-10)
    np.testing.assert_allclose(old.cov, new.cov, atol=1e-10 * np.abs(new.cov).max())
