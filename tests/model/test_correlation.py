"""Correlated residuals: timing weights, and the correlation time the held-out demos choose."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.model.correlation import (
    COVERAGE_TARGET,
    SCORE_TOLERANCE,
    heldout_noise_time,
    reference_temper_timing,
    temper_timing,
    timing_weight,
    timing_weights,
)


def ar_demo(rng, tau, amp=0.02, rate=50.0):
    """A 3-D reach whose deviation from its shape is an AR(1) of correlation time ``tau``."""
    duration = rng.uniform(1.5, 3.0)
    t = np.arange(0.0, duration, 1.0 / rate)
    z = t / duration
    base = np.stack([0.3 * np.sin(np.pi * z), 0.2 * z**2, 0.1 * np.cos(2 * z)], axis=1)
    base = base * (1 + 0.1 * rng.standard_normal(3))
    rho = np.exp(-1.0 / (rate * tau)) if tau > 0 else 0.0
    e = np.zeros((t.size, 3))
    e[0] = rng.standard_normal(3)
    for j in range(1, t.size):
        e[j] = rho * e[j - 1] + np.sqrt(1 - rho**2) * rng.standard_normal(3)
    human = base + amp * e
    return pf.Demonstration(t, human, np.stack([2 * human[:, 0], human[:, 1] - human[:, 2]], 1))


def test_timing_weights_follow_the_formula_and_adapt_to_the_rate():
    t = np.array([0.3, 0.0, 0.1, 0.1, 0.5])  # out of order, with a repeated time
    observed = np.ones((5, 2), bool)
    observed[4] = False  # nothing seen: no weight, and not a "previous sample"
    w = timing_weights(t, observed, 0.2)
    rho = np.exp(-0.1 / 0.2)
    expected = [(1 - np.exp(-1.0)) / (1 + np.exp(-1.0)), 1.0, (1 - rho) / (1 + rho), 0.0, 0.0]
    np.testing.assert_allclose(w, expected, rtol=1e-12)
    np.testing.assert_array_equal(timing_weights(t, observed, 0.0), [1, 1, 1, 1, 0])
    assert timing_weight(np.inf, np.array([0.5]))[0] == 1.0
    # dt << tau: a second of samples carries ~1 / (2 tau) samples' worth, at any rate
    for rate in (30.0, 100.0, 300.0):
        ts = np.arange(0.0, 10.0, 1.0 / rate)
        per_second = (timing_weights(ts, np.ones((ts.size, 1), bool), 1.0).sum() - 1) / 10.0
        assert per_second == pytest.approx(0.5, rel=0.02)


def tempered_by_hand(m0, P0, H, R, y, w, ns):
    """prior(s) * p(y | s)^w with the weights v integrated out, and v | s, y exact."""
    s, v = slice(0, ns), slice(ns, None)
    inv = np.linalg.inv
    B0 = P0[v, s] @ inv(P0[s, s])  # E[v | s] = m0_v + B0 (s - m0_s) under the prior
    D = H[:, s] + H[:, v] @ B0  # p(y | s) = N(D s + c, S_s)
    c = H[:, v] @ (m0[v] - B0 @ m0[s])
    S_s = H[:, v] @ (P0[v, v] - B0 @ P0[s, v]) @ H[:, v].T + R
    prec = inv(P0[s, s]) + w * D.T @ inv(S_s) @ D
    Ps = inv(prec)
    ms = Ps @ (inv(P0[s, s]) @ m0[s] + w * D.T @ inv(S_s) @ (y - c))
    # the plain posterior's conditional of v given s
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ inv(S)
    m1, P1 = m0 + K @ (y - H @ m0), P0 - K @ S @ K.T
    B1 = P1[v, s] @ inv(P1[s, s])
    mv = m1[v] + B1 @ (ms - m1[s])
    cov = np.block([[Ps, Ps @ B1.T], [B1 @ Ps, P1[v, v] - B1 @ P1[s, v] + B1 @ Ps @ B1.T]])
    return (m1, P1), (np.concatenate([ms, mv]), cov)


def test_tempered_timing_update_is_the_power_likelihood_of_the_timing_marginal():
    rng = np.random.default_rng(3)
    n, m, ns = 7, 3, 2
    prior_mean, prior_cov, updated, expected, weights = [], [], [], [], [1.0, 0.3, 0.02]
    for w in weights:
        A = rng.standard_normal((n, n))
        P0, m0 = A @ A.T / n + 0.1 * np.eye(n), rng.standard_normal(n)
        H, R = rng.standard_normal((m, n)), np.diag(rng.uniform(0.1, 0.5, m))
        plain, tempered = tempered_by_hand(m0, P0, H, R, rng.standard_normal(m), w, ns)
        prior_mean.append(m0)
        prior_cov.append(P0)
        updated.append(plain)
        expected.append(tempered)
    mean = np.array([u[0] for u in updated])
    cov = np.array([u[1] for u in updated])
    temper_timing(np.array(prior_mean), np.array(prior_cov), mean, cov, np.array(weights), ns)
    for b, (m_exp, P_exp) in enumerate(expected):
        np.testing.assert_allclose(mean[b], m_exp, atol=1e-10)
        np.testing.assert_allclose(cov[b], P_exp, atol=1e-10)
    np.testing.assert_allclose(mean[0], updated[0][0], atol=1e-12)  # w = 1: the plain update
    # less timing evidence: the timing marginal is wider than the plain update's
    assert np.all(np.linalg.eigvalsh(cov[2, :ns, :ns] - updated[2][1][:ns, :ns]) > 0)
    # a point hypothesis (zero timing covariance, the grid's limit) is left alone
    P0 = np.array(prior_cov[1])
    P0[:ns, :] = P0[:, :ns] = 0.0
    m1, P1 = mean[1].copy(), P0.copy()
    before = (m1.copy(), P1.copy())
    temper_timing(np.array([prior_mean[1]]), P0[None], m1[None], P1[None], np.array([0.3]), ns)
    np.testing.assert_array_equal(m1, before[0])
    np.testing.assert_array_equal(P1, before[1])


def test_compiled_tempering_equals_the_numpy_reference():
    """Random updates of 40 Gaussians (some with w = 1, some a point timing): same to 1e-12."""
    rng = np.random.default_rng(8)
    B, n = 40, 9
    A = rng.standard_normal((B, n, n))
    prior_cov = A @ A.transpose(0, 2, 1) / n + 0.05 * np.eye(n)
    prior_cov[3, :2, :] = prior_cov[3, :, :2] = 0.0  # a point hypothesis
    prior_mean = rng.standard_normal((B, n))
    H = rng.standard_normal((B, 3, n))
    S = H @ prior_cov @ H.transpose(0, 2, 1) + 0.2 * np.eye(3)
    K = prior_cov @ H.transpose(0, 2, 1) @ np.linalg.inv(S)
    resid = rng.standard_normal((B, 3, 1))
    mean = prior_mean + (K @ resid)[..., 0]
    cov = prior_cov - K @ S @ K.transpose(0, 2, 1)
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    weight = rng.uniform(0.01, 1.0, B)
    weight[::7] = 1.0
    ours, ref = (mean.copy(), cov.copy()), (mean.copy(), cov.copy())
    temper_timing(prior_mean, prior_cov, *ours, weight)
    reference_temper_timing(prior_mean, prior_cov, *ref, weight)
    np.testing.assert_allclose(ours[0], ref[0], atol=1e-12, rtol=0)
    np.testing.assert_allclose(ours[1], ref[1], atol=1e-12, rtol=0)
    np.testing.assert_array_equal(ours[1], ours[1].transpose(0, 2, 1))
    assert np.abs(ours[1] - cov).max() > 1e-3  # it acted
    np.testing.assert_array_equal(ours[1][::7], cov[::7])  # w = 1: untouched
    np.testing.assert_array_equal(ours[1][3], cov[3])


def test_held_out_demos_choose_a_correlation_time_that_makes_their_timing_honest():
    """AR(1) residuals: tau > 0 and held-out coverage >= 0.95; white ones: a smaller tau.

    (White residuals choose 0 when their 30 held-out checks at ``tau = 0`` miss at most one;
    with this seed they miss two, and 0.018 s is the smallest that misses one.)"""
    rng = np.random.default_rng(3)
    correlated = [ar_demo(rng, 0.4) for _ in range(12)]
    model = pf.InteractionProMP.fit(correlated, n_basis=10)
    info = model.info
    assert model.noise_time > 0.0
    assert info["heldout_timing_coverage"] >= COVERAGE_TARGET
    assert info["heldout_timing_rule"] == "coverage"
    assert info["heldout_timing_coverage_independent"] <= 0.7
    # new trials of the same kind, every 2nd sample of the first half: never less honest
    covered = {0.0: [], model.noise_time: []}
    for s in range(20):
        trial = ar_demo(np.random.default_rng(100 + s), 0.4)
        idx = np.arange(0, trial.n_steps // 2, 2)
        truth = model.duration / trial.duration
        for tau in covered:
            post = pf.alpha_posterior(
                replace(model, noise_time=tau), trial.t[idx], trial.human[idx]
            )
            covered[tau].append(abs(post.mean - truth) <= 2 * post.std)
    assert np.mean(covered[model.noise_time]) >= np.mean(covered[0.0])
    rng = np.random.default_rng(3)
    white = pf.InteractionProMP.fit([ar_demo(rng, 0.0) for _ in range(12)], n_basis=10)
    assert white.noise_time < 0.5 * model.noise_time
    assert white.info["heldout_timing_coverage"] >= COVERAGE_TARGET


def test_the_correlation_time_is_the_smallest_whose_held_out_timing_keeps_its_promise():
    """Built held-out estimates: the checks' errors shrink in stds as ``tau`` grows; the
    choice is the first candidate with 95 % inside +-2 stds, or the score rule's when none
    gets there. Most errors are small and 10 % are 3 stds out at ``tau = 0``: the log
    score is best there, the promise needs a 1.5x wider timing."""
    times = np.array([0.0, 0.1, 0.2, 0.4, 0.8])
    rng = np.random.default_rng(4)
    z = 0.5 * rng.standard_normal(60)
    z[:6] = 3.0 * np.sign(rng.standard_normal(6))

    def timing_of(scale):
        def of(m, fraction, candidates):
            i = m * 3 + int(round(4 * fraction)) - 1
            std = 0.01 * scale(candidates)
            return np.full(candidates.size, 0.5) + z[i] * 0.01, std, 0.5

        return of

    tau, score, coverage = heldout_noise_time(20, timing_of(lambda c: 1.0 + 2.0 * c), times)
    assert coverage[0] == pytest.approx(np.mean(np.abs(z) <= 2.0))
    assert tau == 0.4 and coverage[3] >= COVERAGE_TARGET > coverage[2]
    assert np.argmax(score) < 3  # the score alone would have kept it sharper
    # widening never reaches 95 % (a few checks stay out whatever): the score rule decides
    tau, score, coverage = heldout_noise_time(20, timing_of(lambda c: 1.0 + 0.2 * c), times)
    assert coverage.max() < COVERAGE_TARGET
    assert tau == times[np.flatnonzero(score >= score.max() - SCORE_TOLERANCE)[0]]


def test_noise_time_is_validated_kept_in_files_and_never_changes_recognition(library, tmp_path):
    demos = [ar_demo(np.random.default_rng(s), 0.4) for s in range(3)]
    with pytest.raises(ValueError, match="noise_time"):
        pf.InteractionProMP.fit(demos, n_basis=5, noise_time="often")
    with pytest.raises(ValueError, match="noise_time"):
        pf.InteractionProMP.fit(demos, n_basis=5, noise_time=-1.0)
    with pytest.raises(TypeError, match="noise_time"):
        replace(library[library.names[0]], noise_time=None)
    two = pf.InteractionProMP.fit(demos[:2], n_basis=5)  # too few to hold one out
    assert two.noise_time == 0.0
    tempered = pf.TaskLibrary({n: replace(library[n], noise_time=0.5) for n in library.names})
    assert "noise_time=0.5 s" in repr(tempered[library.names[0]])
    path = tempered.save(tmp_path / "lib")
    assert {pf.TaskLibrary.load(path)[n].noise_time for n in library.names} == {0.5}
    trial = pf.sim.synthetic.toy_trial("plate_handover", np.random.default_rng(2))
    idx = np.arange(0, trial.n_steps // 3, 2)
    plain = pf.TaskLibrary({n: replace(library[n], noise_time=0.0) for n in library.names})
    for rule in ("plugin", "marginal"):
        a = plain.recognize(trial.t[idx], trial.human[idx], rule=rule)
        b = tempered.recognize(trial.t[idx], trial.human[idx], rule=rule)
        np.testing.assert_allclose(a.log_probabilities, b.log_probabilities, atol=1e-12)
        # the timing is wider, never narrower, than the independent samples' posterior
        assert b.alpha_posterior().std > a.alpha_posterior().std
