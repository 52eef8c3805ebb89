"""The numba kernels of the bases and of a robot command (imported only when numba is used).

Module-level functions, so that numba's on-disk cache holds them and the calls between them
(a closure's jitted helpers are compiled again in every process): the normalised bases of
:func:`phasefilter._core.kernels.normalised_gaussians` (and with their phase derivative, for the
Gaussian filters' updates), and the robot mean over Gaussian timings
of :func:`phasefilter.inference.timing_forecast.timing_robot_mean` share one basis row.
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def row_ratios(step, width):
    """:func:`basis_row`'s constants: ``shrink = exp(-step^2 / h)`` and its square root."""
    return np.exp(-(step * step) / width), np.exp(-0.5 * (step * step) / width)


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def basis_row(z, centres, step, width, shrink, root, out):
    """The unnormalised bases of one phase into ``out`` (N,); returns their sum.

    Equally spaced centres: from the nearest centre j*, the ratio of neighbouring bases
    changes by the constant factor ``shrink = exp(-step^2 / h)``, so a row takes one exp
    instead of N (``root = sqrt(shrink)``); every value is <= the one at j* (= 1).
    """
    N = centres.shape[0]
    # the nearest centre, clamped before the cast (a far phase must not overflow it)
    nearest = min(max((z - centres[0]) / step + 0.5, 0.0), N - 0.5)
    j0 = min(int(np.floor(nearest)), N - 1)
    d = z - centres[j0]
    out[j0] = 1.0
    total = 1.0
    # the first ratios to the right and left: exp((+-d step - step^2 / 2) / h), their
    # product is shrink, so one exp gives both (bases so narrow that exp(step^2 / 2h)
    # overflows, or a phase far outside the centres, take two)
    right = np.exp(d * step / width) * root
    if root > 1e-150 and 1e-150 < right < 1e150:
        left = shrink / right
    else:
        right = np.exp((d * step - 0.5 * step * step) / width)
        left = np.exp(-(d * step + 0.5 * step * step) / width)
    value, ratio = 1.0, right
    for j in range(j0 + 1, N):
        value *= ratio
        ratio *= shrink
        out[j] = value
        total += value
    value, ratio = 1.0, left
    for j in range(j0 - 1, -1, -1):
        value *= ratio
        ratio *= shrink
        out[j] = value
        total += value
    return total


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def normalised_gaussians(z, centres, step, width, out):
    """See :func:`phasefilter._core.kernels.normalised_gaussians`; ``out`` (n, N) is filled."""
    shrink, root = row_ratios(step, width)
    for i in range(z.shape[0]):
        row = out[i]
        scale = 1.0 / basis_row(z[i], centres, step, width, shrink, root, row)
        for j in range(row.shape[0]):
            row[j] *= scale
    return out


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def gaussians_and_derivative(z, inside, centres, step, width, psi, dpsi):
    """Normalised bases ``psi`` (n, N) and their phase derivative ``dpsi`` (n, N), filled.

    ``dpsi_j = psi_j (g_j - sum_k psi_k g_k)`` with ``g_j = -(z - c_j) / h``, which is
    ``psi_j (c_j - cbar) / h`` with ``cbar = sum_k psi_k c_k``; zero where ``inside`` is False.
    """
    shrink, root = row_ratios(step, width)
    N = centres.shape[0]
    for i in range(z.shape[0]):
        row = psi[i]
        scale = 1.0 / basis_row(z[i], centres, step, width, shrink, root, row)
        mean_centre = 0.0
        for j in range(N):
            row[j] *= scale
            mean_centre += row[j] * centres[j]
        out = dpsi[i]
        if inside[i]:
            for j in range(N):
                out[j] = row[j] * (centres[j] - mean_centre) / width
        else:
            out[:] = 0.0
    return psi


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def sqrt_factor_2x2(a, b, d):
    """``V sqrt(L)`` of the symmetric PSD ``[[a, b], [b, d]]``: its entries (00, 01, 10, 11).

    The eigendecomposition in closed form (negative eigenvalues clipped to 0); a timing
    Gaussian's Gauss-Hermite nodes are ``mean + F g``. The tensor rule is symmetric, so the
    eigenvectors' signs and order do not matter.
    """
    if b == 0.0:
        l0, l1 = a, d
        v00, v10, v01, v11 = 1.0, 0.0, 0.0, 1.0
    else:
        mid, half = 0.5 * (a + d), 0.5 * (a - d)
        rad = np.sqrt(half * half + b * b)
        l0, l1 = mid - rad, mid + rad
        if a >= d:  # the larger eigenvalue's vector, from its better-conditioned row
            x, y = l1 - d, b
        else:
            x, y = b, l1 - a
        norm = np.sqrt(x * x + y * y)
        v01, v11 = x / norm, y / norm
        v00, v10 = -v11, v01
    f0, f1 = np.sqrt(max(l0, 0.0)), np.sqrt(max(l1, 0.0))
    return v00 * f0, v01 * f1, v10 * f0, v11 * f1


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def timing_robot_mean(
    weights,
    timing_mean,
    timing_cov,
    mean_r,
    cross_r,
    t_ref,
    t,
    grid,
    grid_w,
    centres,
    step,
    width,
    clamp,
    rcond,
    out,
):
    """See :func:`phasefilter.inference.timing_forecast.timing_robot_mean`."""
    C, n_w = mean_r.shape
    N = centres.shape[0]
    R = n_w // N
    shrink, root = row_ratios(step, width)
    n_nodes, n_t = grid.shape[0], t.shape[0]
    gain = np.empty((2, n_w))
    # per component the bases of all its nodes and times, (n_t, n_nodes N), and its
    # conditioned weights, (n_nodes N, R): one BLAS product each (faster than fused sums
    # from one step on: 0.058 against 0.060 ms for 1 step, 0.19 against 0.38 ms for 16)
    psi = np.empty((n_t, n_nodes * N))
    cond = np.empty((n_nodes * N, R))
    for c in range(C):
        a = timing_cov[c, 0, 0]
        b = 0.5 * (timing_cov[c, 0, 1] + timing_cov[c, 1, 0])
        d = timing_cov[c, 1, 1]
        s00, s01, s10, s11 = sqrt_factor_2x2(a, b, d)
        # the pseudo-inverse (as phase_map.pinv_symmetric) and the gain's transpose
        trace, det = a + d, a * d - b * b
        if det > rcond * trace * trace:
            p00, p01, p11 = d / det, -b / det, a / det
        elif trace > 0.0:
            p00, p01, p11 = a / trace**2, b / trace**2, d / trace**2
        else:
            p00, p01, p11 = 0.0, 0.0, 0.0
        for j in range(n_w):
            x0, x1 = cross_r[c, 0, j], cross_r[c, 1, j]
            gain[0, j] = p00 * x0 + p01 * x1
            gain[1, j] = p01 * x0 + p11 * x1
        for n in range(n_nodes):
            g0, g1 = grid[n, 0], grid[n, 1]
            dz = g0 * s00 + g1 * s01
            dr = g0 * s10 + g1 * s11
            # the conditioned robot weights, basis-major: rows n N .. (n + 1) N - 1
            base = n * N
            for r in range(R):
                for j in range(N):
                    src = r * N + j
                    cond[base + j, r] = mean_r[c, src] + dz * gain[0, src] + dr * gain[1, src]
            rate = np.exp(timing_mean[c, 1] + dr)
            offset = (timing_mean[c, 0] + dz) - rate * t_ref
            mass = weights[c] * grid_w[n]
            for i in range(n_t):  # this node's normalised bases, scaled by its mass
                z = offset + rate * t[i]
                if clamp:
                    z = min(max(z, 0.0), 1.0)
                row = psi[i, base : base + N]
                scale = mass / basis_row(z, centres, step, width, shrink, root, row)
                for j in range(N):
                    row[j] *= scale
        out += psi @ cond
    return True


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def linearisation_error_one(prior_z, x, offsets, psi0, slope0, noise, centres, step, width,
                            clamp, shrink, root, row):  # fmt: skip
    """One filter's ``sum_d e_d^2 / noise_d`` (see :func:`linearisation_errors`).

    ``x`` (n,) is its updated mean, ``psi0`` (N,) and ``slope0``, ``noise`` (m,) its rows
    at the prior phase ``prior_z``; ``row`` (N,) is scratch.
    """
    N = centres.shape[0]
    z = min(max(x[0], 0.0), 1.0) if clamp else x[0]
    scale = 1.0 / basis_row(z, centres, step, width, shrink, root, row)
    for j in range(N):
        row[j] = row[j] * scale - psi0[j]
    dz = x[0] - prior_z
    total = 0.0
    for d in range(offsets.shape[0]):
        o = offsets[d]
        e = -slope0[d] * dz
        for j in range(N):
            e += row[j] * x[o + j]
        total += e * e / noise[d]
    return total


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def linearisation_errors(prior_z, mean, offsets, psi0, slope0, noise, centres, step, width, clamp):
    """See :func:`phasefilter.inference.kalman.iterated.linearisation_errors`: array (n,).

    Per filter ``sum_d e_d^2 / noise_d`` with ``e_d = (psi(z+) - psi0)^T w+_d - slope0_d
    (z+ - z-)``; ``w+_d`` is read in place from ``mean`` at ``offsets[d]``.
    """
    n = mean.shape[0]
    shrink, root = row_ratios(step, width)
    row = np.empty(centres.shape[0])
    out = np.empty(n)
    for k in range(n):
        out[k] = linearisation_error_one(
            prior_z[k], mean[k], offsets, psi0[k], slope0[k], noise[k], centres, step, width,
            clamp, shrink, root, row,
        )  # fmt: skip
    return out


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def observation_rows(mean, offsets, n_lead, centres, step, width, clamp, h, lead, psi):
    """See :func:`phasefilter.inference.kalman.iterated.observation_rows`; fills the outputs.

    Per filter the bases ``psi`` (N,) at its phase (clamped to [0, 1] with ``clamp``, the
    derivative then zero outside), ``h[d] = psi^T w_d`` and ``lead[d, 0] = dpsi^T w_d`` for
    the weight blocks at ``offsets`` (m,); ``lead`` (B, m, n_lead) beyond column 0 is zero.
    """
    B, m, N = mean.shape[0], offsets.shape[0], centres.shape[0]
    shrink, root = row_ratios(step, width)
    dpsi = np.empty(N)
    for b in range(B):
        z = mean[b, 0]
        inside = True
        if clamp:
            inside = 0.0 <= z <= 1.0
            z = min(max(z, 0.0), 1.0)
        row = psi[b]
        scale = 1.0 / basis_row(z, centres, step, width, shrink, root, row)
        mean_centre = 0.0
        for j in range(N):
            row[j] *= scale
            mean_centre += row[j] * centres[j]
        for j in range(N):
            dpsi[j] = row[j] * (centres[j] - mean_centre) / width if inside else 0.0
        for d in range(m):
            o = offsets[d]
            value, slope = 0.0, 0.0
            for j in range(N):
                w = mean[b, o + j]
                value += row[j] * w
                slope += dpsi[j] * w
            h[b, d] = value
            lead[b, d, 0] = slope
            for col in range(1, n_lead):
                lead[b, d, col] = 0.0
    return True
