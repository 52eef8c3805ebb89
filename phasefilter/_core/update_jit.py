"""The numba kernels of a bank's per-sample step (imported only when numba is used).

Module-level functions, so that numba's on-disk cache holds them and the calls between
them. Per Gaussian of a bank over ``[z, log zdot, w]`` (shapes and structure:
:func:`phasefilter._core.kernels.structured_update`):

- :func:`predict_one`: the EKF time update (:mod:`phasefilter._core.timing_jit`);
- :func:`measure_one`: the Kalman update on one sample's structured rows;
- :func:`temper_one`: the tempering of the timing evidence
  (:func:`phasefilter.model.correlation.temper_timing`).

:func:`structured_kernel` and :func:`temper_kernel` run one of them over a stack;
:func:`step_kernel` runs all three per Gaussian in one pass (the mixture's sample step): the
predicted covariance lives only in a scratch matrix, so a stack of (B, n, n) covariances is
read once and written once instead of three times. Each step is the same arithmetic in the
same order as the separate kernels, so the fused step equals them to the bit.
"""

import numba
import numpy as np

from phasefilter._core.basis_jit import linearisation_error_one, row_ratios
from phasefilter._core.linalg import LOG_2PI

_JIT = {"cache": True, "nogil": True, "fastmath": False, "boundscheck": False}


@numba.njit(**_JIT)
def predict_one(C, P, log_rate, q, dt, cap):
    """``P = F C F^T + Q`` for one Gaussian over ``dt`` seconds, log rate variance capped.

    ``F = [[1, e dt], [0, 1]]`` on the timing block (``e = exp(log_rate)``), ``Q`` the log
    rate's random walk (``q e^2 dt^3 / 3``, ``q e dt^2 / 2``, ``q dt``); then the log rate's
    row and column scaled so its variance is at most ``cap`` (a congruence). ``C`` and ``P``
    are (n, n) and must not alias. Returns ``e dt``, the phase's increment.
    """
    n = C.shape[0]
    e = np.exp(log_rate)
    rd = e * dt
    # rows: R = F P (row 0 gains rd times row 1); columns: R F^T (column 0 likewise)
    for j in range(n):
        P[0, j] = C[0, j] + rd * C[1, j]
    for i in range(1, n):
        for j in range(n):
            P[i, j] = C[i, j]
    for i in range(n):
        P[i, 0] = P[i, 0] + rd * P[i, 1]
    P[0, 0] += q * e * e * dt**3 / 3.0
    P[0, 1] += q * e * dt**2 / 2.0
    P[1, 0] += q * e * dt**2 / 2.0
    P[1, 1] += q * dt
    var = P[1, 1]
    if var > cap:
        s = np.sqrt(cap / var)
        for j in range(n):
            P[1, j] *= s
        for i in range(n):
            P[i, 1] *= s
    return rd


