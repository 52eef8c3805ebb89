"""Joint phase-and-weights extended Kalman filter, one per task (SPEC section 7).

State of task k: ``s = [z, r, w_H]`` with the phase z (dimensionless), the log phase rate
``r = log zdot`` (zdot = alpha / D_nom in 1/s) and the human weight blocks ``w_H``. The
rate lives in log space so that it cannot become negative (the movement does not run
backwards) without a projection that would leave the covariance inconsistent with the
mean. The robot weights are not part of the state: observations never touch them, so they
keep their prior conditional given ``w_H`` and are recovered exactly on demand.

- Transition over ``dt`` (:func:`transition`): ``z += exp(r) dt``, ``r`` a random walk of
  intensity ``q`` (1/s), ``w_H`` constant. Linearised at the mean:
  ``F = [[1, exp(r) dt], [0, 1]]`` and the process noise (:func:`process_noise`)
  ``q [[e^{2r} dt^3 / 3, e^r dt^2 / 2], [e^r dt^2 / 2, dt]]`` on ``(z, r)``.
- Update: ``y_d = psi(z)^T w_d + v_d`` for each observed human DoF d, linearised at the
  predicted mean with the analytic basis derivative (SPEC section 2); iterated
  (Gauss-Newton) where that linearisation fails at the updated mean
  (:mod:`phasefilter.inference.kalman.iterated`). With ``temper=True``
  and correlated residuals (the model's ``noise_time``) each update's evidence about
  ``(z, r)`` is tempered by the sample's timing weight, the weights keeping their exact
  conditional (:func:`phasefilter.model.correlation.temper_timing`); the likelihood is the
  full one (the task scores take their own power, ``temper_tasks``). Off by default
  (:data:`DEFAULT_TEMPER`).
- Range: the phase is not clipped, so ``z(tau) = z + zdot (tau - t)`` stays a consistent
  timeline; outside [0, 1] the bases hold the start / end pose and their derivative is
  zero, so observations move z only while it is inside.
- Prior: ``z_0 ~ N(0, onset_std^2)`` (unknown onset); ``r_0`` Gaussian with the log-normal
  rate matching the alpha prior's mean and standard deviation; ``w_H ~ N(mu_H, Sigma_HH)``.

All tasks are filtered as one batch (a filter bank, as filterpy's MMAE): each task's
evidence is the product of its filter's predictive likelihoods. The filters are a small own
implementation rather than filterpy's ``ExtendedKalmanFilter``: that class forms an
explicit inverse of S, runs one task per Python object and computes likelihoods through
scipy, which costs several times our latency budget; the tests check our steps against it.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from phasefilter._core import reprs as _repr
from phasefilter._core.kernels import _numba, structured_rows, structured_update, warm_up, writable
from phasefilter._core.linalg import mixture_robot_mean
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_bool, check_choice, check_scalar
from phasefilter.inference.kalman.iterated import iterated_update, observation_rows
from phasefilter.inference.protocol import DeprecatedPredict, register, stack_human_priors
from phasefilter.inference.robust import DEFAULT_GATE, check_gate, screen
from phasefilter.inference.timing_forecast import MAP_ORDER, timing_robot_mean, warm_up_timing
from phasefilter.model.basis import GaussianBasis
from phasefilter.model.correlation import (
    DEFAULT_TEMPER_TASKS,
    EvidenceCount,
    task_evidence_time,
    temper_timing,
    timing_weight,
)
from phasefilter.model.phase_map import PhaseMap, gaussian_components
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionModel

DEFAULT_ONSET_STD = 0.02
#: The log rate's variance never exceeds this many times its prior's (twice the prior std):
#: a stream that says nothing of the speed for a long time (a gap, the hand at rest) leaves
#: it uncertain, not absurd (an hour's gap once gave alpha 1.6e43 +- 3e86).
RATE_VARIANCE_CAP = 4.0
N_PHASE_STATES = 2
#: Temper each update's timing evidence (``temper=``; off by default). Measured on NuiSI (the
#: dataset authors' protocol, 8 action/role cells): the tempered filter's error fell on 5
#: cells (agent 1 rocket fist bump 715 -> 126 cm^2) but one Gaussian that may not follow the
#: residuals cannot catch up with a late start either: on the parachute fist bumps its
#: recognition fell from 0.70 / 0.96 to 0.21 / 0.74 and its error rose 2.3-2.9x, and on our
#: protocol its recognition at 50-90 % observed fell from 1.00 to 0.82-0.91. The mixture,
#: whose onset and speed hypotheses do the catching up, tempers by default.
DEFAULT_TEMPER = False


@dataclass(frozen=True, slots=True)
class KalmanBankState:
    """Mean and covariance of every task's state ``[z, log zdot, w_H]`` at time ``t``.

    Attributes
    ----------
    mean : array, shape (n_tasks, 2 + n_human * n_basis)
    cov : array, shape (n_tasks, 2 + n_human * n_basis, 2 + n_human * n_basis)
    loglik : array, shape (n_tasks,)
        Sum of the predictive log-likelihoods so far.
    t : float
        Time of the state (s since onset).
    n_observed : int
    n_outliers : int
        Samples the outlier gate kept out (:mod:`phasefilter.inference.robust`).
    t_seen : float
        Time of the latest sample that updated the filters (``-inf``: none yet); the timing
        weight of the next one follows from it (:mod:`phasefilter.model.correlation`).
    evidence : EvidenceCount
        The samples taken and their timing weights: the power of the task evidence.
    """

    mean: FloatArray
    cov: FloatArray
    loglik: FloatArray
    t: float = 0.0
    n_observed: int = 0
    n_outliers: int = 0
    t_seen: float = -np.inf
    evidence: EvidenceCount = EvidenceCount()

    def __repr__(self) -> str:
        return _repr.state(self, "n_tasks")


def default_rate_noise(model: InteractionModel) -> float:
    """``q = (2 cv)^2 / D_nom`` with ``cv = alpha_std / alpha_mean`` (1/s).

    Over one nominal movement the log rate can wander by about twice the relative spread of
    speeds seen across the demonstrations. Chosen by calibration
    (:mod:`experiments.harness.coverage`, 30 seeded toy trials per case, truth inside +-2
    std): with ``(cv / 2)^2 / D_nom`` the phase coverage was 0.93 at constant speed but 0.69
    on time-warped trials (NEES 5.4); with this value 0.92 and 0.92 (NEES 1.2 and 1.1), and
    the mean phase error on warped trials fell from 0.013 to 0.009 while that at constant
    speed rose from 0.0075 to 0.0098. The rate lives in log space, so a large ``q`` cannot
    make it negative while the hand decelerates.
    """
    cv = model.alpha_std / model.alpha_mean
    return (2.0 * cv) ** 2 / model.duration


def _rate_noise(model: InteractionModel, rate_noise: float | str | None) -> float:
    """The ``q`` of one task: given, learnt from aligned demonstrations, or the default."""
    if rate_noise is None:
        return default_rate_noise(model)
    if isinstance(rate_noise, str):
        timing = model.info.get("timing")
        return default_rate_noise(model) if timing is None else float(timing["rate_noise"])
    return float(rate_noise)


def log_rate_prior(alpha_mean: float, alpha_std: float, duration: float) -> tuple[float, float]:
    """Mean and variance of ``r = log(alpha / D_nom)`` whose log-normal has the given moments."""
    var = float(np.log1p((alpha_std / alpha_mean) ** 2))
    return float(np.log(alpha_mean / duration) - 0.5 * var), var


def transition(mean: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """Propagate the means over ``dt`` and the Jacobian of the phase block.

    Parameters
    ----------
    mean : array, shape (n_tasks, n_state)
    dt : float
        Seconds, >= 0.

    Returns
    -------
    mean_new : array, shape (n_tasks, n_state)
    F : array, shape (n_tasks, 2, 2)
        ``d(z', r') / d(z, r)``; the weights' block of the Jacobian is the identity.
    """
    rate = np.exp(mean[:, 1])
    out = mean.copy()
    out[:, 0] += rate * dt
    F = np.zeros((mean.shape[0], 2, 2))
    F[:, 0, 0] = F[:, 1, 1] = 1.0
    F[:, 0, 1] = rate * dt
    return out, F


def process_noise(mean: FloatArray, q: FloatArray, dt: float) -> FloatArray:
    """Process noise of ``(z, r)`` over ``dt`` at the means, array shape (n_tasks, 2, 2).

    Parameters
    ----------
    mean : array, shape (n_tasks, n_state)
    q : array, shape (n_tasks,)
        Random-walk intensity of the log rate (1/s).
    dt : float
    """
    e = np.exp(mean[:, 1])
    Q = np.empty((mean.shape[0], 2, 2))
    Q[:, 0, 0] = q * e**2 * dt**3 / 3.0
    Q[:, 0, 1] = Q[:, 1, 0] = q * e * dt**2 / 2.0
    Q[:, 1, 1] = q * dt
    return Q


def time_update(
    mean: FloatArray,
    cov: FloatArray,
    rate_noise: FloatArray,
    rate_cap: FloatArray,
    dt: float | FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """EKF time update of B Gaussians over ``[z, log zdot, w_H]`` by ``dt`` seconds.

    Parameters
    ----------
    mean : array, shape (B, n)
    cov : array, shape (B, n, n)
    rate_noise : array, shape (B,)
        ``q`` of each (1/s).
    rate_cap : array, shape (B,)
        The largest variance the log rate may reach (:func:`cap_rate_variance`).
    dt : float or array, shape (B,)
        Seconds, one for all or one per Gaussian (0: left as it is).

    Returns
    -------
    mean, cov : new arrays (the inputs are not modified)

    In one compiled pass when numba is there (:mod:`phasefilter._core.timing_jit`; every
    component at every sample, where numpy's copies and small products cost a fifth of a
    mixture update); :func:`reference_time_update` is the numpy form, equal to rounding.
    """
    kernel = _compiled_time_update()
    if kernel is None:
        return reference_time_update(mean, cov, rate_noise, rate_cap, dt)
    dt = np.broadcast_to(np.asarray(dt, dtype=np.float64), (mean.shape[0],))
    return kernel(
        writable(mean), writable(cov), writable(rate_noise), writable(rate_cap), writable(dt)
    )


@functools.cache
def _compiled_time_update() -> Any:
    """The numba time update, or None without numba (or ``PHASEFILTER_KERNELS=numpy``)."""
    if _numba() is None:
        return None
    from phasefilter._core import timing_jit

    return timing_jit.time_update


def warm_up_time_update() -> None:
    """Load (or compile) the compiled time update now, not at the first sample."""
    if _compiled_time_update() is not None:
        time_update(np.zeros((1, 3)), np.eye(3)[None], np.zeros(1), np.ones(1), 0.01)


def reference_time_update(
    mean: FloatArray,
    cov: FloatArray,
    rate_noise: FloatArray,
    rate_cap: FloatArray,
    dt: float | FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The numpy form of :func:`time_update` (same arguments and results)."""
    dt = np.asarray(dt, dtype=np.float64)  # () or (B,): broadcasts with each Gaussian's
    new_mean, F = transition(mean, dt)
    new_cov = cov.copy()
    new_cov[:, :2, :] = F @ new_cov[:, :2, :]
    new_cov[:, :, :2] = new_cov[:, :, :2] @ np.swapaxes(F, 1, 2)
    new_cov[:, :2, :2] += process_noise(mean, rate_noise, dt)
    cap_rate_variance(new_cov, rate_cap)
    return new_mean, new_cov


