"""Phase-aligned learning: every demonstration gets its own monotone phase (SPEC section 9).

``InteractionProMP.fit(demos, phase="aligned")`` alternates

- (E) for each demonstration m, a monotone warp ``z_m = g_m(t / D_m)`` that brings all its
  DoFs closest to the current model's mean trajectory (weighted least squares, each DoF
  scaled by its spread, plus a penalty that pulls the warp towards the identity);
- (M) the usual regularised fit of the weights at the new phases;

and scores each iteration by the *training log-likelihood*: the sum over demonstrations of
``log N(y_m; Psi_m mu, Psi_m Sigma Psi_m^T + Sigma_y)`` over all DoFs and samples at the
demonstration's phases (weights integrated out, :func:`demo_log_likelihood`). The E-step
minimises a surrogate of that likelihood, not the likelihood itself, and the M-step is the
regularised fit, not an exact maximiser, so an increase is not guaranteed: the loop stops at
the first iteration that fails to raise the likelihood by ``tol`` per demonstration and
keeps the best model, so the reported likelihoods never decrease.

Warps: ``g_m`` is piecewise linear through ``n_knots + 1`` knots at ``tau = k / n_knots``,
with positive increments (a softmax), so ``g_m(0) = 0``, ``g_m(1) = 1`` and it is strictly
increasing. The phase of a movement is defined only up to a common re-parametrisation; after
every E-step the warps are composed with the inverse of their mean, so that on average the
phase is the normalised time ``t / D_m`` (the gauge that keeps the run-time time maps
``z = alpha t / D_nom`` of the grid and the Kalman filter meaningful).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from phasefilter._linalg import LOG_2PI, cholesky
from phasefilter._validation import check_int, check_scalar
from phasefilter.demos import Demonstration

FloatArray = NDArray[np.float64]

#: Knot intervals of a demonstration's warp.
DEFAULT_N_KNOTS = 10
#: Weight of the penalty pulling each warp towards the identity.
DEFAULT_SMOOTHNESS = 1.0
#: Most alternations.
DEFAULT_MAX_ITER = 8
#: Smallest gain of the training log-likelihood per demonstration that continues the loop.
DEFAULT_TOL = 0.1


def warp_knots(theta: FloatArray) -> FloatArray:
    """Knot values ``0 = z_0 < z_1 < ... < z_K = 1`` from K unconstrained parameters."""
    inc = np.exp(theta - theta.max())
    return np.concatenate([[0.0], np.cumsum(inc / inc.sum())])


def apply_warp(knots: FloatArray, tau: FloatArray) -> FloatArray:
    """The piecewise-linear warp through ``knots`` at normalised times ``tau`` in [0, 1]."""
    return np.interp(tau, np.linspace(0.0, 1.0, knots.shape[0]), knots)


def invert_warp(knots: FloatArray, z: FloatArray) -> FloatArray:
    """``tau`` with ``apply_warp(knots, tau) == z`` (the warp is strictly increasing)."""
    return np.interp(z, knots, np.linspace(0.0, 1.0, knots.shape[0]))


def demo_log_likelihood(
    psi: FloatArray, dofs: FloatArray, mean: FloatArray, cov: FloatArray, noise_var: FloatArray
) -> float:
    """``log N(vec y; Psi mu, Psi Sigma Psi^T + Sigma_y)`` of one demonstration, weight space.

    Parameters
    ----------
    psi : array, shape (n_steps, n_basis)
        Bases at the demonstration's phases.
    dofs : array, shape (n_steps, n_dofs)
    mean : array, shape (n_dofs * n_basis,)
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
    noise_var : array, shape (n_dofs,)

    Notes
    -----
    With ``Sigma = L L^T`` and the block-diagonal ``Lambda = Psi^T Sigma_y^-1 Psi``, the
    determinant lemma and Woodbury's identity give the (n_steps n_dofs)-dimensional density
    from one factorisation of ``I + L^T Lambda L``, size (n_dofs n_basis).
    """
    n_steps, n_dofs = dofs.shape
    n_basis = psi.shape[1]
    resid = dofs - psi @ mean.reshape(n_dofs, n_basis).T  # (T, D)
    gram = psi.T @ psi
    L = cholesky(0.5 * (cov + cov.T), "weight covariance")
    Lb = L.reshape(n_dofs, n_basis, -1)  # rows of L per DoF block
    inner = np.eye(L.shape[0])
    for d in range(n_dofs):
        inner += Lb[d].T @ (gram @ Lb[d]) / noise_var[d]
    b = ((psi.T @ resid) / noise_var).T.reshape(-1)  # Psi^T R^-1 r, stacked by DoF
    c = L.T @ b
    M = cholesky(0.5 * (inner + inner.T), "alignment likelihood")
    white = np.linalg.solve(M, c)
    quad = float((resid**2 / noise_var).sum() - white @ white)
    logdet = float(n_steps * np.log(noise_var).sum() + 2.0 * np.log(np.diag(M)).sum())
    return -0.5 * (quad + logdet + n_steps * n_dofs * LOG_2PI)


@dataclass(frozen=True, slots=True)
class Alignment:
    """The outcome of phase-aligned learning.

    Attributes
    ----------
    phases : tuple of array, shape (n_steps_m,)
        Each demonstration's phase at its samples, increasing from 0 to 1.
    knots : array, shape (n_demos, n_knots + 1)
        Each demonstration's warp ``z = g_m(t / D_m)`` (knot values at ``tau = k / n_knots``).
    log_likelihood : tuple of float
        Training log-likelihood after each accepted iteration; entry 0 is the linear phase.
    n_iter : int
        Accepted iterations.
    stopped : str
        Why the loop ended ("converged", "no improvement" or "max_iter").
    """

    phases: tuple[FloatArray, ...]
    knots: FloatArray
    log_likelihood: tuple[float, ...]
    n_iter: int
    stopped: str

    def to_info(self) -> dict[str, Any]:
        """JSON-serialisable summary for a model's ``info``."""
        return {
            "log_likelihood": list(self.log_likelihood),
            "n_iter": self.n_iter,
            "stopped": self.stopped,
            "knots": self.knots.tolist(),
        }

    def __repr__(self) -> str:
        ll = ", ".join(f"{v:.1f}" for v in self.log_likelihood)
        return f"Alignment(n_demos={len(self.phases)}, n_iter={self.n_iter}, log_likelihood=[{ll}])"


