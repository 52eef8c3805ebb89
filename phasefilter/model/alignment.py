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
regularised fit, not an exact maximiser, so an increase is not guaranteed: each alternation
moves the warps a damped step towards their re-estimates (full, half, a quarter, an eighth:
the first that raises the likelihood), and the loop stops at the first alternation that
fails to raise it by ``tol`` per demonstration, keeping the best model, so the reported
likelihoods never decrease.

Warps: ``g_m`` has a smooth log speed, a combination of ``n_knots`` normalised Gaussian
bases over normalised time (:class:`SmoothWarp`), so ``g_m(0) = 0``, ``g_m(1) = 1``, it is
strictly increasing and has no kinks. Fitted warps are tabulated at ``TABLE_SIZE`` points.

Gauge: the phase of a movement is defined only up to a common re-parametrisation. After
every E-step the warps are composed with the inverse of their mean, so that on average the
phase is the normalised time ``t / D_m``. This keeps the run-time time maps
``z = alpha t / D_nom`` of the grid and the Kalman filter meaningful, and it makes the
"scaled copies of the mean time profile" of SPEC section 9 straight lines: the mean profile
is the identity in this gauge.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from phasefilter._core.linalg import LOG_2PI, cholesky
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_int, check_scalar
from phasefilter.model.demonstration import Demonstration

#: Basis functions of a warp's log speed.
DEFAULT_N_KNOTS = 8
#: Points at which a fitted warp is tabulated (``tau = k / (TABLE_SIZE - 1)``).
TABLE_SIZE = 51
#: Step sizes towards the re-estimated warps tried in turn by one alternation.
STEPS = (1.0, 0.5, 0.25, 0.125)
#: Weight of the penalty pulling each warp towards the identity.
DEFAULT_SMOOTHNESS = 0.1
#: Most alternations.
DEFAULT_MAX_ITER = 8
#: Smallest gain of the training log-likelihood per demonstration that continues the loop.
DEFAULT_TOL = 0.1


class SmoothWarp:
    """Monotone warps ``z = g(tau)`` of [0, 1] onto itself with a smooth log speed.

    ``g(tau) = C(tau) / C(1)`` with ``C(tau) = int_0^tau exp(phi(u)^T theta) du`` and ``phi``
    ``n_knots`` normalised Gaussian bases over [0, 1]: ``g(0) = 0``, ``g(1) = 1``, strictly
    increasing, and ``theta = c 1`` is the identity. Integrals are trapezoids on a fine grid.
    """

    def __init__(self, n_knots: int, n_grid: int = 257) -> None:
        from phasefilter.model.basis import GaussianBasis

        self.n_knots = n_knots
        self.u = np.linspace(0.0, 1.0, n_grid)
        self.phi = GaussianBasis(n_knots)(self.u)  # (U, K)
        self._du = np.diff(self.u)

    def _cumulative(self, f: FloatArray) -> FloatArray:
        """Trapezoidal ``int_0^u f`` along axis 0 (f shape (U,) or (U, K))."""
        mids = 0.5 * (f[1:] + f[:-1]) * (self._du if f.ndim == 1 else self._du[:, None])
        return np.concatenate([np.zeros((1,) + f.shape[1:]), np.cumsum(mids, axis=0)])

    def table(self, theta: FloatArray) -> FloatArray:
        """``g`` on the fine grid ``u``, shape (n_grid,)."""
        f = self.phi @ theta
        C = self._cumulative(np.exp(f - f.max()))
        return C / C[-1]

    def __call__(self, theta: FloatArray, tau: FloatArray) -> FloatArray:
        """``g(tau)``, shape of ``tau``."""
        return np.interp(tau, self.u, self.table(theta))

    def jacobian(self, theta: FloatArray, tau: FloatArray) -> FloatArray:
        """``d g(tau) / d theta``, shape (n_steps, n_knots)."""
        f = self.phi @ theta
        v = np.exp(f - f.max())
        C = self._cumulative(v)
        dC = self._cumulative(self.phi * v[:, None])  # (U, K)
        g = C / C[-1]
        dg = (dC - g[:, None] * dC[-1][None, :]) / C[-1]
        return np.stack([np.interp(tau, self.u, dg[:, k]) for k in range(self.n_knots)], axis=1)


def apply_warp(knots: FloatArray, tau: FloatArray) -> FloatArray:
    """A warp tabulated at ``tau = k / (len(knots) - 1)`` (linear in between)."""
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
    knots : array, shape (n_demos, TABLE_SIZE)
        Each demonstration's warp ``z = g_m(t / D_m)`` tabulated at
        ``tau = k / (TABLE_SIZE - 1)`` (see :func:`apply_warp`).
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


