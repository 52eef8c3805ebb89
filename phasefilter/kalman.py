"""Joint phase-and-weights extended Kalman filter, one per task (SPEC section 7).

State of task k: ``s = [z, zdot, w_H]`` with the phase z (dimensionless), the phase rate
``zdot = alpha / D_nom`` (1/s) and the human weight blocks ``w_H``. The robot weights are
not part of the state: observations never touch them, so they keep their prior conditional
given ``w_H`` and are recovered exactly on demand
(:meth:`phasefilter.InteractionProMP.from_human_posterior`).

- Prediction over ``dt``: ``z += zdot dt``; zdot is a random walk driven by white noise of
  intensity ``q`` (phase^2 / s^3), giving the process noise
  ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` on ``(z, zdot)``; ``w_H`` is constant.
- Update: ``y_d = psi(z)^T w_d + v_d`` for each observed human DoF d, linearised at the
  predicted mean with the analytic basis derivative (SPEC section 2).
- Range: the state's phase is not clipped, so that ``z(tau) = z + zdot (tau - t)`` stays a
  consistent timeline; outside [0, 1] the bases hold the start / end pose and their
  derivative is zero, so observations move z only while it is inside. The phase reported
  in a :class:`phasefilter.Belief` is clipped to [0, 1]. The mean rate is projected onto
  ``zdot >= 0`` after each step (the movement does not run backwards).
- Prior: ``z_0 ~ N(0, onset_std^2)`` (unknown onset),
  ``zdot_0 ~ N(mu_alpha, sigma_alpha^2) / D_nom``, ``w_H ~ N(mu_H, Sigma_HH)``, independent.

All tasks are filtered as one batch (a filter bank, as filterpy's MMAE): the task posterior
is the prior times the product of each filter's predictive likelihoods. The filters are a
small own implementation rather than filterpy's ``ExtendedKalmanFilter``: that class forms
an explicit inverse of S, runs one task per Python object and computes likelihoods through
scipy, which costs several times our latency budget; the tests check our update against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phasefilter._linalg import batched_kalman_update, design_matrix
from phasefilter._validation import check_scalar
from phasefilter.basis import GaussianBasis
from phasefilter.promp import InteractionProMP

FloatArray = NDArray[np.float64]

DEFAULT_ONSET_STD = 0.02
N_PHASE_STATES = 2


@dataclass(frozen=True, slots=True)
class KalmanBankConfig:
    """Static settings of the filter bank.

    Attributes
    ----------
    basis : GaussianBasis
    duration : array, shape (n_tasks,)
        Nominal durations D_nom (s).
    noise_var : array, shape (n_tasks, n_human)
    rate_noise : array, shape (n_tasks,)
        Random-walk intensity ``q`` of the phase rate (phase^2 / s^3).
    """

    basis: GaussianBasis
    duration: FloatArray
    noise_var: FloatArray
    rate_noise: FloatArray


@dataclass(frozen=True, slots=True)
class KalmanBankState:
    """Mean and covariance of every task's state, at time ``t``.

    Attributes
    ----------
    mean : array, shape (n_tasks, 2 + n_human * n_basis)
    cov : array, shape (n_tasks, 2 + n_human * n_basis, 2 + n_human * n_basis)
    loglik : array, shape (n_tasks,)
        Sum of the predictive log-likelihoods so far.
    t : float
        Time of the state (s since onset).
    n_observed : int
    """

    mean: FloatArray
    cov: FloatArray
    loglik: FloatArray
    t: float = 0.0
    n_observed: int = 0


def default_rate_noise(model: InteractionProMP) -> float:
    """``q = (sigma_alpha / (2 D_nom))^2 / D_nom``.

    Over one nominal movement the phase rate can then wander by about half the spread of
    rates seen across the demonstrations (sigma_alpha / D_nom). Measured on 18 simulated
    assembly trials, half of them time-warped (mean absolute phase errors): with the full
    spread, 0.037 at the end of the movement and 0.010 at mid-movement on warped trials;
    with half of it, 0.026 and 0.015 (the grid: 0.091 on warped trials). We take half: while
    the hand decelerates into the handover the full spread lets the rate collapse (one trial
    stalled at phase 0.68 in an earlier version of the simulated data), which leaves the arm
    short of its pose.
    """
    return (0.5 * model.alpha_std / model.duration) ** 2 / model.duration


def kalman_bank_init(
    models: tuple[InteractionProMP, ...],
    onset_std: float = DEFAULT_ONSET_STD,
    rate_noise: float | None = None,
    rate_std: float | None = None,
) -> tuple[KalmanBankConfig, KalmanBankState]:
    """Configuration and prior state of the bank.

    Parameters
    ----------
    models : tuple of InteractionProMP, sharing one basis
    onset_std : float
        Prior standard deviation of the phase at t = 0 (unknown onset).
    rate_noise : float, optional
        ``q`` for every task; default :func:`default_rate_noise` of each task.
    rate_std : float, optional
        Prior standard deviation of alpha; default each model's ``alpha_std``.
    """
    bases = {model.basis for model in models}
    if len(bases) != 1:
        raise ValueError("Expected every task model with the same basis for the Kalman bank")
    onset_std = check_scalar(onset_std, "onset_std", minimum=0.0)
    if rate_noise is not None:
        rate_noise = check_scalar(rate_noise, "rate_noise", minimum=0.0)
    if rate_std is not None:
        rate_std = check_scalar(rate_std, "rate_std", minimum=0.0)
    n_h = models[0].n_human * models[0].n_basis
    n_state = N_PHASE_STATES + n_h
    mean = np.zeros((len(models), n_state))
    cov = np.zeros((len(models), n_state, n_state))
    for k, model in enumerate(models):
        alpha_std = model.alpha_std if rate_std is None else rate_std
        mean[k, 1] = model.alpha_mean / model.duration
        mean[k, 2:] = model.mean[:n_h]
        cov[k, 0, 0] = onset_std**2
        cov[k, 1, 1] = (alpha_std / model.duration) ** 2
        cov[k, 2:, 2:] = model.cov[:n_h, :n_h]
    config = KalmanBankConfig(
        basis=models[0].basis,
        duration=np.array([m.duration for m in models]),
        noise_var=np.stack([m.noise_var[: m.n_human] for m in models]),
        rate_noise=np.array(
            [default_rate_noise(m) if rate_noise is None else rate_noise for m in models]
        ),
    )
    return config, KalmanBankState(mean, cov, np.zeros(len(models)), 0.0, 0)


def kalman_bank_predict(
    config: KalmanBankConfig, state: KalmanBankState, t: float
) -> KalmanBankState:
    """Propagate every task's state to time ``t`` (>= ``state.t``)."""
    dt = t - state.t
    if dt == 0.0:
        return state
    mean = state.mean.copy()
    mean[:, 0] += dt * mean[:, 1]
    cov = state.cov.copy()
    cov[:, 0, :] += dt * cov[:, 1, :]
    cov[:, :, 0] += dt * cov[:, :, 1]
    q = config.rate_noise
    cov[:, 0, 0] += q * dt**3 / 3.0
    cov[:, 0, 1] += q * dt**2 / 2.0
    cov[:, 1, 0] += q * dt**2 / 2.0
    cov[:, 1, 1] += q * dt
    _project(mean)
    return KalmanBankState(mean, cov, state.loglik, t, state.n_observed)