def _warp_jacobian(theta: FloatArray, tau: FloatArray) -> FloatArray:
    """``d apply_warp(warp_knots(theta), tau) / d theta``, shape (n_steps, n_knots)."""
    n_knots = theta.shape[0]
    p = np.exp(theta - theta.max())
    p /= p.sum()
    dp = np.diag(p) - np.outer(p, p)  # d softmax / d theta
    dknots = np.vstack([np.zeros(n_knots), np.cumsum(dp, axis=0)])  # (K + 1, K)
    pos = np.clip(tau * n_knots, 0.0, n_knots - 1e-12)
    k = np.floor(pos).astype(int)
    u = (pos - k)[:, None]
    return (1.0 - u) * dknots[k] + u * dknots[k + 1]


def _fit_warp(
    basis: Any,
    target_w: FloatArray,
    tau: FloatArray,
    dofs: FloatArray,
    scale: FloatArray,
    theta0: FloatArray,
    smoothness: float,
) -> FloatArray:
    """Warp parameters minimising the scaled distance of ``dofs`` to the mean trajectory.

    ``target_w`` (n_basis, n_dofs) are the mean weights; residuals are divided by each DoF's
    spread ``scale`` and normalised by the number of terms; the penalty
    ``smoothness / K * |theta - mean(theta)|^2`` pulls the warp towards the identity.
    """
    n_knots = theta0.shape[0]
    norm = 1.0 / np.sqrt(tau.shape[0] * dofs.shape[1])
    reg = np.sqrt(smoothness / n_knots)
    centre = reg * (np.eye(n_knots) - 1.0 / n_knots)

    def residual(theta: FloatArray) -> FloatArray:
        z = apply_warp(warp_knots(theta), tau)
        err = (dofs - basis(z) @ target_w) / scale
        return np.concatenate([err.ravel() * norm, reg * (theta - theta.mean())])

    def jacobian(theta: FloatArray) -> FloatArray:
        z = apply_warp(warp_knots(theta), tau)
        dmean = basis.derivative(z) @ target_w / scale  # (T, D)
        dz = _warp_jacobian(theta, tau)  # (T, K)
        J = -(dmean[:, :, None] * dz[:, None, :]).reshape(-1, n_knots) * norm
        return np.vstack([J, centre])

    return optimize.least_squares(
        residual, theta0, jac=jacobian, method="lm", xtol=1e-6, ftol=1e-8
    ).x


