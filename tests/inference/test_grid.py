import numpy as np
import pytest
from scipy import special

import phasefilter as pf
from phasefilter.testing import references as gaussian
from tests.conftest import random_observations


def loop_reference(model, t, y, grid):
    """Python loop over alphas with the plain reference likelihood."""
    observed = ~np.isnan(y)
    logliks = []
    for alpha in grid.alphas:
        psi = model.basis(alpha * t / model.duration)
        H = gaussian.observation_matrix(psi, observed, model.n_dofs)
        R = np.diag(model.noise_var[np.nonzero(observed)[1]])
        logliks.append(
            gaussian.log_likelihood(y[observed], H @ model.mean, H @ model.cov @ H.T + R)
        )
    logliks = np.array(logliks)
    joint = logliks + grid.log_prior
    return logliks, joint - special.logsumexp(joint)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("n_obs", [3, 6, 15, 40])  # fewer and more components than weights
def test_grid_equals_loop_over_reference(small_model, seed, n_obs):
    rng = np.random.default_rng(seed)
    t, y = random_observations(rng, small_model, n_obs, alpha=1.0, p_missing=0.25)
    post = pf.phase_posterior(small_model, t, y, n_alpha=9)
    grid = pf.alpha_grid(small_model, 9)
    loglik, log_prob = loop_reference(small_model, t, y, grid)
    np.testing.assert_allclose(post.log_likelihood, loglik, atol=1e-8, rtol=0)
    np.testing.assert_allclose(post.log_prob, log_prob, atol=1e-8, rtol=0)
    assert post.prob.sum() == pytest.approx(1.0)
    assert post.map_alpha == grid.alphas[np.argmax(log_prob)]


def test_grid_is_increasing_positive_and_prior_masses_normalised(small_model):
    grid = pf.alpha_grid(small_model, 25, widen=2.0)
    assert (np.diff(grid.alphas) > 0).all() and (grid.alphas > 0).all()
    assert special.logsumexp(grid.log_prior) == pytest.approx(0.0)
    plain = pf.alpha_grid(small_model, 25, widen=1.0)
    np.testing.assert_allclose(plain.log_prior, -np.log(25))
    # the widened grid's masses put most weight near the prior mean
    assert np.argmax(grid.log_prior) in (12,)
    assert pf.alpha_grid(small_model, 1).alphas[0] == small_model.alpha_mean


def test_nothing_observed_gives_the_prior(small_model):
    y = np.full((4, small_model.n_human), np.nan)
    post = pf.phase_posterior(small_model, np.linspace(0, 1, 4), y, n_alpha=11)
    np.testing.assert_allclose(post.log_prob, post.log_prior)
    assert post.log_evidence == pytest.approx(0.0) and post.n_observed == 0


def test_map_within_one_grid_step_of_true_alpha(library):
    """Trials drawn from the model at a known alpha: MAP within one grid step >= 95 %."""
    model = library["plate_handover"]
    grid = pf.alpha_grid(model, 25)
    rng = np.random.default_rng(2024)
    hits, n_trials = 0, 60
    chol = np.linalg.cholesky(model.cov)
    for _ in range(n_trials):
        true_alpha = rng.uniform(grid.alphas[2], grid.alphas[-3])
        w = model.mean + chol @ rng.normal(size=model.mean.shape)
        duration = model.duration / true_alpha
        t = np.sort(rng.uniform(0.0, 0.5 * duration, 20))
        z = true_alpha * t / model.duration
        y = model.basis(z) @ w[: 3 * model.n_basis].reshape(3, model.n_basis).T
        y += rng.normal(size=y.shape) * np.sqrt(model.noise_var[:3])
        post = pf.phase_posterior(model, t, y, grid=grid)
        nearest = int(np.argmin(np.abs(grid.alphas - true_alpha)))
        hits += abs(post.map_index - nearest) <= 1
    print(f"MAP within one grid step: {hits}/{n_trials}")
    assert hits / n_trials >= 0.95, hits / n_trials


def test_validation(small_model):
    with pytest.raises(TypeError, match="model as an InteractionProMP"):
        pf.phase_posterior("model", [0.1], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="n_alpha >= 1"):
        pf.phase_posterior(small_model, [0.1], [[0.0, 0.0]], n_alpha=0)
    with pytest.raises(ValueError, match="widen >= 1"):
        pf.alpha_grid(small_model, 5, widen=0.5)
    with pytest.raises(ValueError, match=r"= \(1, 2\)"):
        pf.phase_posterior(small_model, [0.1], [[0.0, 0.0, 0.0]])


def test_lowrank_loglik_equals_scipy():
    from scipy.stats import multivariate_normal

    from phasefilter._linalg import lowrank_loglik_batched

    rng = np.random.default_rng(8)
    G = rng.normal(size=(4, 30, 6))
    r = rng.uniform(0.01, 0.5, 30)
    res = rng.normal(size=(4, 30))
    got = lowrank_loglik_batched(res, G, r)
    for a in range(4):
        expected = multivariate_normal(np.zeros(30), G[a] @ G[a].T + np.diag(r)).logpdf(res[a])
        assert got[a] == pytest.approx(expected, abs=1e-8)