def observation_model(
    basis: GaussianBasis, mean: FloatArray, observed: NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray]:
    """Predicted observation and its Jacobian at the state means.

    Parameters
    ----------
    basis : GaussianBasis
    mean : array, shape (n_tasks, 2 + n_human * n_basis)
    observed : array of bool, shape (n_human,)

    Returns
    -------
    h : array, shape (n_tasks, m)
        ``psi(z)^T w_d`` for the m observed DoFs.
    H : array, shape (n_tasks, m, 2 + n_human * n_basis)
        ``dh/dz = dpsi(z)^T w_d`` in column 0, zero for zdot, ``psi(z)`` in block d.
    """
    n_tasks, n_state = mean.shape
    n_basis = basis.n_basis
    dofs = np.flatnonzero(observed)
    psi, dpsi = basis.value_and_derivative(mean[:, 0])  # (K, N)
    weights = mean[:, N_PHASE_STATES:].reshape(n_tasks, -1, n_basis)[:, dofs, :]  # (K, m, N)
    h = np.einsum("kn,kmn->km", psi, weights)
    H = np.zeros((n_tasks, dofs.size, n_state))
    H[:, :, 0] = np.einsum("kn,kmn->km", dpsi, weights)
    H[:, :, N_PHASE_STATES:] = design_matrix(psi[:, None, :], observed[None, :])
    return h, H


def kalman_bank_update(
    config: KalmanBankConfig, state: KalmanBankState, t: float, y: FloatArray
) -> KalmanBankState:
    """Predict to ``t`` and update every task's filter with the sample ``y``.

    Parameters
    ----------
    config : KalmanBankConfig
    state : KalmanBankState
    t : float
        Seconds since onset, ``>= state.t``.
    y : array, shape (n_human,)
        NaN marks occluded components; all-NaN only advances time.
    """
    state = kalman_bank_predict(config, state, t)
    observed = ~np.isnan(y)
    if not observed.any():
        return state
    h, H = observation_model(config.basis, state.mean, observed)
    residual = y[observed][None, :] - h
    mean, cov, increment = batched_kalman_update(
        state.mean, state.cov, H, residual, config.noise_var[:, observed]
    )
    _project(mean)
    return KalmanBankState(
        mean, cov, state.loglik + increment, t, state.n_observed + int(observed.sum())
    )


def _project(mean: FloatArray) -> None:
    """Keep the mean phase rate non-negative (in place)."""
    np.maximum(mean[:, 1], 0.0, out=mean[:, 1])
