"""What one task's factor graph is made of, as plain arrays (no gtsam objects).

The variables (``gtsam`` is imported only when a graph is built, :func:`gtsam_module`):

- ``eps`` (key ``w0``): the human weights, whitened, ``w_H = mu_H + L eps`` with
  ``L L^T = Sigma_HH`` from an eigendecomposition (directions of zero prior variance are
  dropped, so a rank-deficient covariance cannot give a silently wrong MAP) and a unit
  Gaussian prior on ``eps``. The robot weights are recovered exactly from ``w_H``.
- ``timing="variable"``: a phase state ``x_i = (z_i, log zdot_i)`` per sample (keys
  ``x0, x1, ..``), the Kalman filter's process model between consecutive samples
  (:func:`phasefilter.inference.kalman.bank.transition`; the noise of
  :func:`~phasefilter.inference.kalman.bank.process_noise` with ``dt`` floored at
  :data:`DT_FLOOR`, evaluated once at the initial estimate) and the filter's prior
  predicted to the first sample.
- ``timing="constant"``: the paper's model, one temporal scaling ``alpha`` (key ``a0``)
  with the model's ``N(alpha_mean, alpha_std^2)`` prior and ``z_i = alpha t_i / D_nom``; with
  ``alpha=`` given it is known and the graph is linear in ``eps``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.inference.kalman.bank import KalmanBank
from phasefilter.inference.robust import DEFAULT_GATE, check_gate
from phasefilter.model.promp import InteractionModel

RANK_TOL = 1e-10  # relative eigenvalue below which a prior direction counts as zero

#: The smoother's default prior std of the phase at t = 0 (the online filters' is 0.02). A
#: recorded clock often starts before the movement; smoothing, which relinearises the whole
#: session, can carry a wide onset prior that a causal Kalman filter cannot (there it made
#: things worse). Measured on 12 streaming sessions (experiments/smoothing.py, half with the
#: clock started 0.3-0.6 s early): phase +-2 std coverage 0.85 with 0.02 (0.79 on the early
#: ones, misses during the rest and after it), 0.964 with 0.1 and 0.962 with 0.25 (0.93
#: on the clean ones with either).
SMOOTHER_ONSET_STD = 0.25


def gtsam_module() -> Any:
    """``gtsam``, imported on first use, or an ImportError naming the extra to install."""
    try:
        import gtsam
    except ImportError as exc:  # pragma: no cover - gtsam is in [all]
        raise ImportError(
            "Smoothing needs gtsam: pip install 'phasefilter[smooth]' (or '[all]')"
        ) from exc
    return gtsam


@dataclass(frozen=True, eq=False)
class TaskProblem:
    """Everything one task's graph needs, as plain arrays (no gtsam objects).

    Attributes
    ----------
    model : InteractionModel
    t : array, shape (n_samples,)
        Seconds since onset.
    y : array, shape (n_samples, n_human), NaN = not seen
    factor : array, shape (n_human * n_basis, rank)
        ``L`` with ``L L^T = Sigma_HH``.
    prior_mean, prior_cov : arrays, shapes (2,) and (2, 2)
        Prior of the first phase state ``(z, log zdot)`` at ``t[0]`` (variable timing).
    rate_noise : float
        ``q`` of the log rate (1/s).
    gate : float
        Tail probability of the outlier gate (:mod:`phasefilter.inference.robust`): a
        sample's observation is then a robust factor (gtsam's truncated least squares at the
        chi-square quantile of this tail: an outlier gets zero weight), 0 a Gaussian one.
    """

    model: InteractionModel
    t: FloatArray
    y: FloatArray
    factor: FloatArray
    prior_mean: FloatArray
    prior_cov: FloatArray
    rate_noise: float
    gate: float = 0.0
    rows: tuple[FloatArray, FloatArray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        sample, dof = np.nonzero(~np.isnan(self.y))
        object.__setattr__(self, "rows", (sample, dof))

    @property
    def rank(self) -> int:
        """Dimension of ``eps``."""
        return int(self.factor.shape[1])

    @property
    def n_observed(self) -> int:
        """Observed scalar components."""
        return int(self.rows[0].size)

    def weights_h(self, eps: FloatArray) -> FloatArray:
        """``w_H = mu_H + L eps``, shape (n_human * n_basis,)."""
        return self.model.mean[: self.factor.shape[0]] + self.factor @ eps

    def eps_of(self, w_h: FloatArray) -> FloatArray:
        """Least-squares ``eps`` with ``mu_H + L eps`` closest to ``w_h``."""
        return np.linalg.lstsq(self.factor, w_h - self.model.mean[: self.factor.shape[0]])[0]

    def log_normalizer(self) -> float:
        """Sum of ``-0.5 log det(2 pi C)`` of the observation noise of every observed row."""
        var = self.model.noise_var[self.rows[1]]
        return float(-0.5 * np.sum(np.log(2 * np.pi * var)))


def whitening_factor(cov: FloatArray) -> FloatArray:
    """``L`` (n, rank) with ``L L^T = cov`` from the eigenvalues above ``RANK_TOL`` * max."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    keep = vals > RANK_TOL * max(float(vals.max()), 0.0)
    return vecs[:, keep] * np.sqrt(vals[keep])


def make_problem(
    model: InteractionModel,
    t: FloatArray,
    y: FloatArray,
    onset_std: float | None = None,
    rate_noise: float | None = None,
    rate_std: float | None = None,
    gate: float | None = DEFAULT_GATE,
    temper: bool = True,
) -> TaskProblem:
    """The graph data of one task; the phase prior, ``q`` and the gate are the Kalman filter's.

    But for the onset: ``onset_std`` defaults to :data:`SMOOTHER_ONSET_STD`, not the
    filter's 0.02. ``temper`` is the forward filter's option only: the graph keeps every
    sample's full likelihood (its timing is one joint optimum, not a recursion that
    follows the residuals sample by sample).
    """
    del temper
    onset_std = SMOOTHER_ONSET_STD if onset_std is None else onset_std
    options = {"rate_noise": rate_noise} if rate_noise is not None else {}
    bank = KalmanBank((model,), onset_std=onset_std, rate_std=rate_std, **options)
    state = bank.propagate(bank.init(), float(t[0]) if t.size else 0.0)
    n_h = model.n_human_weights
    return TaskProblem(
        model,
        t,
        y,
        whitening_factor(model.cov[:n_h, :n_h]),
        state.mean[0, :2].copy(),
        state.cov[0, :2, :2].copy(),
        float(bank.rate_noise[0]),
        check_gate(gate),
    )


#: ``tasks="likely"`` smooths the tasks with at least this forward probability at the end.
LIKELY = 1e-6


@dataclass(frozen=True, eq=False)
class Graph:
    """A task's factor graph with its initial values and bookkeeping (gtsam objects)."""

    problem: TaskProblem
    timing: str
    graph: Any
    initial: Any
    log_normalizer: float
    alpha: float | None
