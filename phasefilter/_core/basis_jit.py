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
    dt,
    grid,
    grid_w,
    centres,
    step,
    width,
    clamp,
    rcond,
    out,
):
    """See :func:`phasefilter.inference.timing_forecast.timing_robot_mean`.

    ``dt`` > 0 says the times are equally spaced by it (a node's bases then step in time,
    :func:`_node_rows`); 0: any times, one basis row each.

    A node's conditioned weights are ``mean_r + dz g_0 + dr g_1`` (its offset ``(dz, dr)``
    from the component's mean, ``g`` the gain), so a component's sum over nodes is
    ``A_0 mean_r + A_1 g_0 + A_2 g_1`` with ``A_k = sum_n mass_n {1, dz_n, dr_n} psi_n``,
    each (n_t, N): the nodes' scaled bases, one row of ``psi`` (n_nodes, n_t N) each, are
    summed into the three blocks by one product with their weights (3, n_nodes), then three
    products of (n_t, N) by (N, R) per component.
    """
    C, n_w = mean_r.shape
    N = centres.shape[0]
    R = n_w // N
    shrink, root = row_ratios(step, width)
    n_nodes, n_t = grid.shape[0], t.shape[0]
    coef = np.empty((3, N, R))  # mean, g_0, g_1, basis-major
    psi = np.empty((n_nodes, n_t * N))  # each node's scaled rows
    mix = np.empty((3, n_nodes))  # the nodes' weights in A_0, A_1, A_2: 1, dz, dr
    row, ratio = np.empty(N), np.empty(N)
    # with clamp, a phase at or beyond an end has that end's row: its masses are summed per
    # time (ends[e, i] = sum of mass {1, dz, dr}) and added once per component
    ends = np.zeros((2, n_t, 3))
    end_rows = np.empty((2, N))
    for e in range(2):
        total = basis_row(float(e), centres, step, width, shrink, root, row)
        for j in range(N):
            end_rows[e, j] = row[j] / total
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
        for r in range(R):  # basis-major: the mean and the two gains
            for j in range(N):
                src = r * N + j
                x0, x1 = cross_r[c, 0, src], cross_r[c, 1, src]
                coef[0, j, r] = mean_r[c, src]
                coef[1, j, r] = p00 * x0 + p01 * x1
                coef[2, j, r] = p01 * x0 + p11 * x1
        ends[:] = 0.0
        for n in range(n_nodes):
            g0, g1 = grid[n, 0], grid[n, 1]
            dz = g0 * s00 + g1 * s01
            dr = g0 * s10 + g1 * s11
            rate = np.exp(timing_mean[c, 1] + dr)
            offset = (timing_mean[c, 0] + dz) - rate * t_ref
            mass = weights[c] * grid_w[n]
            node = psi[n].reshape((n_t, N))
            _node_rows(offset, rate, t, dt, mass, dz, dr, centres, step, width, clamp,
                       shrink, root, row, ratio, node, ends)  # fmt: skip
            mix[0, n], mix[1, n], mix[2, n] = 1.0, dz, dr
        blocks = (mix @ psi).reshape((3, n_t, N))
        if clamp:
            for e in range(2):
                for i in range(n_t):
                    if ends[e, i, 0] != 0.0:
                        for k in range(3):
                            m = ends[e, i, k]
                            for j in range(N):
                                blocks[k, i, j] += m * end_rows[e, j]
        out += blocks[0] @ coef[0] + blocks[1] @ coef[1] + blocks[2] @ coef[2]
    return True


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def _node_rows(offset, rate, t, dt, mass, dz, dr, centres, step, width, clamp, shrink, root,
               row, ratio, node, ends):  # fmt: skip
    """One node's bases at every time, scaled by its mass, into ``node`` (n_t, N).

    At equally spaced times (``dt`` > 0) the phase steps by ``delta = rate dt``, and the
    unnormalised basis ``b_j = exp(-(z - c_j)^2 / 2h)`` by the factor
    ``u_j = exp(-(2 (z - c_j) delta + delta^2) / 2h)``, which itself shrinks by
    ``exp(-delta^2 / h)`` a step and grows by ``exp(step delta / h)`` a centre: two
    multiplications a basis instead of a row of its own. A run restarts from an exact row
    (:func:`basis_row`) every ``5 sqrt(h) / delta`` steps (at most 64), so that a basis that
    was negligible at the start of a run stays negligible within it, and at the clamped
    ends, where a row is that of phase 0 or 1: its row of ``node`` is zero and its mass is
    added to ``ends`` (2, n_t, 3) instead.
    """
    N = centres.shape[0]
    n_t = t.shape[0]
    delta = rate * dt
    run = 1
    if dt > 0.0:
        run = max(1, min(64, int(5.0 * np.sqrt(width) / max(delta, 1e-300))))
    shrink_t = np.exp(-(delta * delta) / width)
    grow_j = np.exp(step * delta / width)
    i = 0
    while i < n_t:
        z = offset + rate * t[i]
        if clamp and (z <= 0.0 or z >= 1.0):
            e = 0 if z <= 0.0 else 1
            ends[e, i, 0] += mass
            ends[e, i, 1] += mass * dz
            ends[e, i, 2] += mass * dr
            node[i, :] = 0.0
            i += 1
            continue
        total = basis_row(z, centres, step, width, shrink, root, row)
        scale = mass / total
        for j in range(N):
            node[i, j] = row[j] * scale
        if run == 1:
            i += 1
            continue
        # the first step's factors: u_0 at centre 0, then times exp(step delta / h) a centre
        u = np.exp(-(2.0 * (z - centres[0]) * delta + delta * delta) / (2.0 * width))
        for j in range(N):
            ratio[j] = u
            u *= grow_j
        end = min(n_t, i + run)
        k = i + 1
        while k < end:
            if clamp:
                zk = offset + rate * t[k]
                if zk <= 0.0 or zk >= 1.0:
                    break
            # four partial sums: the row's total without one long chain of additions
            s0 = s1 = s2 = s3 = 0.0
            last = N - N % 4
            for j in range(0, last, 4):
                for q in range(4):
                    row[j + q] *= ratio[j + q]
                    ratio[j + q] *= shrink_t
                s0 += row[j]
                s1 += row[j + 1]
                s2 += row[j + 2]
                s3 += row[j + 3]
            for j in range(last, N):
                row[j] *= ratio[j]
                ratio[j] *= shrink_t
                s0 += row[j]
            scale = mass / ((s0 + s1) + (s2 + s3))
            for j in range(N):
                node[k, j] = row[j] * scale
            k += 1
        i = k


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