def align_demonstrations(
    demos: Sequence[Demonstration],
    fit: Callable[[list[FloatArray]], Any],
    *,
    n_knots: int = DEFAULT_N_KNOTS,
    smoothness: float = DEFAULT_SMOOTHNESS,
    max_iter: int = DEFAULT_MAX_ITER,
    tol: float = DEFAULT_TOL,
    basis: Any = None,
) -> Alignment:
    """Re-estimate every demonstration's phase with the model, alternately (module doc).

    Parameters
    ----------
    demos : sequence of Demonstration
    fit : callable
        ``fit(phases) -> regression`` with attributes ``mean``, ``cov``, ``residual_var``
        (the regularised weight fit at those phases; :meth:`InteractionProMP.fit` passes its
        own).
    n_knots : int
        Knot intervals per warp (>= 2).
    smoothness : float
        Penalty weight pulling each warp towards the identity (>= 0).
    max_iter : int
        Most alternations (>= 0; 0 keeps the linear phase).
    tol : float
        Smallest gain of the training log-likelihood per demonstration to go on (nats).
    basis : GaussianBasis, optional
        The bases (with ``derivative``); default 20 Gaussian bases.

    Returns
    -------
    Alignment
    """
    n_knots = check_int(n_knots, "n_knots", minimum=2)
    smoothness = check_scalar(smoothness, "smoothness", minimum=0.0)
    max_iter = check_int(max_iter, "max_iter", minimum=0)
    tol = check_scalar(tol, "tol", minimum=0.0)
    if basis is None:
        from phasefilter.basis import GaussianBasis

        basis = GaussianBasis(20)
    taus = [demo.phase for demo in demos]
    dofs = [demo.dofs for demo in demos]
    n_dofs = dofs[0].shape[1]
    scale = np.concatenate(dofs).std(axis=0) + 1e-12
    grid = np.linspace(0.0, 1.0, n_knots + 1)

    def score(phases: list[FloatArray], reg: Any) -> float:
        return sum(
            demo_log_likelihood(basis(z), y, reg.mean, reg.cov, reg.residual_var)
            for z, y in zip(phases, dofs, strict=True)
        )

    phases = list(taus)
    knots = np.tile(grid, (len(demos), 1))
    reg = fit(phases)
    history = [score(phases, reg)]
    thetas = [np.zeros(n_knots) for _ in demos]
    stopped = "max_iter"
    for _ in range(max_iter):
        target = reg.mean.reshape(n_dofs, -1).T  # (n_basis, n_dofs)
        new_knots = np.array(
            [
                warp_knots(_fit_warp(basis, target, tau, y, scale, th, smoothness))
                for tau, y, th in zip(taus, dofs, thetas, strict=True)
            ]
        )
        # gauge: compose with the inverse of the mean warp (phase = normalised time on average)
        mean_knots = new_knots.mean(axis=0)
        new_knots = np.array([invert_warp(mean_knots, k) for k in new_knots])
        new_knots[:, 0], new_knots[:, -1] = 0.0, 1.0
        new_phases = [apply_warp(k, tau) for k, tau in zip(new_knots, taus, strict=True)]
        new_reg = fit(new_phases)
        ll = score(new_phases, new_reg)
        if ll < history[-1] + tol * len(demos):
            stopped = "converged" if ll >= history[-1] else "no improvement"
            if ll >= history[-1]:
                phases, knots = new_phases, new_knots
                history.append(ll)
            break
        phases, knots, reg = new_phases, new_knots, new_reg
        thetas = [np.log(np.maximum(np.diff(k), 1e-9)) for k in knots]
        history.append(ll)
    frozen = []
    for z in phases:
        z = np.array(z, dtype=np.float64)
        z.setflags(write=False)
        frozen.append(z)
    return Alignment(tuple(frozen), knots, tuple(history), len(history) - 1, stopped)
