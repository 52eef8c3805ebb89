import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

import phasefilter as pf
from phasefilter._core.linalg import design_matrix
from phasefilter.testing import references as gaussian
from tests.conftest import random_observations


def reference_condition(model, t, y, alpha):
    """Plain batch conditioning with an explicit H over all DoFs."""
    observed = ~np.isnan(y)
    psi = model.basis(alpha * t / model.duration)
    H = gaussian.observation_matrix(psi, observed, model.n_dofs)
    R = np.diag(model.noise_var[np.nonzero(observed)[1]])
    mean, cov = gaussian.condition(model.mean, model.cov, H, y[observed], R)
    return mean, cov, H, R


@pytest.mark.parametrize("seed", range(5))
def test_condition_equals_plain_reference_with_masks(small_model, seed):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.7, 1.4)
    t, y = random_observations(rng, small_model, n_obs=7, alpha=alpha)
    post = small_model.condition(t, y, alpha)
    mean, cov, _, _ = reference_condition(small_model, t, y, alpha)
    np.testing.assert_allclose(post.mean, mean, atol=1e-8, rtol=0)
    np.testing.assert_allclose(post.cov, cov, atol=1e-8, rtol=0)
    assert post.alpha == alpha
    assert post.n_observed == int((~np.isnan(y)).sum())


def test_dense_observations_condition_in_weight_space(small_model):
    """More observed values than weights (m = 160 > n = 20): the weight-space form."""
    from phasefilter._core.linalg import kalman_update

    rng = np.random.default_rng(21)
    t, y = random_observations(rng, small_model, n_obs=80, alpha=1.1)
    post = small_model.condition(t, y, 1.1)
    mean, cov, H, R = reference_condition(small_model, t, y, 1.1)
    assert H.shape[0] > small_model.mean.shape[0]
    np.testing.assert_allclose(post.mean, mean, atol=1e-8, rtol=0)
    np.testing.assert_allclose(post.cov, cov, atol=1e-10, rtol=0)
    obs = y[~np.isnan(y)]
    _, _, loglik = kalman_update(small_model.mean, small_model.cov, H, obs, np.diag(R))
    expected = multivariate_normal(H @ small_model.mean, H @ small_model.cov @ H.T + R).logpdf(obs)
    assert loglik == pytest.approx(expected, abs=1e-7)


def test_design_matrix_equals_reference_rows(small_model):
    rng = np.random.default_rng(3)
    psi = rng.random((6, small_model.n_basis))
    observed = rng.random((6, small_model.n_human)) < 0.6
    H_ref = gaussian.observation_matrix(psi, observed, small_model.n_dofs)
    n_h = small_model.n_human * small_model.n_basis
    np.testing.assert_array_equal(design_matrix(psi, observed), H_ref[:, :n_h])
    assert not H_ref[:, n_h:].any()


def test_reference_loglik_equals_scipy(small_model):
    rng = np.random.default_rng(11)
    t, y = random_observations(rng, small_model, 6, alpha=1.0)
    _, _, H, R = reference_condition(small_model, t, y, 1.0)
    obs = y[~np.isnan(y)]
    cov = H @ small_model.cov @ H.T + R
    expected = multivariate_normal(H @ small_model.mean, cov).logpdf(obs)
    assert gaussian.log_likelihood(obs, H @ small_model.mean, cov) == pytest.approx(
        expected, abs=1e-8
    )


def test_no_observation_returns_prior(small_model):
    y = np.full((3, small_model.n_human), np.nan)
    post = small_model.condition(np.array([0.1, 0.2, 0.3]), y, 1.0)
    np.testing.assert_array_equal(post.mean, small_model.mean)
    np.testing.assert_array_equal(post.cov, small_model.cov)
    empty = small_model.condition(np.zeros(0), np.zeros((0, small_model.n_human)), 1.0)
    np.testing.assert_array_equal(empty.mean, small_model.mean)


def test_zero_noise_reproduces_observed_point(small_model):
    tiny = pf.InteractionProMP(
        small_model.basis,
        small_model.mean,
        small_model.cov,
        np.full(small_model.n_dofs, 1e-12),
        small_model.n_human,
        small_model.n_robot,
        small_model.duration,
        small_model.alpha_mean,
        small_model.alpha_std,
    )
    t, y = np.array([0.3 * tiny.duration]), np.array([[0.7, -0.4]])
    post = tiny.condition(t, y, alpha=1.0)
    pred = tiny.predict(t, post)
    np.testing.assert_allclose(pred.human.mean[0], y[0], atol=1e-6)
    assert (pred.human.var[0] < 1e-8).all()


def test_order_of_observations_does_not_matter(small_model):
    rng = np.random.default_rng(5)
    t, y = random_observations(rng, small_model, 8, alpha=1.1)
    perm = rng.permutation(8)
    a = small_model.condition(t, y, 1.1)
    b = small_model.condition(t[perm], y[perm], 1.1)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-10)
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-10)


