"""Property tests (hypothesis) over random models, masks and irregular times."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import phasefilter as pf
from phasefilter.testing import references as gaussian
from phasefilter.testing.strategies import demonstration_sets, observation_sets, spd_matrices

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _library(sets):
    return pf.TaskLibrary(
        {
            f"task{k}": pf.InteractionProMP.fit(d, n_basis=6, obs_noise=0.05)
            for k, d in enumerate(sets)
        }
    )


three_tasks = st.tuples(
    demonstration_sets(shape_seed=1),
    demonstration_sets(shape_seed=2),
    demonstration_sets(shape_seed=3),
)


@SETTINGS
@given(spd_matrices(6), st.integers(1, 5), st.integers(0, 2**32 - 1))
def test_posterior_is_psd_and_not_larger_than_the_prior(cov, m, seed):
    rng = np.random.default_rng(seed)
    H = rng.normal(size=(m, 6))
    R = np.diag(rng.uniform(0.01, 1.0, m))
    _, post = gaussian.condition(np.zeros(6), cov, H, rng.normal(size=m), R)
    assert np.linalg.eigvalsh(post).min() > -1e-9
    assert np.linalg.eigvalsh(cov - post).min() > -1e-9


@SETTINGS
@given(three_tasks, observation_sets(2))
def test_task_probabilities_sum_to_one_and_permute_with_the_labels(sets, obs):
    library = _library(sets)
    t, y = obs
    rec = library.recognize(t, y)
    p = np.exp(rec.log_probabilities)
    assert abs(p.sum() - 1.0) < 1e-9
    names = library.names
    permuted = pf.TaskLibrary({n: library[n] for n in reversed(names)})
    q = permuted.recognize(t, y).probabilities
    np.testing.assert_allclose([q[n] for n in names], p, atol=1e-9)


@SETTINGS
@given(three_tasks, observation_sets(2), st.integers(0, 2**32 - 1))
def test_batch_recognition_ignores_observation_order(sets, obs, seed):
    library = _library(sets)
    t, y = obs
    order = np.random.default_rng(seed).permutation(t.size)
    a = library.recognize(t, y)
    b = library.recognize(t[order], y[order])
    np.testing.assert_allclose(a.log_probabilities, b.log_probabilities, atol=1e-8)
    np.testing.assert_allclose(
        a.alpha_posterior().log_prob, b.alpha_posterior().log_prob, atol=1e-8
    )


@SETTINGS
@given(three_tasks, observation_sets(2))
def test_recursive_grid_filter_equals_batch_recognition(sets, obs):
    library = _library(sets)
    t, y = obs
    # random data; the batch has no gate and starts its clock at the onset
    online = pf.OnlineFilter(library, "grid", gate=0.0, onset_step=0.0)
    for tj, yj in zip(t, y, strict=True):
        belief = online.update(tj, yj)
    batch = library.recognize(t, y)
    np.testing.assert_allclose(
        [belief.probabilities[n] for n in library.names],
        np.exp(batch.log_probabilities),
        atol=1e-8,
    )
    for k, name in enumerate(library.names):
        np.testing.assert_allclose(
            online.alpha_posteriors()[k].log_prob,
            batch.alpha_posterior(name).log_prob,
            atol=1e-7,
        )


@SETTINGS
@given(three_tasks)
def test_no_observation_gives_the_prior(sets):
    library = _library(sets)
    rec = library.recognize(np.zeros(0), np.zeros((0, 2)))
    np.testing.assert_allclose(np.exp(rec.log_probabilities), 1 / 3, atol=1e-12)
    occluded = library.recognize([0.3, 0.6], np.full((2, 2), np.nan))
    np.testing.assert_allclose(np.exp(occluded.log_probabilities), 1 / 3, atol=1e-12)
    model = library["task0"]
    post = model.condition([0.3], [[np.nan, np.nan]])
    np.testing.assert_allclose(post.mean, model.mean)
    np.testing.assert_allclose(post.cov, model.cov)