@numba.njit(**_JIT)
def measure_one(C, x, lead, p, offsets, residual, r_diag, out_x, D, HC, S, chol, U, white, zero):
    """One Kalman update of the Gaussian ``(x, C)`` into ``(out_x, D)`` (must not alias).

    ``lead`` (m, L) and ``p`` (N,) are its observation rows' dense part and basis row,
    ``residual`` and ``r_diag`` (m,); ``HC``, ``U`` (m, n), ``S``, ``chol`` (m, m),
    ``white`` (m,) and ``zero`` (n,) are scratch. Returns (ok, log-likelihood, ``d^2``);
    not ok: the innovation covariance is not positive definite.
    """
    n = C.shape[0]
    m = offsets.shape[0]
    L = lead.shape[1]
    N = p.shape[0]
    # HC[r] = lead[r] @ C[:L] + p @ C[offset_r : offset_r + N]
    for r in range(m):
        row = HC[r]
        row[:] = 0.0
        for l in range(L):
            a = lead[r, l]
            if a != 0.0:
                src = C[l]
                for j in range(n):
                    row[j] += a * src[j]
        o = offsets[r]
        for i in range(N):
            a = p[i]
            src = C[o + i]
            for j in range(n):
                row[j] += a * src[j]
    # S = HC H^T + R
    for r in range(m):
        for s in range(m):
            acc = 0.0
            for l in range(L):
                acc += HC[r, l] * lead[s, l]
            o = offsets[s]
            for i in range(N):
                acc += HC[r, o + i] * p[i]
            S[r, s] = acc
        S[r, r] += r_diag[r]
    # Cholesky of the (m, m) innovation covariance
    half_logdet = 0.0
    for r in range(m):
        for s in range(r + 1):
            acc = 0.5 * (S[r, s] + S[s, r])
            for k in range(s):
                acc -= chol[r, k] * chol[s, k]
            if r == s:
                if not acc > 0.0:
                    return False, 0.0, 0.0
                chol[r, r] = np.sqrt(acc)
                half_logdet += np.log(chol[r, r])
            else:
                chol[r, s] = acc / chol[s, s]
    # forward substitution: U = chol^-1 HC, white = chol^-1 residual
    quad = 0.0
    for r in range(m):
        w = residual[r]
        for k in range(r):
            w -= chol[r, k] * white[k]
        white[r] = w / chol[r, r]
        quad += white[r] * white[r]
        for j in range(n):
            acc = HC[r, j]
            for k in range(r):
                acc -= chol[r, k] * U[k, j]
            U[r, j] = acc / chol[r, r]
    for j in range(n):
        acc = x[j]
        for r in range(m):
            acc += U[r, j] * white[r]
        out_x[j] = acc
    # C - U^T U in one pass over the rows, three rows of U at a time (more rows continue
    # in place); (i, j) and (j, i) subtract the same products in the same order, so the
    # result is exactly symmetric
    for r0 in range(0, m, 3):
        u0 = U[r0]
        u1 = U[r0 + 1] if r0 + 1 < m else zero
        u2 = U[r0 + 2] if r0 + 2 < m else zero
        for i in range(n):
            a0, a1, a2 = u0[i], u1[i], u2[i]
            src = C[i] if r0 == 0 else D[i]
            dst = D[i]
            for j in range(n):
                dst[j] = src[j] - a0 * u0[j] - a1 * u1[j] - a2 * u2[j]
    return True, -0.5 * quad - half_logdet - 0.5 * m * LOG_2PI, quad


@numba.njit(**_JIT)
def temper_one(m00, m01, a0, b0, c0, x, C, w, singular, G):
    """Temper one update's timing evidence by ``w``, in place on ``(x, C)``.

    ``(m00, m01)`` and ``[[a0, b0], [b0, c0]]`` are the timing marginal before the update,
    ``(x, C)`` the Gaussian after it; ``G`` (2, n) is scratch. Closed-form 2 x 2 inverses,
    and the rank-2 correction written row by row in a form symmetric to the bit. A weight
    >= 1 or a singular timing block leaves the Gaussian as it is.
    """
    if not w < 1.0:
        return
    n = C.shape[0]
    a1, b1, c1 = C[0, 0], C[0, 1], C[1, 1]
    det0, det1 = a0 * c0 - b0 * b0, a1 * c1 - b1 * b1
    if not (det0 > singular * a0 * c0 and det1 > singular * a1 * c1):
        return
    # information of the timing marginal before (0) and after (1) the plain update
    i0a, i0b, i0c = c0 / det0, -b0 / det0, a0 / det0
    i1a, i1b, i1c = c1 / det1, -b1 / det1, a1 / det1
    la = (1.0 - w) * i0a + w * i1a
    lb = (1.0 - w) * i0b + w * i1b
    lc = (1.0 - w) * i0c + w * i1c
    m10, m11 = x[0], x[1]
    e0 = (1.0 - w) * (i0a * m00 + i0b * m01) + w * (i1a * m10 + i1b * m11)
    e1 = (1.0 - w) * (i0b * m00 + i0c * m01) + w * (i1b * m10 + i1c * m11)
    det = la * lc - lb * lb
    pa, pb, pc = lc / det, -lb / det, la / det
    d0 = pa * e0 + pb * e1 - m10
    d1 = pb * e0 + pc * e1 - m11
    da, db, dc = pa - a1, pb - b1, pc - c1
    for i in range(n):
        G[0, i] = C[i, 0] * i1a + C[i, 1] * i1b
        G[1, i] = C[i, 0] * i1b + C[i, 1] * i1c
    g0, g1 = G[0], G[1]
    for i in range(n):
        x[i] += g0[i] * d0 + g1[i] * d1
        gi0, gi1 = g0[i], g1[i]
        row = C[i]
        # row by row (contiguous); each term is symmetric in (i, j) to the bit (products
        # and sums commute exactly), so the result stays exactly symmetric
        for j in range(n):
            cross = gi0 * g1[j] + gi1 * g0[j]
            row[j] += da * (gi0 * g0[j]) + db * cross + dc * (gi1 * g1[j])


