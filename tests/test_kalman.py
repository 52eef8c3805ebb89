import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

import phasefilter as pf
from phasefilter.kalman import (
    kalman_bank_init,
    kalman_bank_predict,
    kalman_bank_update,
    observation_model,
)
from phasefilter.sim.human import random_time_warp
from phasefilter.sim.synthetic import delay_onset, toy_trial
from tests.conftest import MOCAP_NOISE


def test_known_phase_equals_exact_conditioning(library):
    """Zero phase uncertainty: the EKF is a linear KF and equals batch conditioning."""
    rng = np.random.default_rng(1)
    trial = toy_trial("screw_handover", rng)
    idx = np.sort(rng.choice(trial.n_steps, 20, replace=False))
    t, y = trial.t[idx], trial.human[idx] + rng.normal(0, MOCAP_NOISE, (20, 3))
    y[rng.random(y.shape) < 0.3] = np.nan
    online = pf.OnlineFilter(library, "kalman", onset_std=0.0, rate_std=0.0, rate_noise=0.0)
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    for name in library.names:
        model = library[name]
        exact = model.condition(t, y, model.alpha_mean)
        ours = online.weight_posterior(name)
        np.testing.assert_allclose(ours.mean, exact.mean, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.cov, exact.cov, atol=1e-9, rtol=0)
        batch = pf.phase_posterior(model, t, y, n_alpha=1)
        k = library.index(name)
        assert online._state.loglik[k] == pytest.approx(batch.log_likelihood[0], abs=1e-8)
        tq = np.linspace(0, trial.duration, 30)
        np.testing.assert_allclose(
            online.predict(tq, name).mean, model.predict(tq, exact).mean, atol=1e-9
        )


def test_jacobian_matches_numerical_derivative(library):
    config, state = kalman_bank_init(tuple(library[n] for n in library.names))
    rng = np.random.default_rng(2)
    mean = state.mean.copy()
    mean[:, 0] = [0.2, 0.45, 0.77]
    mean[:, 2:] += rng.normal(0, 0.05, mean[:, 2:].shape)
    observed = np.array([True, False, True])
    h, H = observation_model(config.basis, mean, observed)
    eps = 1e-6
    numeric = np.zeros_like(H)
    for i in range(mean.shape[1]):
        up, down = mean.copy(), mean.copy()
        up[:, i] += eps
        down[:, i] -= eps
        numeric[:, :, i] = (
            observation_model(config.basis, up, observed)[0]
            - observation_model(config.basis, down, observed)[0]
        ) / (2 * eps)
    np.testing.assert_allclose(H, numeric, atol=1e-6)


def test_update_equals_filterpy_extended_kalman_filter(library):
    """Same prior, process model and measurements: our batched EKF == filterpy's EKF."""
    model = library["plate_handover"]
    config, state = kalman_bank_init((model,), onset_std=0.05)
    n_state = state.mean.shape[1]
    ekf = ExtendedKalmanFilter(dim_x=n_state, dim_z=3)
    ekf.x = state.mean[0][:, None].copy()
    ekf.P = state.cov[0].copy()
    rng = np.random.default_rng(3)
    trial = toy_trial("plate_handover", rng, duration=model.duration)
    t_prev = 0.0
    for j in range(5, 60, 4):
        t, y = trial.t[j], trial.human[j] + rng.normal(0, MOCAP_NOISE, 3)
        observed = np.array([True, j % 3 != 0, True])
        y = np.where(observed, y, np.nan)
        state = kalman_bank_update(config, state, t, y)
        dt = t - t_prev
        t_prev = t
        F = np.eye(n_state)
        F[0, 1] = dt
        q = config.rate_noise[0]
        Q = np.zeros((n_state, n_state))
        Q[:2, :2] = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        ekf.F, ekf.Q = F, Q
        ekf.predict()

        def hx(x, observed=observed):
            return observation_model(config.basis, x.T, observed)[0].T

        def jac(x, observed=observed):
            return observation_model(config.basis, x.T, observed)[1][0]

        ekf.update(y[observed][:, None], jac, hx, R=np.diag(config.noise_var[0, observed]))
        assert 0.0 < state.mean[0, 0] < 1.0  # projection inactive: the filters must agree
        np.testing.assert_allclose(state.mean[0], ekf.x[:, 0], atol=1e-8)
        np.testing.assert_allclose(state.cov[0], ekf.P, atol=1e-10)


def test_predict_step_process_noise():
    model_free = np.zeros((1, 4))
    model_free[0, 1] = 0.5
    from phasefilter.kalman import KalmanBankConfig, KalmanBankState

    config = KalmanBankConfig(pf.GaussianBasis(2), np.ones(1), np.ones((1, 1)), np.array([2.0]))
    state = KalmanBankState(model_free, np.zeros((1, 4, 4)), np.zeros(1))
    out = kalman_bank_predict(config, state, 0.5)
    assert out.mean[0, 0] == pytest.approx(0.25)
    np.testing.assert_allclose(
        out.cov[0, :2, :2], 2.0 * np.array([[0.5**3 / 3, 0.125], [0.125, 0.5]])
    )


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
            errors[method].append(abs(belief.phase[name].value - true_phase))
    return {m: float(np.mean(e)) for m, e in errors.items()}


def test_kalman_beats_grid_on_time_warped_trials(library):
    errors = _phase_errors(library, warp_strength=0.7, n_trials=24, seed=11)
    print("phase error at 50 % observed, time-warped:", errors)
    assert errors["kalman"] < errors["grid"]


@pytest.mark.parametrize("method", ["grid", "kalman"])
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