@pytest.mark.parametrize("n_obs", [0, 3, 40])  # none, fewer and more values than weights
def test_the_human_posterior_is_the_human_block_of_conditioning(small_model, n_obs):
    rng = np.random.default_rng(4)
    t, y = random_observations(rng, small_model, n_obs, alpha=1.2, p_missing=0.3)
    full = small_model.condition(t, y, 1.2)
    mean, cov = small_model.human_posterior(t, y, 1.2)
    n_h = small_model.n_human * small_model.n_basis
    np.testing.assert_allclose(mean, full.mean[:n_h], atol=1e-10)
    np.testing.assert_allclose(cov, full.cov[:n_h, :n_h], atol=1e-10)


def test_sequential_conditioning_equals_batch(small_model):
    rng = np.random.default_rng(9)
    t, y = random_observations(rng, small_model, 6, alpha=0.9)
    post = None
    for j in range(6):
        post = small_model.condition(t[j : j + 1], y[j : j + 1], 0.9, prior=post)
    batch = small_model.condition(t, y, 0.9)
    np.testing.assert_allclose(post.mean, batch.mean, atol=1e-9)
    np.testing.assert_allclose(post.cov, batch.cov, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_obs=st.integers(1, 8),
    alpha=st.floats(0.5, 2.0),
    p_missing=st.floats(0.0, 0.9),
)
def test_posterior_psd_and_variances_shrink(small_model, seed, n_obs, alpha, p_missing):
    rng = np.random.default_rng(seed)
    t, y = random_observations(rng, small_model, n_obs, alpha, p_missing)
    post = small_model.condition(t, y, alpha)
    np.testing.assert_array_equal(post.cov, post.cov.T)
    assert np.linalg.eigvalsh(post.cov).min() > -1e-10
    assert (np.diag(post.cov) <= np.diag(small_model.cov) + 1e-12).all()
    tq = np.linspace(0, small_model.duration / alpha, 9)
    assert (
        small_model.predict(tq, post).var <= small_model.predict(tq, alpha=alpha).var + 1e-12
    ).all()


def test_predict_matches_dense_projection(small_model):
    rng = np.random.default_rng(2)
    t, y = random_observations(rng, small_model, 5, alpha=1.2)
    post = small_model.condition(t, y, 1.2)
    tq = np.linspace(0.0, 1.0, 13)
    pred = small_model.predict(tq, post, full_cov=True, include_noise=True)
    psi = small_model.basis(1.2 * tq / small_model.duration)
    D = small_model.n_dofs
    for k in (0, 6, 12):
        Phi = np.kron(np.eye(D), psi[k][None, :])  # (D, D N)
        cov = Phi @ post.cov @ Phi.T + np.diag(small_model.noise_var)
        np.testing.assert_allclose(pred.mean[k], Phi @ post.mean, atol=1e-12)
        np.testing.assert_allclose(pred.cov[k], cov, atol=1e-12)
        np.testing.assert_allclose(pred.var[k], np.diag(cov), atol=1e-12)
    assert pred.human.mean.shape == (13, 2) and pred.robot.mean.shape == (13, 2)
    np.testing.assert_array_equal(pred.robot.mean, pred.mean[:, 2:])


def test_fit_recovers_duration_alpha_prior_and_mean():
    rng = np.random.default_rng(0)
    durations = rng.uniform(1.0, 2.0, 30)
    demos = []
    for duration in durations:
        t = np.linspace(0.0, duration, 60)
        z = t / duration
        demos.append(
            pf.Demonstration(t, np.stack([np.sin(np.pi * z), z**2], axis=1), np.cos(z)[:, None])
        )
    model = pf.InteractionProMP.fit(demos, n_basis=12)
    assert model.duration == pytest.approx(durations.mean())
    alphas = durations.mean() / durations
    assert model.alpha_mean == pytest.approx(alphas.mean())
    assert model.alpha_std == pytest.approx(alphas.std(ddof=1))
    pred = model.predict(np.linspace(0, model.duration, 50), alpha=1.0)
    z = np.linspace(0, 1, 50)
    np.testing.assert_allclose(pred.mean[:, 0], np.sin(np.pi * z), atol=5e-3)
    np.testing.assert_allclose(pred.mean[:, 2], np.cos(z), atol=5e-3)
    assert np.linalg.eigvalsh(model.cov).min() > 0  # regularised: full rank with M << D