def cap_rate_variance(cov: FloatArray, cap: FloatArray) -> None:
    """Scale each log rate's row and column so its variance is at most ``cap``, in place.

    A congruence with a diagonal matrix, so the covariance stays positive semi-definite.

    Parameters
    ----------
    cov : array, shape (B, n, n)
        Covariances whose entry 1 is the log rate.
    cap : array, shape (B,)
    """
    var = cov[:, 1, 1]
    over = var > cap
    if over.any():
        scale = np.ones(var.shape)
        scale[over] = np.sqrt(cap[over] / var[over])
        cov[:, 1, :] *= scale[:, None]
        cov[:, :, 1] *= scale[:, None]


def observation_model(
    basis: GaussianBasis, mean: FloatArray, observed: NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray]:
    """Predicted observation ``h`` (n_tasks, m) and its dense Jacobian ``H`` (n_tasks, m, n).

    ``H`` has ``dh/dz`` in column 0, zero for the rate and ``psi(z)`` in block d: the rows
    :func:`observation_rows` describe, as :func:`phasefilter._core.kernels.structured_rows`.
    """
    dofs = np.flatnonzero(observed)
    h, lead, psi = observation_rows(basis, mean, dofs)
    offsets = N_PHASE_STATES + dofs * basis.n_basis
    return h, structured_rows(lead, psi, offsets, mean.shape[1])


