"""Residuals correlated in time: how much timing evidence each sample carries (SPEC 9).

A new person's motion differs from the model's mean by a smooth curve, not by white noise:
what the weight prior and the sensor noise do not explain is correlated from sample to
sample (a skeleton's residuals over tens of frames). Independent per-sample noise then
counts ``n`` samples as ``n`` pieces of evidence about the timing when they carry far
fewer, and the alpha / phase posterior is too sharp (NuiSI: the true alpha inside +-2 sigma
in 36-64 % of recordings; on the demonstrations' own leave-one-out timing 8-37 %).

For residuals that follow a first-order autoregression of correlation time ``tau`` (s), a
sample ``dt`` after the previous one repeats a fraction ``rho = exp(-dt / tau)`` of it and
carries the information of

    w_j = (1 - rho_j) / (1 + rho_j),   rho_j = exp(-(t_j - t_{j-1}) / tau)

independent samples about a common offset (the first sample: 1). The hypotheses of a timing
posterior (the grid's alphas, the mixture's components) are weighted by their tempered
evidence ``sum_j w_j log p(y_j | y_<j, hypothesis)`` (a power likelihood, sample by sample),
while each hypothesis' weight Gaussian keeps the full likelihood. With ``temper_tasks=True``
(the default of every estimator and of batch recognition) the tasks are compared by their
log-likelihoods raised to one power for the whole stream, the mean weight of its
intervals (:class:`EvidenceCount`), with one correlation time for every task chosen on the
demonstrations' held-out recognition (:mod:`phasefilter.training.task_time`): the same task is
the most probable, but it is no longer sure of itself on a wrong answer. Tempering the
noise itself (``R / w_j``) was measured to widen the timing the same way but to drop
NuiSI's recognition at 30 % observed from 1.00 to 0.55-0.64, because a task whose prior is
broad then explains anything. The weight adapts to the rate: when ``dt << tau`` it
is ``dt / (2 tau)``, so a second of motion carries about ``1 / (2 tau)`` samples' worth of
timing evidence at 10, 30 or 100 Hz; when ``dt >> tau`` it is 1 (``tau = 0`` keeps the
untempered posterior exactly). ``t_{j-1}`` is the previous sample with any observed
component; a repeated time carries nothing.

Inside one Gaussian (a mixture component by default, the Kalman filter with
``temper=True``) the timing is a continuous hypothesis and gets the same power:
:func:`temper_timing` raises a sample's likelihood of
the phase and log rate (the weights integrated out) to ``w_j`` and keeps the weights' exact
conditional given them. Without it a component's rate followed a skeleton's correlated
residuals (NuiSI, the dataset authors' protocol: the Kalman filter's error 72-715 cm^2 per
cell, the mixture's 81-173).

``tau`` is learnt from the demonstrations' own timing (:func:`heldout_noise_time`): each
demonstration in turn is held out and streamed at its recorded times into the alpha grid of
a model fitted on the others, and its true phase at 25 / 50 / 75 % of its samples is
checked against the estimate. ``tau`` is the smallest correlation time whose held-out
phases lie within +-2 stds at least :data:`COVERAGE_TARGET` (95 %) of the time: the
promise a reported std makes, kept on data the model has not seen. The held-out log score,
a proper rule, was the choice before (of the correlation times within 2 nats of its best,
the smallest); on the toy tasks it chose 0-0.01 s, whose held-out coverage was 0.87-0.90,
and on 90 new trials per synthetic case the mixture's phase coverage was 0.86-0.93; with
the coverage rule (0.024-0.042 s) it is 0.91-0.97 (``experiments.calibration``). Where no
candidate reaches the target (the alpha prior itself misses some held-out demonstrations,
as on NuiSI's arm input), the score rule decides.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import _compiled_temper
from phasefilter._core.types import FloatArray

#: Correlation times searched by :func:`heldout_noise_time` (s); 0 = independent samples.
TIME_GRID = np.concatenate([[0.0], np.geomspace(0.01, 10.0, 25)])
#: Log-score margin (nats, summed over the held-out checks) within which the smallest
#: correlation time is preferred: the score flattens towards the prior's as ``tau`` grows
#: (on NuiSI it rose by 1-3 nats from 1 s to 10 s, against hundreds from 0 to 0.1 s).
SCORE_TOLERANCE = 2.0
#: Share of held-out checks whose true phase must lie within +-2 stds: the smallest
#: correlation time reaching it is chosen (:func:`heldout_noise_time`).
COVERAGE_TARGET = 0.95
#: Demonstrations held out in turn (evenly spaced when there are more).
MAX_FOLDS = 10
#: Samples of each held-out demonstration streamed (evenly spaced when it has more within
#: the last scored fraction); the timing weights follow the thinned stream's intervals.
MAX_STREAM = 96
#: :func:`temper_timing` leaves a timing covariance alone whose determinant is below this
#: fraction of its diagonal's product (a point hypothesis or a degenerate direction).
SINGULAR = 1e-9
#: Fractions of each held-out demonstration at which its timing is scored.
SCORE_FRACTIONS = (0.25, 0.5, 0.75)


def timing_weight(dt: float, tau: FloatArray) -> FloatArray:
    """``(1 - rho) / (1 + rho)``, ``rho = exp(-dt / tau)``, per correlation time: shape of ``tau``.

    Parameters
    ----------
    dt : float
        Seconds since the previous observed sample (``inf``: none, weight 1).
    tau : array
        Correlation times (s), >= 0 (0: weight 1).
    """
    tau = np.asarray(tau, dtype=np.float64)
    if not np.isfinite(dt):
        return np.ones(tau.shape)
    rho = np.exp(-max(dt, 0.0) / np.where(tau > 0.0, tau, 1.0))
    return np.where(tau > 0.0, (1.0 - rho) / (1.0 + rho), 1.0)


def timing_weights(t: FloatArray, observed: NDArray[np.bool_], tau: float) -> FloatArray:
    """Per sample of a stream its timing weight, 0 where nothing is observed: shape (n,).

    Parameters
    ----------
    t : array, shape (n,)
        Sample times (s), in any order (the weights follow the time order).
    observed : array of bool, shape (n, n_dofs)
        Which components of each sample are observed.
    tau : float
        Correlation time (s), >= 0.
    """
    seen = np.flatnonzero(observed.any(axis=1))
    out = np.zeros(t.shape[0])
    order = seen[np.argsort(t[seen], kind="stable")]  # a batch need not arrive in order
    if order.size:
        out[order] = 1.0
        if tau > 0.0:
            rho = np.exp(-np.diff(t[order]) / tau)
            out[order[1:]] = (1.0 - rho) / (1.0 + rho)
    return out


@dataclass(frozen=True, slots=True)
class EvidenceCount:
    """How much task evidence a stream's samples carry: the power of the task likelihood.

    With residuals correlated over ``tau`` (s), the samples of a stream carry less
    evidence about *which* task than their number says, as they do about the timing. The
    task scores are the log-likelihoods raised to one power for the whole stream, the
    mean timing weight of its intervals (:func:`evidence_power`), so every sample, the
    first too, counts as ``power`` samples (1 before the second sample; 1 when
    ``tau = 0``). At an even frame rate that is the same as weighting every increment
    ``w``, and the most probable task is the untempered one (with an even task prior);
    only how sure it is changes. On NuiSI (the authors' protocol) the untempered mixture
    gave 525 of its 625 wrong frames a probability >= 0.99; with this power none, and of
    its frames at p 0.5-0.9, 93 % were right. Counting the first sample as one whole
    sample (``(1 + sum w) / n``, the first-order autoregression's own count) left 59 % of
    those right: the first sample then outweighs the rest early in the movement.

    The power tempers all of a task's evidence, also what its weight prior says about
    where the person is. How far is chosen on held-out demonstrations
    (:mod:`phasefilter.training.task_time`): two tasks apart only in their level by 3.3
    prior stds, six demonstrations each, held out scored -67.1 untempered and -19.6 at
    0.1 s (new people of one task often looked like the other, sure of it); a person at
    the first task's mean, holding its final pose for 50 s at 100 Hz, then reads 0.67-0.72
    for it, not 1.00. Tempering only the residuals (the evidence less ``1 - power`` times
    the fit at the filtered means) kept 0.9996 there, but on NuiSI it was worse than no
    tempering (the Kalman filter: right 0.73 against 0.86, 754 wrong frames at p >= 0.99
    against 58): what misleads there is the weight prior's word on the first frames.

    Attributes
    ----------
    n : int
        Samples taken (with an observed component, not kept out by a gate).
    weight_sum : float
        Sum of the timing weights of samples 2..n (:func:`timing_weight`).
    """

    n: int = 0
    weight_sum: float = 0.0

    def after(self, dt: float, tau: float) -> EvidenceCount:
        """The count with one more sample, ``dt`` s after the previous one taken."""
        if self.n == 0:
            return EvidenceCount(1, 0.0)
        w = 1.0  # :func:`timing_weight` in scalar form (once per update: 10 us -> 1 us)
        if tau > 0.0 and math.isfinite(dt):
            rho = math.exp(-max(dt, 0.0) / tau)
            w = (1.0 - rho) / (1.0 + rho)
        return EvidenceCount(self.n + 1, self.weight_sum + w)

    @property
    def power(self) -> float:
        """The power of the task likelihood: the intervals' mean weight (1 for n <= 1)."""
        return 1.0 if self.n <= 1 else self.weight_sum / (self.n - 1)


def evidence_power(t: FloatArray, observed: NDArray[np.bool_], tau: float) -> float:
    """:attr:`EvidenceCount.power` of a batch of samples (in any time order).

    Parameters
    ----------
    t : array, shape (n,)
    observed : array of bool, shape (n, n_dofs)
    tau : float
        Correlation time (s), >= 0 (:func:`phasefilter.model.correlation.task_time_of`).
    """
    n = int(observed.any(axis=1).sum())
    if n <= 1:
        return 1.0
    return float((timing_weights(t, observed, tau).sum() - 1.0) / (n - 1))


def keeps_promise(coverage: FloatArray) -> NDArray[np.bool_]:
    """Whether each held-out coverage reaches :data:`COVERAGE_TARGET` (float tolerance)."""
    return np.asarray(coverage) >= COVERAGE_TARGET - 1e-12


def heldout_noise_time(
    n_demos: int,
    timing_of: Callable[[int, float, FloatArray], tuple[FloatArray, FloatArray, float]],
    times: FloatArray = TIME_GRID,
    fractions: Sequence[float] = SCORE_FRACTIONS,
) -> tuple[float, FloatArray, FloatArray]:
    """The correlation time whose held-out timing is best scored, and the evidence for it.

    Parameters
    ----------
    n_demos : int
    timing_of : callable
        ``timing_of(m, fraction, times) -> (phase_mean, phase_std, true_phase)``: the phase
        estimates, arrays shape (n_times,), of demonstration ``m`` after ``fraction`` of its
        samples by a model fitted without it, for each correlation time, and its own phase.
    times : array, shape (n_times,)
        Candidate correlation times (s).
    fractions : sequence of float

    Returns
    -------
    tau : float
        The smallest candidate whose held-out coverage reaches :data:`COVERAGE_TARGET`;
        if none does, the smallest whose summed log score is within
        :data:`SCORE_TOLERANCE` of the best.
    score : array, shape (n_times,)
        Summed Gaussian log density of the true phases.
    coverage : array, shape (n_times,)
        Fraction of held-out checks whose true phase lies within +-2 stds.
    """
    score = np.zeros(times.shape[0])
    inside = np.zeros(times.shape[0])
    n_checks = 0
    for m in range(n_demos):
        for fraction in fractions:
            mean, std, truth = timing_of(m, fraction, times)
            std = np.maximum(std, 1e-6)
            err = (truth - mean) / std
            score += -0.5 * err**2 - np.log(std)
            inside += np.abs(err) <= 2.0
            n_checks += 1
    coverage = inside / max(n_checks, 1)
    honest = np.flatnonzero(keeps_promise(coverage))
    if honest.size:
        return float(times[honest[0]]), score, coverage
    best = int(np.flatnonzero(score >= score.max() - SCORE_TOLERANCE)[0])
    return float(times[best]), score, coverage


def temper_timing(
    prior_mean: FloatArray,
    prior_cov: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    weight: FloatArray,
    n_timing: int = 2,
) -> None:
    """Temper the timing evidence of a Gaussian update, in place: ``p(s) p(y | s)^w`` for s.

    A Gaussian over ``x = [s, v]`` (timing states ``s``, the first ``n_timing``; the rest
    ``v``, the weights) went from ``prior`` to ``mean, cov`` by conditioning on one sample.
    The result has the timing marginal of the prior times the sample's likelihood of the
    timing raised to ``w`` (the weights integrated out), and keeps the exact conditional of
    ``v`` given ``s``: in natural parameters of the timing marginal the update's information
    is scaled by ``w``, and the joint is rebuilt from the updated conditional

        P_s = ((1 - w) P0_s^-1 + w P1_s^-1)^-1,  m_s = P_s ((1 - w) P0_s^-1 m0_s + w P1_s^-1 m1_s)
        mean += G (m_s - m1_s),  cov += G (P_s - P1_s) G^T,  G = P1[:, :s] P1_s^-1

    (exact for a linear Gaussian model, hence for the linearised update of a component). The
    grid tempers its hypotheses' weights the same way and keeps each weight Gaussian exact;
    a component's timing is a continuous hypothesis. ``w = 1`` is the plain update; a
    component whose timing covariance is singular (a point hypothesis, the grid's limit) is
    left as it is.

    Parameters
    ----------
    prior_mean, mean : arrays, shape (B, n)
    prior_cov, cov : arrays, shape (B, n, n)
        ``mean`` and ``cov`` are overwritten.
    weight : array, shape (B,)
        Timing weights in (0, 1] (:func:`timing_weight`).
    n_timing : int
    """
    kernel = _compiled_temper() if n_timing == 2 else None
    arrays = (prior_mean, prior_cov, mean, cov, weight)
    if (
        kernel is not None
        and all(a.dtype == np.float64 and a.flags.c_contiguous for a in arrays)
        and all(a.flags.writeable for a in (mean, cov))
    ):
        kernel(*arrays, SINGULAR)
        return
    reference_temper_timing(*arrays, n_timing)


def reference_temper_timing(
    prior_mean: FloatArray,
    prior_cov: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    weight: FloatArray,
    n_timing: int = 2,
) -> None:
    """The numpy form of :func:`temper_timing` (any ``n_timing``; the compiled one: 2)."""
    s = slice(0, n_timing)
    P0, P1 = prior_cov[:, s, s], cov[:, s, s]
    do = weight < 1.0
    for P in (P0, P1):  # a correlation within 1e-9 of +-1 counts as singular
        do &= np.linalg.det(P) > SINGULAR * np.einsum("bii->bi", P).prod(axis=1)
    if not do.any():
        return
    idx = np.flatnonzero(do)
    w = weight[idx][:, None, None]
    L0, L1 = np.linalg.inv(P0[idx]), np.linalg.inv(P1[idx])
    m0, m1 = prior_mean[idx, s, None], mean[idx, s, None]
    L = (1.0 - w) * L0 + w * L1
    P = np.linalg.inv(L)
    m = P @ ((1.0 - w) * (L0 @ m0) + w * (L1 @ m1))
    G = cov[idx, :, s] @ L1
    mean[idx] += (G @ (m - m1))[..., 0]
    grow = G @ (P - P1[idx]) @ G.transpose(0, 2, 1)
    cov[idx] += 0.5 * (grow + grow.transpose(0, 2, 1))  # exactly symmetric


#: Whether the estimators and batch recognition temper the task evidence by default. On the
#: held-out recognition every library tried scored better tempered (the module docstring);
#: where the untempered answers are right and sure, ``task_time`` is 0 and nothing changes.
DEFAULT_TEMPER_TASKS = True
#: ``info`` key of the chosen time in every model of a fitted library (s).
INFO_KEY = "task_time"


def task_time_of(models: Sequence[Any]) -> float:
    """The task evidence's correlation time of a set of task models (s; 0: untempered).

    The smallest of the models' ``info["task_time"]``: a model fitted on its own, or one
    swapped in from elsewhere, has none and keeps every task's evidence untempered.
    """
    return float(min((float(m.info.get(INFO_KEY, 0.0)) for m in models), default=0.0))


def task_evidence_time(models: Sequence[Any], temper_tasks: bool) -> float:
    """The correlation time (s) the estimators temper the task evidence with.

    :func:`task_time_of`, or 0 with ``temper_tasks=False``, whose evidence power is exactly 1:
    one mechanism, no branch. ``temper_tasks`` is checked by the caller.
    """
    return task_time_of(models) if temper_tasks else 0.0