def test_save_load_round_trip_bit_for_bit(small_model, tmp_path):
    path = small_model.save(tmp_path / "model")
    assert path.suffix == ".npz"
    loaded = pf.InteractionProMP.load(path)
    tq = np.linspace(0.0, 2.0, 17)
    t, y = np.array([0.2, 0.5]), np.array([[0.1, np.nan], [0.3, 0.2]])
    a = small_model.predict(tq, small_model.condition(t, y, 1.1))
    b = loaded.predict(tq, loaded.condition(t, y, 1.1))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.var, b.var)
    assert loaded.info == small_model.info


def test_load_rejects_truncated_wrong_version_and_wrong_kind(small_model, tmp_path):
    path = small_model.save(tmp_path / "model.npz")
    data = path.read_bytes()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated"):
        pf.InteractionProMP.load(bad)
    from phasefilter._core import archive

    arrays, meta = small_model.to_arrays()
    archive.save_archive(tmp_path / "v99.npz", "InteractionProMP", 99, arrays, {"model": meta})
    with pytest.raises(ValueError, match="version 99"):
        pf.InteractionProMP.load(tmp_path / "v99.npz")
    archive.save_archive(tmp_path / "other.npz", "TaskLibrary", 1, arrays)
    with pytest.raises(ValueError, match="Expected a file of kind .InteractionProMP."):
        pf.InteractionProMP.load(tmp_path / "other.npz")
    np.savez(tmp_path / "plain.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="no phasefilter header"):
        pf.InteractionProMP.load(tmp_path / "plain.npz")
    with pytest.raises(FileNotFoundError):
        pf.InteractionProMP.load(tmp_path / "missing.npz")


def test_save_is_atomic_and_leaves_no_temporary(small_model, tmp_path):
    small_model.save(tmp_path / "m.npz")
    small_model.save(tmp_path / "m.npz")  # overwrite in place
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (
            lambda m: m.condition([0.1], [[0.1, 0.2, 0.3]]),
            r"y_obs with shape \(n_obs, n_human\) = \(1, 2\)",
        ),
        (lambda m: m.condition([0.1, 0.2], [[0.1, 0.2]]), r"= \(2, 2\), got \(1, 2\)"),
        (lambda m: m.condition([0.1], [[np.inf, 0.2]]), "without infinite values"),
        (lambda m: m.condition([np.nan], [[0.1, 0.2]]), "t_obs with finite values"),
        (lambda m: m.condition([0.1], [[0.1, 0.2]], alpha=-1.0), "alpha > 0"),
        (lambda m: m.condition([0.1], [[0.1, 0.2]], alpha=0.0), "alpha > 0"),
        (lambda m: m.predict([[0.1]]), "t with 1 dimension"),
        (lambda m: m.predict([0.1], posterior="prior"), "posterior as a WeightPosterior"),
    ],
)
def test_invalid_inputs(small_model, call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call(small_model)


def test_fit_validation(small_model):
    demo = pf.Demonstration(np.arange(5.0), np.zeros((5, 2)), np.zeros((5, 1)))
    other = pf.Demonstration(np.arange(5.0), np.zeros((5, 3)), np.zeros((5, 1)))
    with pytest.raises(ValueError, match="at least 2 demonstrations"):
        pf.InteractionProMP.fit([demo])
    with pytest.raises(ValueError, match=r"\(n_human, n_robot\) = \(2, 1\)"):
        pf.InteractionProMP.fit([demo, other])
    with pytest.raises(ValueError, match="n_basis >= 2"):
        pf.InteractionProMP.fit([demo, demo], n_basis=1)
    with pytest.raises(TypeError, match=r"demos\[1\] to be a Demonstration"):
        pf.InteractionProMP.fit([demo, np.zeros(3)])
    with pytest.raises(ValueError, match="shrinkage <= 1"):
        pf.InteractionProMP.fit([demo, demo], shrinkage=2.0)
    with pytest.raises(ValueError, match="obs_noise finite and >= 0"):
        pf.InteractionProMP.fit([demo, demo], obs_noise=-0.1)


def test_mixture_moments():
    t = np.arange(3.0)
    a = pf.TrajectoryDistribution(t, np.zeros((3, 1)), np.ones((3, 1)), 1)
    b = pf.TrajectoryDistribution(t, np.full((3, 1), 2.0), np.ones((3, 1)), 1)
    mix = pf.TrajectoryDistribution.mixture([a, b], [1.0, 1.0])
    np.testing.assert_allclose(mix.mean, 1.0)
    np.testing.assert_allclose(mix.var, 2.0)  # 1 + variance of the means
    with pytest.raises(ValueError, match="weights"):
        pf.TrajectoryDistribution.mixture([a, b], [1.0])


def test_saved_files_get_the_usual_permissions(small_model, tmp_path):
    """Atomic writes go through a private temporary file; the result is not private."""
    import os
    import stat

    mask = os.umask(0o022)
    try:
        written = small_model.save(tmp_path / "model")
    finally:
        os.umask(mask)
    assert stat.S_IMODE(written.stat().st_mode) == 0o644
