"""The human-robot coupling chosen by held-out forecast error (the weight-update guard).

Conditioning on the observed human moves the robot's forecast through the cross block
``Sigma_RH`` of the weight covariance. Learnt from a handful of demonstrations, that block
can describe the demonstrators rather than the task, and on a new person the conditioned
forecast can be worse than the prior's. The fit therefore scales the cross block by a
coupling ``g`` in [0, 1]:

    Sigma_w = [[Sigma_HH, g Sigma_HR], [g Sigma_RH, Sigma_RR]]

This stays positive definite (a convex combination of ``Sigma_w`` and its block diagonal)
and leaves the human block, so the timing and the task evidence, exactly as they were.
Given human samples with design ``H`` and innovation covariance ``S``, the robot weights are

    mean  mu_R + g Sigma_RH H^T S^-1 (y - H mu_H)
    cov   Sigma_RR - g^2 Sigma_RH H^T S^-1 H Sigma_HR

``g = 1`` gives the paper's conditioned forecast and ``g = 0`` the prior's; in between the
band is wider than the conditioned one. Every estimator conditions exactly on the same
timing whatever ``g`` is, so its robot mean forecast is the same interpolation
``(1 - g) f_0 + g f_1`` of the forecasts at ``g = 0`` and ``g = 1`` (tested).

:func:`heldout_coupling` holds out each demonstration in turn and refits the weight Gaussian
and alpha prior without it. It then runs the default online estimator on the held-out
human samples, as a user would, and forecasts the robot's rest after 30 %, 60 % and 90 % of
the movement at ``g = 0`` and ``g = 1``. Each coupling of :data:`COUPLINGS` is scored by the
mean squared error of its interpolated forecast in the robot DoFs' own units (scaled by
one number, their RMS spread over the demonstrations: give a robot whose DoFs mix units
comparable ones, e.g. radians throughout). The full coupling is kept unless another is
better by more than :data:`TOLERANCE`.

Not the default (``InteractionProMP.fit(coupling=1.0)``): one coupling holds for the whole
movement, and late in it, where the human has shown most of what the robot must answer,
full conditioning is best. Scored at 30 % and 60 % only, the check chose weaker couplings
that made those late forecasts worse; with 90 % scored too it keeps the full coupling on
the simulated tasks and is about neutral on recorded people (the calibration page), so
nothing measured here shows a gain over the paper's default.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.promp import InteractionModel
from phasefilter.training.task_time import spaced

#: The couplings tried, from the prior's forecast (0) to the paper's full conditioning (1).
COUPLINGS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Fractions of each held-out demonstration after which its rest is forecast.
FRACTIONS = (0.3, 0.6, 0.9)
#: Demonstrations held out in turn (evenly spaced when there are more).
MAX_FOLDS = 8
#: Human samples streamed up to the last fraction, and robot samples of the rest scored
#: (each evenly spaced).
MAX_STREAM = 40
MAX_REST = 40
#: Relative margin of mean squared error by which a coupling must beat the full one.
TOLERANCE = 0.01


#: The report's entries when nothing could be held out (the full coupling is kept).
_NOT_CHECKED = {"coupling": 1.0, "heldout_coupling_error": None, "heldout_coupling_checks": 0}


def coupled_cov(cov: FloatArray, n_human_weights: int, coupling: float) -> FloatArray:
    """``cov`` with its human-robot cross blocks scaled by ``coupling``.

    Parameters
    ----------
    cov : array, shape (n, n)
        Weight covariance, human blocks first.
    n_human_weights : int
        ``n_human * n_basis``: where the robot blocks begin.
    coupling : float in [0, 1]

    Returns
    -------
    array, shape (n, n)
        A new array; ``cov`` is not changed.
    """
    out = np.array(cov, dtype=float, copy=True)
    out[:n_human_weights, n_human_weights:] *= coupling
    out[n_human_weights:, :n_human_weights] *= coupling
    return out


def with_coupling(model: InteractionModel, coupling: float) -> InteractionModel:
    """``model`` with the cross blocks of its weight covariance scaled by ``coupling``."""
    n_h = model.n_human * model.n_basis
    return dataclasses.replace(model, cov=coupled_cov(model.cov, n_h, coupling))


def heldout_coupling(
    demos: Sequence[Demonstration], fold_model: Callable[[int], InteractionModel]
) -> tuple[float, dict[str, Any]]:
    """The coupling with the lowest held-out forecast error, and the report.

    Parameters
    ----------
    demos : sequence of Demonstration
        With robot DoFs.
    fold_model : callable
        ``m -> `` the model fitted without demonstration ``m``, at full coupling.

    Returns
    -------
    coupling : float
        1.0 without robot DoFs or with fewer than 3 demonstrations.
    report : dict
        ``coupling``, ``heldout_couplings`` (:data:`COUPLINGS`), ``heldout_coupling_error``
        (the mean held-out squared error of each, in units of the robot DoFs' RMS
        spread) and ``heldout_coupling_checks``
        (the forecasts scored).
    """
    report: dict[str, Any] = {"heldout_couplings": list(COUPLINGS)}
    n_demos = len(demos)
    if n_demos < 3 or demos[0].n_robot == 0:
        return 1.0, {**report, **_NOT_CHECKED}
    spread = _scale(demos)
    held = np.unique(np.linspace(0, n_demos - 1, min(n_demos, MAX_FOLDS)).round().astype(int))
    gains = np.asarray(COUPLINGS)
    total, count = np.zeros(gains.size), 0
    for m in held:
        full = fold_model(int(m))
        for f_full, f_prior, truth in _forecast_pairs(full, with_coupling(full, 0.0), demos[m]):
            d, e = (f_full - f_prior) / spread, (truth - f_prior) / spread
            # ||(1 - g) f0 + g f1 - y||^2 = ||e||^2 - 2 g <d, e> + g^2 ||d||^2
            total += (e**2).mean() - 2.0 * gains * (d * e).mean() + gains**2 * (d**2).mean()
            count += 1
    if count == 0:
        return 1.0, {**report, **_NOT_CHECKED}
    error = total / count
    coupling = float(gains[choose(error)])
    return coupling, {
        **report,
        "coupling": coupling,
        "heldout_coupling_error": error.tolist(),
        "heldout_coupling_checks": count,
    }


def _scale(demos: Sequence[Demonstration]) -> FloatArray:
    """The errors' unit, shape (n_robot,): the RMS over robot DoFs of their spreads.

    One unit for every DoF, so the error is the robot's own (the choice is the same in
    metres or millimetres). Each DoF in units of its own spread would let the DoFs that
    hardly move (a collar, a base joint), whose rest is mostly noise, decide how far the
    human may move the DoFs that do.
    """
    spread = np.concatenate([d.robot for d in demos]).std(axis=0)
    return np.full(spread.size, max(float(np.sqrt(np.mean(spread**2))), 1e-12))


def choose(error: FloatArray, tolerance: float = TOLERANCE) -> int:
    """Index of the coupling kept: the lowest error, if clearly below the full one's.

    ``error[-1]`` is the full coupling's; another wins only if lower by more than
    ``tolerance`` (relative), else the last index.
    """
    best = int(np.argmin(error))
    return best if error[best] < (1.0 - tolerance) * error[-1] else error.size - 1


def _forecast_pairs(
    full: InteractionModel, prior: InteractionModel, demo: Demonstration
) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    """Per fraction, the robot forecasts of the rest at full and zero coupling, and the truth.

    Both estimators see the same samples of ``demo``; their timing is the same, since the
    coupling does not touch the human block.
    """
    from phasefilter.inference import DEFAULT_METHOD
    from phasefilter.inference.online import OnlineFilter
    from phasefilter.model.library import TaskModels

    last = max(FRACTIONS)
    end = max(int(round(last * demo.n_steps)), 2)
    stream = spaced(np.arange(end), MAX_STREAM)
    filters = [OnlineFilter(TaskModels({"task": m}), DEFAULT_METHOD) for m in (full, prior)]
    out, fed = [], 0
    for fraction in FRACTIONS:
        cut = max(int(round(fraction * demo.n_steps)) - 1, 1)
        upto = stream[stream <= cut]
        for j in upto[fed:]:
            for online in filters:
                online.update(demo.t[j], demo.human[j])
        fed = upto.size
        rest = spaced(np.flatnonzero(demo.t > demo.t[upto[-1]]), MAX_REST)
        if rest.size == 0:
            continue
        f_full, f_prior = (online.predict_robot_mean(demo.t[rest]) for online in filters)
        out.append((f_full, f_prior, demo.robot[rest]))
    return out