@register
class KalmanBank(DeprecatedPredict):
    """Joint phase-and-weights EKF per task: ``OnlineFilter(library, method="kalman")``.

    Follows speed changes within a movement and an uncertain onset.

    Parameters
    ----------
    models : tuple of InteractionModel, sharing one basis
    onset_std : float
        Prior standard deviation of the phase at t = 0 (unknown onset).
    rate_noise : float or "learnt", optional
        ``q`` of the log rate for every task (1/s); default :func:`default_rate_noise`.
        ``"learnt"``: each model's timing profile learnt from its aligned demonstrations
        (``InteractionProMP.fit(phase="aligned")``, :class:`phasefilter.TimingProfile`),
        the default for a model fitted without alignment.
    rate_std : float, optional
        Prior standard deviation of alpha; default each model's ``alpha_std``.
    gate : float, optional
        Tail probability of the outlier gate (:mod:`phasefilter.inference.robust`); 0 or
        None: no gate. A gated sample leaves the state as it was (but for time).
    temper : bool
        Temper each update's timing evidence for correlated residuals (the models'
        ``noise_time``; no effect where it is 0). Default :data:`DEFAULT_TEMPER`.
    temper_tasks : bool
        Raise each task's evidence to the stream's evidence power, for residuals
        correlated in time (:class:`phasefilter.model.correlation.EvidenceCount`), with
        the library's held-out ``task_time`` (:mod:`phasefilter.training.task_time`; 0: no
        effect). Default :data:`~phasefilter.model.correlation.DEFAULT_TEMPER_TASKS`.

    Notes
    -----
    The log rate's variance never grows past :data:`RATE_VARIANCE_CAP` times its prior's: a
    long gap in the stream (an hour without samples) leaves the speed uncertain, not absurd.

    Attributes
    ----------
    duration : array, shape (n_tasks,)
    noise_var : array, shape (n_tasks, n_human)
    rate_noise : array, shape (n_tasks,)
    """

    name: ClassVar[str] = "kalman"
    state_names: ClassVar[tuple[str, ...]] = ("phase", "log_rate")
    option_names: ClassVar[tuple[str, ...]] = (
        "onset_std",
        "rate_noise",
        "rate_std",
        "gate",
        "temper",
        "temper_tasks",
    )

    def __init__(
        self,
        models: tuple[InteractionModel, ...],
        onset_std: float = DEFAULT_ONSET_STD,
        rate_noise: float | str | None = None,
        rate_std: float | None = None,
        gate: float | None = DEFAULT_GATE,
        temper: bool = DEFAULT_TEMPER,
        temper_tasks: bool = DEFAULT_TEMPER_TASKS,
    ) -> None:
        self.models = tuple(models)
        self.gate = check_gate(gate)
        self.temper = check_bool(temper, "temper")
        self.temper_tasks = check_bool(temper_tasks, "temper_tasks")
        #: Each task's residual correlation time (its model's ``noise_time``, s).
        self.noise_time = np.array([m.noise_time for m in self.models])
        #: The task evidence's correlation time (s; 0 with temper_tasks=False: power 1).
        self._task_time = task_evidence_time(self.models, self.temper_tasks)
        warm_up()  # load the compiled kernels now, not on the first sample or command
        warm_up_time_update()
        warm_up_timing()
        self.basis = self.models[0].basis
        self.onset_std = check_scalar(onset_std, "onset_std", minimum=0.0)
        if isinstance(rate_noise, str):
            check_choice(rate_noise, "rate_noise", ("learnt",))
        elif rate_noise is not None:
            rate_noise = check_scalar(rate_noise, "rate_noise", minimum=0.0)
        if rate_std is not None:
            rate_std = check_scalar(rate_std, "rate_std", minimum=0.0)
        self._mean_h, self._cov_h, self.noise_var, self.duration = stack_human_priors(self.models)
        self.rate_noise = np.array([_rate_noise(m, rate_noise) for m in self.models])
        self._rate_prior = np.array(
            [
                log_rate_prior(
                    m.alpha_mean, m.alpha_std if rate_std is None else rate_std, m.duration
                )
                for m in self.models
            ]
        )

    @property
    def n_tasks(self) -> int:
        """Number of tasks K."""
        return len(self.models)

    def __repr__(self) -> str:
        return f"KalmanBank(n_tasks={self.n_tasks}, onset_std={self.onset_std:.4g})"

    # ------------------------------------------------------------------ state
    def init(self) -> KalmanBankState:
        """The independent priors of phase, log rate and human weights."""
        n_h = self._mean_h.shape[1]
        mean = np.zeros((self.n_tasks, N_PHASE_STATES + n_h))
        cov = np.zeros((self.n_tasks, N_PHASE_STATES + n_h, N_PHASE_STATES + n_h))
        mean[:, 1] = self._rate_prior[:, 0]
        mean[:, 2:] = self._mean_h
        cov[:, 0, 0] = self.onset_std**2
        cov[:, 1, 1] = self._rate_prior[:, 1]
        cov[:, 2:, 2:] = self._cov_h
        return KalmanBankState(mean, cov, np.zeros(self.n_tasks), 0.0, 0)

    def propagate(self, state: KalmanBankState, t: float) -> KalmanBankState:
        """EKF time update of every task to ``t >= state.t``."""
        dt = t - state.t
        if dt == 0.0:
            return state
        cap = RATE_VARIANCE_CAP * self._rate_prior[:, 1]
        mean, cov = time_update(state.mean, state.cov, self.rate_noise, cap, dt)
        return dataclasses.replace(state, mean=mean, cov=cov, t=t)

    def linearised_transition(
        self, state: KalmanBankState, t: float
    ) -> tuple[FloatArray, FloatArray]:
        """The phase block's Jacobian and process noise of :meth:`propagate` to ``t``.

        Returns
        -------
        F, Q : arrays, shape (n_tasks, 2, 2)
            ``d(z', r') / d(z, r)`` at the state's means and the noise added to ``(z, r)``;
            the weights' block is the identity without noise. (Where the log-rate variance
            cap acts, the predicted covariance is the capped ``F P F^T + Q``.)
        """
        dt = t - state.t
        return transition(state.mean, dt)[1], process_noise(state.mean, self.rate_noise, dt)

    def update(
        self,
        state: KalmanBankState,
        t: float,
        y: FloatArray,
    ) -> KalmanBankState:
        """Predict to ``t`` and update every task's filter with the sample ``y``.

        Parameters
        ----------
        state : KalmanBankState
        t : float
            Seconds since onset, ``>= state.t``.
        y : array, shape (n_human,)
            NaN marks occluded components; all-NaN only advances time.
        """
        state = self.propagate(state, t)
        observed = ~np.isnan(y)
        if not observed.any():
            return state
        dofs = np.flatnonzero(observed)
        rows = observation_rows(self.basis, state.mean, dofs)
        h, lead, psi = rows
        residual = y[dofs][None, :] - h
        offsets, noise = N_PHASE_STATES + dofs * self.basis.n_basis, self.noise_var[:, dofs]
        d2 = np.empty(self.n_tasks)  # filled by the update; the gate reads it
        mean, cov, increment = structured_update(
            state.mean, state.cov, lead, psi, offsets, residual, noise, d2=d2
        )
        if screen(self.gate, d2, state.loglik, np.arange(self.n_tasks), dofs.size)[0]:
            return dataclasses.replace(state, n_outliers=state.n_outliers + 1)
        # where one linearisation was not enough, Gauss-Newton steps (see iterated.py)
        loglik = state.loglik + increment
        mean, cov = iterated_update(
            self.basis, state.mean, state.cov, mean, cov, y, dofs, offsets, noise, rows, loglik
        )
        if self.temper and self.noise_time.any():
            w = timing_weight(t - state.t_seen, self.noise_time)
            temper_timing(state.mean, state.cov, mean, cov, w, N_PHASE_STATES)
        return dataclasses.replace(
            state,
            mean=mean,
            cov=cov,
            loglik=loglik,
            n_observed=state.n_observed + int(observed.sum()),
            t_seen=t,
            evidence=state.evidence.after(t - state.t_seen, self._task_time),
        )

    # ---------------------------------------------------------------- beliefs
    def log_evidence(self, state: KalmanBankState) -> FloatArray:
        """Sum of each filter's predictive log-likelihoods."""
        return state.loglik.copy()

    def task_scores(self, state: KalmanBankState) -> FloatArray:
        """The evidence; with ``temper_tasks`` raised to the stream's evidence power."""
        return state.evidence.power * state.loglik

    def phase_map(self, state: KalmanBankState, k: int) -> PhaseMap:
        """Gaussian over ``(z, log zdot)`` at the state's time."""
        return PhaseMap.from_gaussian(
            state.t, state.mean[k, :2], state.cov[k, :2, :2], self.duration[k]
        )

    def _components(
        self, state: KalmanBankState, k: int, average: bool
    ) -> tuple[PhaseMap, FloatArray, FloatArray]:
        """Phase map, the human-weight means (n_components, n_h) and covariance."""
        mean, cov = state.mean[k], state.cov[k]
        # w_H given the phase state at each Gauss-Hermite node (exact Gaussian conditioning)
        return gaussian_components(
            state.t,
            mean[:2],
            cov[:2, :2],
            mean[2:],
            cov[2:, 2:],
            cov[:2, 2:],
            self.duration[k],
            average,
        )

    def weight_posterior(
        self, state: KalmanBankState, k: int, average: bool = True, components: bool = True
    ) -> WeightPosterior:
        """Mixture over the phase state's Gauss-Hermite nodes, or the marginal at its mean."""
        pm, means_h, cov_h = self._components(state, k, average)
        return self.models[k].mixture_from_human(
            pm, means_h, cov_h[None], None, state.n_observed, components
        )

    def robot_mean(
        self, state: KalmanBankState, k: int, t: FloatArray, average: bool = True
    ) -> FloatArray:
        """Robot mean trajectory without forming covariances, shape (n_t, n_robot)."""
        model = self.models[k]
        mean, cov = state.mean[k], state.cov[k]
        # the robot weights conditioned on the timing nodes directly
        mean_r, cross_r = model.robot_given_human_and_cross(mean[2:], cov[:2, 2:])
        if average:  # one compiled pass over the 5 x 5 nodes of PhaseMap.from_gaussian
            timing = mean[None, :2], cov[None, :2, :2], mean_r[None], cross_r[None]
            return timing_robot_mean(np.ones(1), *timing, state.t, t, self.basis, MAP_ORDER)
        pm, means_r, _ = gaussian_components(
            state.t, mean[:2], cov[:2, :2], mean_r, None, cross_r, self.duration[k], average
        )
        blocks = means_r.reshape(-1, model.n_robot, model.n_basis)
        return mixture_robot_mean(pm.weights, self.basis, pm.component_phases(t), blocks)

    def moments(self, state: KalmanBankState) -> tuple[FloatArray, FloatArray]:
        """The state itself: ``[z, log zdot, w_H]`` per task."""
        return state.mean, state.cov