@numba.njit(**_JIT)
def structured_kernel(
    mean, cov, source, lead, psi, offsets, residual, r_diag, out_mean, out_cov, loglik, d2
):
    """:func:`measure_one` of every row ``b`` from the input's Gaussian ``source[b]``."""
    n = mean.shape[1]
    m = offsets.shape[0]
    HC, U = np.empty((m, n)), np.empty((m, n))
    S, chol = np.empty((m, m)), np.zeros((m, m))
    white, zero = np.empty(m), np.zeros(n)
    for b in range(source.shape[0]):
        c = source[b]
        ok, loglik[b], d2[b] = measure_one(
            cov[c], mean[c], lead[b], psi[b], offsets, residual[b], r_diag[b],
            out_mean[b], out_cov[b], HC, S, chol, U, white, zero,
        )  # fmt: skip
        if not ok:
            return False
    return True


@numba.njit(**_JIT)
def temper_kernel(prior_mean, prior_cov, mean, cov, weight, singular):
    """:func:`temper_one` of every Gaussian of the stack (2-D timing), in place."""
    G = np.empty((2, mean.shape[1]))
    for b in range(mean.shape[0]):
        P = prior_cov[b]
        temper_one(
            prior_mean[b, 0], prior_mean[b, 1], P[0, 0], P[0, 1], P[1, 1],
            mean[b], cov[b], weight[b], singular, G,
        )  # fmt: skip
    return True


@numba.njit(**_JIT)
def step_kernel(
    mean, cov, cov_new, dt, rate_noise, rate_cap, lead, psi, offsets, residual, r_diag,
    weight, singular, centres, spacing, width, clamp, out_mean, out_cov, plain_mean, loglik,
    d2, errors,
):  # fmt: skip
    """Per Gaussian: :func:`predict_one` by ``dt[b]``, :func:`measure_one`, :func:`temper_one`.

    ``mean`` is the stack *predicted* (its phases moved on: observation rows and residuals
    are taken there), ``cov`` then ``cov_new`` the covariances *before* the time update
    (Gaussian ``b`` reads ``cov[b]``, or ``cov_new[b - len(cov)]`` past its end: the rows a
    spawn appended, not copied onto the others first); ``weight`` the
    timing weights (>= 1: no tempering); ``plain_mean`` gets the means before the tempering
    and ``errors`` their linearisation errors (the bases' ``centres``, ``spacing``, ``width``
    and ``clamp``; :func:`phasefilter._core.basis_jit.linearisation_errors`' arithmetic).
    Returns False where an innovation covariance is
    not positive definite (the caller's numpy path then raises its clear error).
    """
    n = mean.shape[1]
    m = offsets.shape[0]
    P = np.empty((n, n))
    HC, U = np.empty((m, n)), np.empty((m, n))
    S, chol = np.empty((m, m)), np.zeros((m, m))
    white, zero = np.empty(m), np.zeros(n)
    G = np.empty((2, n))
    N = centres.shape[0]
    shrink, root = row_ratios(spacing, width)
    row = np.empty(N)
    n_old = cov.shape[0]
    for b in range(mean.shape[0]):
        C = cov[b] if b < n_old else cov_new[b - n_old]
        predict_one(C, P, mean[b, 1], rate_noise[b], dt[b], rate_cap[b])
        ok, loglik[b], d2[b] = measure_one(
            P, mean[b], lead[b], psi[b], offsets, residual[b], r_diag[b],
            out_mean[b], out_cov[b], HC, S, chol, U, white, zero,
        )  # fmt: skip
        if not ok:
            return False
        plain_mean[b] = out_mean[b]
        # the plain update's linearisation error: sum_d e_d^2 / noise_d
        errors[b] = linearisation_error_one(
            mean[b, 0], plain_mean[b], offsets, psi[b], lead[b, :, 0], r_diag[b], centres,
            spacing, width, clamp, shrink, root, row,
        )  # fmt: skip
        temper_one(
            mean[b, 0], mean[b, 1], P[0, 0], P[0, 1], P[1, 1],
            out_mean[b], out_cov[b], weight[b], singular, G,
        )  # fmt: skip
    return True


@numba.njit(**_JIT)
def predicted_means(mean, dt):
    """A copy of the means with each phase moved on: ``z += exp(log zdot) dt[b]``.

    The same arithmetic as :func:`predict_one`'s increment, so a mean predicted here and
    one moved by the time update agree to the bit.
    """
    out = mean.copy()
    for b in range(mean.shape[0]):
        out[b, 0] += np.exp(mean[b, 1]) * dt[b]
    return out