def _fit_warp(
    basis: Any,
    target_w: FloatArray,
    tau: FloatArray,
    dofs: FloatArray,
    scale: FloatArray,
    warp: SmoothWarp,
    smoothness: float,
) -> FloatArray:
    """Warp parameters minimising the scaled distance of ``dofs`` to the mean trajectory.

    ``target_w`` (n_basis, n_dofs) are the mean weights; residuals are divided by each DoF's
    spread ``scale`` and normalised by the number of terms; the penalty
    ``smoothness / K * |theta - mean(theta)|^2`` pulls the warp towards the identity.
    """
    n_knots = warp.n_knots
    norm = 1.0 / np.sqrt(tau.shape[0] * dofs.shape[1])
    reg = np.sqrt(smoothness / n_knots)
    centre = reg * (np.eye(n_knots) - 1.0 / n_knots)

    def residual(theta: FloatArray) -> FloatArray:
        z = warp(theta, tau)
        err = (dofs - basis(z) @ target_w) / scale
        return np.concatenate([err.ravel() * norm, reg * (theta - theta.mean())])

    def jacobian(theta: FloatArray) -> FloatArray:
        z = warp(theta, tau)
        dmean = basis.derivative(z) @ target_w / scale  # (T, D)
        dz = warp.jacobian(theta, tau)  # (T, K)
        J = -(dmean[:, :, None] * dz[:, None, :]).reshape(-1, n_knots) * norm
        return np.vstack([J, centre])

    from scipy import optimize  # lazily: only fitting with alignment needs it

    return optimize.least_squares(
        residual, np.zeros(n_knots), jac=jacobian, method="lm", xtol=1e-6, ftol=1e-8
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
        Basis functions of each warp's log speed (>= 2).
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
        from phasefilter.model.basis import GaussianBasis

        basis = GaussianBasis(20)
    taus = [demo.phase for demo in demos]
    dofs = [demo.dofs for demo in demos]
    n_dofs = dofs[0].shape[1]
    scale = np.concatenate(dofs).std(axis=0) + 1e-12
    grid = np.linspace(0.0, 1.0, TABLE_SIZE)
    warp = SmoothWarp(n_knots)

    def score(phases: list[FloatArray], reg: Any) -> float:
        return sum(
            demo_log_likelihood(basis(z), y, reg.mean, reg.cov, reg.residual_var)
            for z, y in zip(phases, dofs, strict=True)
        )

    phases = list(taus)
    tables = np.tile(grid, (len(demos), 1))
    reg = fit(phases)
    history = [score(phases, reg)]
    stopped = "max_iter"
    for _ in range(max_iter):
        target = reg.mean.reshape(n_dofs, -1).T  # (n_basis, n_dofs)
        new_tables = np.array(
            [
                warp(_fit_warp(basis, target, tau, y, scale, warp, smoothness), grid)
                for tau, y in zip(taus, dofs, strict=True)
            ]
        )
        # gauge: compose with the inverse of the mean warp (phase = normalised time on average)
        mean_table = new_tables.mean(axis=0)
        new_tables = np.array([invert_warp(mean_table, k) for k in new_tables])
        new_tables[:, 0], new_tables[:, -1] = 0.0, 1.0
        # damped step: the largest move towards the re-estimated warps that raises the
        # likelihood (a mix of increasing warps is increasing)
        for step in STEPS:
            trial = (1.0 - step) * tables + step * new_tables
            new_phases = [apply_warp(k, tau) for k, tau in zip(trial, taus, strict=True)]
            new_reg = fit(new_phases)
            ll = score(new_phases, new_reg)
            if ll > history[-1]:
                break
        new_tables = trial
        if ll < history[-1] + tol * len(demos):
            stopped = "converged" if ll >= history[-1] else "no improvement"
            if ll >= history[-1]:
                phases, tables = new_phases, new_tables
                history.append(ll)
            break
        phases, tables, reg = new_phases, new_tables, new_reg
        history.append(ll)
    frozen = []
    for z in phases:
        z = np.array(z, dtype=np.float64)
        z.setflags(write=False)
        frozen.append(z)
    return Alignment(tuple(frozen), tables, tuple(history), len(history) - 1, stopped)


#: Phase bins of a timing profile.
N_PROFILE_BINS = 10


@dataclass(frozen=True, slots=True)
class TimingProfile:
    """How the phase speed of aligned demonstrations evolves (the learnt timing model).

    Attributes
    ----------
    z : array, shape (n_bins,)
        Phase at the bin centres.
    log_speed_mean, log_speed_std : array, shape (n_bins,)
        Mean and standard deviation across demonstrations of ``log(dz / dtau)``, the phase
        speed relative to the demonstration's own average (0 = steady pace).
    rate_noise : float
        Random-walk intensity ``q`` (1/s) of the log phase rate that reproduces the
        demonstrations' changes of speed: the mean over demonstrations and bins of
        ``(Delta log zdot)^2 / Delta t``. It is the Kalman filter's ``rate_noise`` with
        ``rate_noise="learnt"``.
    """

    z: FloatArray
    log_speed_mean: FloatArray
    log_speed_std: FloatArray
    rate_noise: float

    @classmethod
    def from_warps(cls, tables: FloatArray, durations: FloatArray) -> TimingProfile:
        """Profile of warps tabulated as :attr:`Alignment.knots`, durations in seconds."""
        tau = np.linspace(0.0, 1.0, tables.shape[1])
        z = (np.arange(N_PROFILE_BINS) + 0.5) / N_PROFILE_BINS
        profiles, q = [], []
        for table, duration in zip(tables, durations, strict=True):
            speed = np.maximum(np.gradient(table, tau), 1e-9)
            log_speed = np.interp(z, table, np.log(speed))
            t = np.interp(z, table, tau) * duration
            profiles.append(log_speed)
            q.append(np.mean(np.diff(log_speed) ** 2 / np.diff(t)))
        profiles = np.array(profiles)
        return cls(z, profiles.mean(axis=0), profiles.std(axis=0), float(np.mean(q)))

    def __repr__(self) -> str:
        return (
            f"TimingProfile(n_bins={self.z.size}, log_speed_std={self.log_speed_std.mean():.3g} "
            f"(mean over phase), rate_noise={self.rate_noise:.4g} 1/s)"
        )

    def to_info(self) -> dict[str, Any]:
        """JSON-serialisable form (kept in a model's ``info["timing"]``)."""
        return {
            "z": self.z.tolist(),
            "log_speed_mean": self.log_speed_mean.tolist(),
            "log_speed_std": self.log_speed_std.tolist(),
            "rate_noise": self.rate_noise,
        }
