from dataclasses import replace

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

import phasefilter as pf
from phasefilter.inference import KalmanBank, KalmanBankState, estimator_names
from phasefilter.inference.kalman.bank import observation_model, process_noise, transition
from phasefilter.model.correlation import temper_timing, timing_weight
from phasefilter.sim.human import random_time_warp
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import delay_onset, toy_trial


def test_known_phase_equals_exact_conditioning(library):
    """Zero phase uncertainty: the EKF is a linear KF and equals batch conditioning."""
    rng = np.random.default_rng(1)
    trial = toy_trial("screw_handover", rng)
    idx = np.sort(rng.choice(trial.n_steps, 20, replace=False))
    t, y = trial.t[idx], trial.human[idx] + rng.normal(0, MOCAP_NOISE, (20, 3))
    y[rng.random(y.shape) < 0.3] = np.nan
    # the trial's speed is not alpha_mean: with the phase held known, the gate (on by default)
    # would rightly keep some samples out; the linear-Gaussian identity holds without it
    online = pf.OnlineFilter(
        library, "kalman", onset_std=0.0, rate_std=0.0, rate_noise=0.0, gate=0.0
    )
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    for name in library.names:
        model = library[name]
        exact = model.condition(t, y, model.alpha_mean)
        ours = online.weight_posterior(name)
        np.testing.assert_allclose(ours.mean, exact.mean, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.cov, exact.cov, atol=1e-9, rtol=0)
        batch = pf.alpha_posterior(model, t, y, n_alpha=1)
        k = library.index(name)
        assert online.state.loglik[k] == pytest.approx(batch.log_likelihood[0], abs=1e-8)
        tq = np.linspace(0, trial.duration, 30)
        np.testing.assert_allclose(
            online.predict(tq, name).mean, model.predict(tq, exact).mean, atol=1e-9
        )
        np.testing.assert_allclose(
            online.predict(tq, name).var, model.predict(tq, exact).var, atol=1e-9
        )


def test_jacobian_matches_numerical_derivative(library):
    bank = KalmanBank(tuple(library[n] for n in library.names))
    state = bank.init()
    rng = np.random.default_rng(2)
    mean = state.mean.copy()
    mean[:, 0] = [0.2, 0.45, 0.77]
    mean[:, 2:] += rng.normal(0, 0.05, mean[:, 2:].shape)
    observed = np.array([True, False, True])
    h, H = observation_model(bank.basis, mean, observed)
    eps = 1e-6
    numeric = np.zeros_like(H)
    for i in range(mean.shape[1]):
        up, down = mean.copy(), mean.copy()
        up[:, i] += eps
        down[:, i] -= eps
        numeric[:, :, i] = (
            observation_model(bank.basis, up, observed)[0]
            - observation_model(bank.basis, down, observed)[0]
        ) / (2 * eps)
    np.testing.assert_allclose(H, numeric, atol=1e-6)


class LogRateEKF(ExtendedKalmanFilter):
    """filterpy's EKF with our non-linear transition: only the ``predict_x`` hook changes."""

    dt = 0.0

    def predict_x(self, u=0):
        self.x = transition(self.x.T, self.dt)[0].T


@pytest.mark.parametrize("noise_time", [0.0, 0.3])
def test_update_equals_filterpy_extended_kalman_filter(library, noise_time, monkeypatch):
    """Same prior, process model and measurements: our batched EKF == filterpy's EKF.

    With correlated residuals (``noise_time`` > 0) filterpy's update is followed by the
    tempering of its timing marginal (:func:`temper_timing`, tested on its own). The
    iterated update where the linearisation fails is switched off here (filterpy's EKF
    linearises once; ``tests/inference/test_iterated.py`` tests the iterations).
    """
    from phasefilter.inference.kalman import iterated

    monkeypatch.setattr(iterated, "TOLERANCE", np.inf)
    model = replace(library["plate_handover"], noise_time=noise_time)
    bank = KalmanBank((model,), onset_std=0.05, temper=True)
    state = bank.init()
    n_state = state.mean.shape[1]
    ekf = LogRateEKF(dim_x=n_state, dim_z=3)
    ekf.x = state.mean[0][:, None].copy()
    ekf.P = state.cov[0].copy()
    rng = np.random.default_rng(3)
    trial = toy_trial("plate_handover", rng, duration=model.duration)
    t_prev = 0.0
    for j in range(5, 60, 4):
        t, y = trial.t[j], trial.human[j] + rng.normal(0, MOCAP_NOISE, 3)
        observed = np.array([True, j % 3 != 0, True])
        y = np.where(observed, y, np.nan)
        dt = t - t_prev
        t_prev = t
        F = np.eye(n_state)
        F[:2, :2] = transition(ekf.x.T, dt)[1][0]
        Q = np.zeros((n_state, n_state))
        Q[:2, :2] = process_noise(ekf.x.T, bank.rate_noise, dt)[0]
        ekf.F, ekf.Q, ekf.dt = F, Q, dt
        ekf.predict()
        state = bank.update(state, t, y)

        def hx(x, observed=observed):
            return observation_model(bank.basis, x.T, observed)[0].T

        def jac(x, observed=observed):
            return observation_model(bank.basis, x.T, observed)[1][0]

        prior_x, prior_P = ekf.x.copy(), ekf.P.copy()
        ekf.update(y[observed][:, None], jac, hx, R=np.diag(bank.noise_var[0, observed]))
        w = timing_weight(dt if j > 5 else np.inf, np.array([noise_time]))
        x, P = ekf.x.T.copy(), ekf.P[None].copy()
        temper_timing(prior_x.T, prior_P[None], x, P, w)
        if noise_time and j > 5:
            assert w[0] < 0.2 and np.abs(x - ekf.x.T).max() > 1e-6  # tempering acts
        ekf.x, ekf.P = x.T, P[0]
        np.testing.assert_allclose(state.mean[0], ekf.x[:, 0], atol=1e-8)
        np.testing.assert_allclose(state.cov[0], ekf.P, atol=1e-10)


