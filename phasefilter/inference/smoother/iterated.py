"""The iterated extended Kalman smoother: the same MAP and Laplace posterior, without gtsam.

Gauss-Newton on the factor graph's cost (:mod:`phasefilter.inference.smoother.solve`),
each step solved by a Kalman filter and a Rauch-Tung-Striebel pass over the model
linearised about the previous iterate (Bell, 1994: the iterated extended Kalman smoother
*is* Gauss-Newton on the MAP objective), with a backtracking line search so that every
step lowers the cost. The unknowns are the graph's: the whitened human weights ``eps``
(static, carried in the state) and a phase state ``x_i = (z_i, log zdot_i)`` per sample;
the motion noise is evaluated once at the start values, the robust observations of the
samples that look like outliers at the start are truncated least squares at the gate's
radius (active while their whitened error is inside it), as in the graph. So at
convergence the MAP, the marginals (from the smoother's covariances at the MAP) and the
Laplace evidence (the linearised model's Kalman-filter evidence) equal the graph's; a test
checks it against gtsam.

State per step: ``s_i = [z_i, r_i, eps]`` (``2 + rank``). The RTS gain uses that only the
phase block moves and has noise: ``G = F^-1 (I - Q~ P_pred^-1)``, so each backward step
needs the first two rows of ``P_pred^-1`` and no full inverse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from phasefilter._core.types import FloatArray
from phasefilter.inference.smoother.factors import (
    clipped_log_rate,
    gate_radius,
    motion_whitener,
    observation_terms,
    suspect_samples,
)
from phasefilter.inference.smoother.problem import TaskProblem

#: Stop when a step lowers the cost (``0.5 chi^2``, nats) by less than this, relative or
#: absolute. Gauss-Newton converges only linearly here (the coupling of phase and weights
#: makes the neglected second-order terms matter), so the absolute tolerance is looser
#: than Levenberg-Marquardt's 1e-9 in the gtsam smoother: 1e-5 nats put the MAP within
#: 5e-4 in phase of gtsam's on seeded sessions of the true task.
RELATIVE_TOL = 1e-9
ABSOLUTE_TOL = 1e-5
MAX_ITERATIONS = 200
MAX_HALVINGS = 30


@dataclass(frozen=True, eq=False)
class IteratedSolution:
    """The MAP and the Laplace posterior of one task's graph.

    Attributes
    ----------
    states : array, shape (n_samples, 2)
        ``(z, log zdot)`` at every sample.
    eps : array, shape (rank,)
        Whitened human weights.
    state_cov : array, shape (n_samples, 2, 2)
    cross_eps : array, shape (n_samples, 2, rank)
        ``Cov(x_i, eps)``.
    cov_eps : array, shape (rank, rank)
    cost : float
        The graph's error at the MAP (``0.5 chi^2``, robust terms included).
    log_evidence : float
        Laplace-approximate ``log p(session | task)``.
    iterations : int
        Gauss-Newton steps taken.
    """

    states: FloatArray
    eps: FloatArray
    state_cov: FloatArray
    cross_eps: FloatArray
    cov_eps: FloatArray
    cost: float
    log_evidence: float
    iterations: int

    def __repr__(self) -> str:
        return (
            f"IteratedSolution(n_samples={self.states.shape[0]}, rank={self.eps.size}, "
            f"cost={self.cost:.6g}, log_evidence={self.log_evidence:.6g}, "
            f"iterations={self.iterations})"
        )


class IteratedSmoother:
    """Gauss-Newton by Kalman filter + RTS on one task's graph (see the module docstring).

    Parameters
    ----------
    problem : TaskProblem
    init_states : array, shape (n_samples, 2)
        Start ``(z, log zdot)``; the motion noise is evaluated at its (clipped) log rates and
        the suspect samples are judged there, as in the graph built from the same start.
    init_eps : array, shape (rank,)
    """

    def __init__(self, problem: TaskProblem, init_states: FloatArray, init_eps: FloatArray):
        self.problem = problem
        self.init_states = np.asarray(init_states, dtype=np.float64)
        self.init_eps = np.asarray(init_eps, dtype=np.float64)
        n = problem.t.size
        self.dt = np.diff(problem.t)
        whitener = motion_whitener(
            problem, clipped_log_rate(problem, self.init_states[:-1, 1]), self.dt
        )
        self.whitener = whitener
        self.Q = np.linalg.inv(np.swapaxes(whitener, 1, 2) @ whitener) if n > 1 else whitener
        self.prior_info = np.linalg.inv(problem.prior_cov)
        sample, dof = problem.rows
        self.sample = sample
        self.sigma = np.sqrt(problem.model.noise_var[dof])
        self.starts = np.searchsorted(sample, np.arange(n + 1))  # rows of sample i
        self.suspect = suspect_samples(problem, self.init_states[:, 0], self.init_eps)
        counts = np.diff(self.starts)
        self.radius = np.array(
            [
                gate_radius(int(c), problem.gate) if s else np.inf
                for c, s in zip(counts, self.suspect, strict=True)
            ]
        )

    # ------------------------------------------------------------------ cost
    def _observation(self, states: FloatArray, eps: FloatArray):
        """Whitened errors and Jacobians of every row, and which samples are active."""
        rows = np.arange(self.sample.size)
        e, d_z, d_eps = observation_terms(self.problem, rows, states[self.sample, 0], eps)
        norm2 = np.bincount(self.sample, weights=e**2, minlength=self.problem.t.size)
        active = ~self.suspect | (norm2 < self.radius**2)
        return e, d_z, d_eps, norm2, active

    def cost(self, states: FloatArray, eps: FloatArray) -> float:
        """The graph's error ``0.5 chi^2`` at ``(states, eps)`` (robust terms truncated)."""
        e, _, _, norm2, active = self._observation(states, eps)
        d0 = states[0] - self.problem.prior_mean
        total = 0.5 * eps @ eps + 0.5 * d0 @ self.prior_info @ d0
        if self.dt.size:
            raw = np.stack(
                [
                    states[1:, 0] - states[:-1, 0] - np.exp(states[:-1, 1]) * self.dt,
                    states[1:, 1] - states[:-1, 1],
                ],
                axis=1,
            )
            total += 0.5 * np.sum(np.einsum("sij,sj->si", self.whitener, raw) ** 2)
        truncated = self.suspect & ~active
        total += 0.5 * np.sum(norm2[~truncated]) + 0.5 * np.sum(self.radius[truncated] ** 2)
        return float(total)

    # ------------------------------------------------------- one Gauss-Newton step
    def step(
        self, states: FloatArray, eps: FloatArray, covariances: bool = False
    ) -> tuple[FloatArray, FloatArray, float, tuple | None]:
        """Kalman filter + RTS of the model linearised at ``(states, eps)``.

        Returns the smoothed means (the Gauss-Newton target), the linearised model's log
        evidence (whitened units; observed rows of active samples only) and, if asked,
        ``(state_cov, cross_eps, cov_eps)``.
        """
        n, rank = states.shape[0], eps.size
        dim = 2 + rank
        e, d_z, d_eps, _, active = self._observation(states, eps)
        rate_dt = np.exp(states[:-1, 1]) * self.dt  # F[0, 1] of each step
        m_f = np.empty((n, dim))
        P_f = np.empty((n, dim, dim))
        m_p = np.empty((n, dim))
        P_p = np.empty((n, dim, dim))
        m = np.concatenate([self.problem.prior_mean, np.zeros(rank)])
        P = np.zeros((dim, dim))
        P[:2, :2] = self.problem.prior_cov
        P[2:, 2:] = np.eye(rank)
        loglik = 0.0
        lin = np.concatenate([states, np.broadcast_to(eps, (n, rank))], axis=1)
        for i in range(n):
            m_p[i], P_p[i] = m, P
            m, P = m_p[i], P_p[i]  # the prediction is made in place in the stored arrays
            if i:
                a = rate_dt[i - 1]
                m[0] += a * (1.0 + m[1] - states[i - 1, 1])  # f(x_bar) + F (m - x_bar)
                P[0, :] += a * P[1, :]
                P[:, 0] += a * P[:, 1]
                P[:2, :2] += self.Q[i - 1]
            lo, hi = self.starts[i], self.starts[i + 1]
            if hi > lo and active[i]:
                H = np.zeros((hi - lo, dim))
                H[:, 0] = d_z[lo:hi]
                H[:, 2:] = d_eps[lo:hi]
                nu = -e[lo:hi] - H @ (m - lin[i])
                PHt = P @ H.T
                chol = _cholesky(H @ PHt + np.eye(hi - lo))
                K = dpotrs(chol, PHt.T, lower=1)[0].T
                m = m + K @ nu
                P = P - K @ PHt.T
                P = 0.5 * (P + P.T)
                loglik -= 0.5 * (
                    nu @ dpotrs(chol, nu, lower=1)[0]
                    + 2.0 * np.sum(np.log(np.diag(chol)))
                    + (hi - lo) * np.log(2 * np.pi)
                )
            m_f[i], P_f[i] = m, P
        m_s = m_f.copy()
        P_s = P_f.copy() if covariances else None
        unit = np.zeros((dim, 2))
        unit[0, 0] = unit[1, 1] = 1.0
        for i in range(n - 2, -1, -1):
            a = rate_dt[i]
            rows = dpotrs(_cholesky(P_p[i + 1]), unit, lower=1)[0].T  # P_pred^-1[:2]
            v = m_s[i + 1] - m_p[i + 1]
            g = v.copy()
            g[:2] -= self.Q[i] @ (rows @ v)
            g[0] -= a * g[1]
            m_s[i] = m_f[i] + g
            if P_s is not None:
                D = P_s[i + 1] - P_p[i + 1]
                A = D.copy()
                A[:2] -= self.Q[i] @ (rows @ D)
                B = A.copy()
                B[:, :2] -= (self.Q[i] @ (rows @ A.T)).T
                B[0, :] -= a * B[1, :]
                B[:, 0] -= a * B[:, 1]
                P_s[i] = P_f[i] + B
        cov = None
        if P_s is not None:
            P_s = 0.5 * (P_s + np.swapaxes(P_s, 1, 2))
            cov = (P_s[:, :2, :2], P_s[:, :2, 2:], P_f[-1, 2:, 2:])
        return m_s[:, :2], m_s[-1, 2:], loglik, cov

    # --------------------------------------------------------------- the solve
    def solve(self, max_iterations: int = MAX_ITERATIONS) -> IteratedSolution:
        """Gauss-Newton with a backtracking line search to the MAP, then the posterior there.

        A step is halved until it lowers the cost (at most :data:`MAX_HALVINGS` times); it
        stops when a step lowers the cost by less than the tolerances, or no fraction of it
        lowers it. (Levenberg-Marquardt damping as pseudo-measurements was tried: on 9
        seeded task-sessions it needed more iterations, often the cap of 100.)
        """
        states, eps = self.init_states.copy(), self.init_eps.copy()
        cost = self.cost(states, eps)
        iterations = 0
        for _ in range(max_iterations):
            new_states, new_eps, _, _ = self.step(states, eps)
            d_states, d_eps = new_states - states, new_eps - eps
            fraction, new_cost = 1.0, np.inf
            for _ in range(MAX_HALVINGS):
                trial_states, trial_eps = states + fraction * d_states, eps + fraction * d_eps
                new_cost = self.cost(trial_states, trial_eps)
                if new_cost <= cost:
                    break
                fraction *= 0.5
            if not new_cost <= cost:  # no descent along the step (NaN-safe): at the minimum
                break
            iterations += 1
            decrease = cost - new_cost
            states, eps, cost = trial_states, trial_eps, new_cost
            if decrease < ABSOLUTE_TOL or decrease < RELATIVE_TOL * cost:
                break
        _, _, loglik, (state_cov, cross_eps, cov_eps) = self.step(states, eps, covariances=True)
        return IteratedSolution(
            states,
            eps,
            state_cov,
            cross_eps,
            cov_eps,
            cost,
            self._log_evidence(states, eps, loglik),
            iterations,
        )

    def _log_evidence(self, states: FloatArray, eps: FloatArray, loglik: float) -> float:
        """The Laplace evidence from the linearised model's (whitened) Kalman evidence.

        Active rows: the whitened evidence less ``log sigma`` per row; truncated samples
        count as the graph counts them: their rows' normalisers and a cost of ``r^2 / 2``.
        """
        _, _, _, _, active = self._observation(states, eps)
        row_active = active[self.sample]
        truncated = self.suspect & ~active
        log_sigma = np.log(self.sigma)
        out = loglik - np.sum(log_sigma[row_active])
        out += np.sum(-0.5 * np.log(2 * np.pi) - log_sigma[~row_active])
        out -= 0.5 * np.sum(self.radius[truncated] ** 2)
        return float(out)


def _cholesky(matrix: FloatArray) -> FloatArray:
    """Lower Cholesky factor (LAPACK ``dpotrf``: no Python-side checks on the hot path).

    Raises
    ------
    ValueError
        If ``matrix`` is not positive definite (a degenerate linearisation).
    """
    chol, info = dpotrf(matrix, lower=1, clean=1)
    if info != 0:
        raise ValueError("The linearised smoother met a covariance that is not positive definite")
    return chol