def test_predict_step_process_noise(library):
    model = library["plate_handover"]
    # a wide rate prior, so the variance cap (4 prior variances) does not bind here
    bank = KalmanBank((model,), rate_noise=2.0, rate_std=5.0 * model.alpha_mean)
    mean = np.zeros((1, bank.init().mean.shape[1]))
    mean[0, 1] = np.log(0.5)
    state = KalmanBankState(mean, np.zeros((1,) + 2 * mean.shape[1:]), np.zeros(1))
    out = bank.propagate(state, 0.5)
    assert out.mean[0, 0] == pytest.approx(0.25)
    assert out.mean[0, 1] == pytest.approx(np.log(0.5))  # the rate itself is a random walk
    e = 0.5
    np.testing.assert_allclose(
        out.cov[0, :2, :2],
        2.0 * np.array([[e**2 * 0.5**3 / 3, e * 0.125], [e * 0.125, 0.5]]),
    )


def test_a_long_gap_leaves_the_rate_uncertain_not_absurd(library):
    """An hour without samples: the log rate's variance stops at 4 prior variances."""
    bank = KalmanBank((library["plate_handover"],))
    state = bank.propagate(bank.init(), 3600.0)
    prior_var = bank.init().cov[0, 1, 1]
    assert state.cov[0, 1, 1] == pytest.approx(4.0 * prior_var, rel=1e-12)
    assert np.all(np.linalg.eigvalsh(state.cov[0]) > -1e-9)
    alpha = pf.OnlineFilter(library, "kalman").estimator.phase_map(state, 0).alpha()
    assert np.isfinite(alpha).all() and alpha[1] < 10 * library["plate_handover"].alpha_mean


def test_rate_prior_matches_the_alpha_prior(library):
    """The log-normal rate has the alpha prior's mean and standard deviation."""
    bank = KalmanBank(tuple(library[n] for n in library.names))
    belief = pf.OnlineFilter(library, "kalman").belief
    for k, name in enumerate(library.names):
        model = library[name]
        pm = bank.phase_map(bank.init(), k)
        assert pm.alpha() == pytest.approx((model.alpha_mean, model.alpha_std), rel=1e-12)
        assert belief.alpha[name].value == pytest.approx(model.alpha_mean, rel=1e-12)


def _phase_errors(library, warp_strength, n_trials, seed, fraction=0.5, delay=0.0):
    rng = np.random.default_rng(seed)
    errors = {"grid": [], "kalman": []}
    names = library.names
    for i in range(n_trials):
        name = names[i % len(names)]
        warp = random_time_warp(rng, warp_strength)
        trial = toy_trial(name, rng, warp=warp)
        seen = delay_onset(trial, delay) if delay else trial
        last = int(fraction * trial.n_steps) + (seen.n_steps - trial.n_steps)
        idx = np.arange(0, last, 2)
        y = seen.human[idx] + rng.normal(0, MOCAP_NOISE, (idx.size, 3))
        t_last = seen.t[idx[-1]]
        true_phase = warp(
            np.clip((t_last - (seen.duration - trial.duration)) / trial.duration, 0, 1)
        )
        for method in errors:
            online = pf.OnlineFilter(library, method)
            for tj, yj in zip(seen.t[idx], y, strict=True):
                belief = online.update(tj, yj)
            errors[method].append(abs(belief.phase(task=name).value - true_phase))
    return {m: float(np.mean(e)) for m, e in errors.items()}


def test_kalman_beats_grid_on_time_warped_trials(library):
    errors = _phase_errors(library, warp_strength=0.7, n_trials=24, seed=11)
    print("phase error at 50 % observed, time-warped:", errors)
    assert errors["kalman"] < errors["grid"]


@pytest.mark.parametrize("method", estimator_names())
def test_constant_speed_recognition_at_25_percent(library, method):
    rng = np.random.default_rng(21)
    hits, n = 0, 36
    for i in range(n):
        name = library.names[i % 3]
        trial = toy_trial(name, rng)
        idx = np.arange(0, int(0.25 * trial.n_steps), 2)
        online = pf.OnlineFilter(library, method)
        for tj, yj in zip(
            trial.t[idx], trial.human[idx] + rng.normal(0, MOCAP_NOISE, (idx.size, 3)), strict=True
        ):
            belief = online.update(tj, yj)
        hits += belief.task == name
    assert hits / n >= 0.95, hits / n


def test_the_compiled_time_update_is_the_numpy_one():
    from phasefilter.inference.kalman.bank import reference_time_update, time_update

    rng = np.random.default_rng(4)
    n = 2 + 3 * 5
    mean = rng.normal(size=(12, n))
    mean[:, 1] = rng.normal(-1.5, 0.4, 12)
    a = rng.normal(size=(12, n, n))
    cov = a @ np.swapaxes(a, 1, 2) / n
    noise = rng.uniform(0.0, 0.2, 12)
    cap = np.where(np.arange(12) % 2 == 0, 0.3 * cov[:, 1, 1], 1e6)  # half of them capped
    for dt in (0.0, 0.01, 2.5):
        got = time_update(mean, cov, noise, cap, dt)
        want = reference_time_update(mean, cov, noise, cap, dt)
        np.testing.assert_allclose(got[0], want[0], rtol=1e-14, atol=0)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-13, atol=1e-15)
        assert (got[1][:, 1, 1] <= cap * (1 + 1e-12)).all()
    assert not np.shares_memory(got[1], cov)  # new arrays, the inputs untouched
