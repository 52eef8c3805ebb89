"""The robot mean over a stack of Gaussian timings in one compiled pass (numba), and its numpy form.

The Kalman filter and the Gaussian-sum estimator predict over their timing belief: each
component's Gaussian timing ``s = (z, log zdot)`` is integrated on an ``order`` x ``order``
Gauss-Hermite rule, the robot weights conditioned on each node,

    w_R | s_n = mean_r + (s_n - mean_s) P_ss^+ Cov(s, w_R),

and the robot mean at time ``t`` is ``sum_c pi_c sum_n omega_n psi(z_n(t)) w_R | s_n``, with
``z_n(t) = z_n + zdot_n (t - t_ref)``. numpy does that in a dozen small calls (nodes, gains,
conditioned means, the bases of every node and time, one product), most of a robot command's
cost at every control step; :func:`timing_robot_mean` does it in one pass over components,
nodes and times with no temporaries beyond one basis row. The numpy composition
(``compiled=False``) is the reference the tests hold it to, and what runs without numba or
with ``PHASEFILTER_KERNELS=numpy``.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._kernels import _numba, writable
from phasefilter._linalg import mixture_robot_mean
from phasefilter.model.basis import GaussianBasis
from phasefilter.model.phase_map import (
    PINV_RCOND,
    _gauss_hermite_grid,
    condition_on_nodes,
    gauss_hermite_points,
    gauss_hermite_weights,
)

FloatArray = NDArray[np.float64]

#: The Gauss-Hermite order of :meth:`PhaseMap.from_gaussian` (a lone Gaussian's timing).
MAP_ORDER = 5
#: Horizons up to this many query times take the compiled pass; longer ones the numpy form,
#: whose bases and one BLAS product cost less per step once its fixed cost (a dozen small
#: numpy calls, most of a one-step command) is spread over them. Measured on a toy-task
#: mixture state of 13 components (one BLAS thread, beside another job): 1 step 0.04
#: against 0.38 ms, 16 steps 0.45 against 0.68 ms, 32 steps even (0.86 / 0.83 ms).
COMPILED_STEPS = 16


def timing_robot_mean(
    weights: FloatArray,
    timing_mean: FloatArray,
    timing_cov: FloatArray,
    mean_r: FloatArray,
    cross_r: FloatArray,
    t_ref: float,
    t: FloatArray,
    basis: GaussianBasis,
    order: int,
    compiled: bool | None = None,
) -> FloatArray:
    """Robot mean over C Gaussian timings, shape (n_t, n_robot).

    Up to :data:`COMPILED_STEPS` query times (a robot command) in the compiled pass, more in
    the numpy form; the two agree to rounding (tested).

    Parameters
    ----------
    weights : array, shape (C,)
        The components' probabilities (summing to one).
    timing_mean : array, shape (C, 2)
    timing_cov : array, shape (C, 2, 2)
        Each component's Gaussian over ``(z, log zdot)`` at ``t_ref`` (singular allowed).
    mean_r : array, shape (C, n_robot * n_basis)
        Each component's robot weight mean.
    cross_r : array, shape (C, 2, n_robot * n_basis)
        ``Cov(timing, w_R)`` of each component.
    t_ref : float
        The time of the timings (s since onset).
    t : array, shape (n_t,)
        Query times (s).
    basis : GaussianBasis
    order : int
        Gauss-Hermite nodes per timing axis.
    compiled : bool, optional
        Force the compiled pass (True; numba must be there) or the numpy form (False);
        default: by the horizon, as above.
    """
    grid, grid_w = _rule(order)
    kernel = None if compiled is False else _compiled()
    if compiled is None and t.shape[0] > COMPILED_STEPS:
        kernel = None
    elif compiled and kernel is None:
        raise RuntimeError("the compiled timing kernel needs numba (PHASEFILTER_KERNELS=numba)")
    n_robot = mean_r.shape[-1] // basis.n_basis
    if kernel is None:  # the numpy form: nodes, conditioned means, bases, one product
        nodes = gauss_hermite_points(timing_mean, timing_cov, order)  # (C, n, 2)
        means, _ = condition_on_nodes(mean_r, None, timing_mean, timing_cov, cross_r, nodes)
        rates = np.exp(nodes[..., 1])
        offsets = nodes[..., 0] - rates * t_ref
        phases = offsets.reshape(-1)[:, None] + rates.reshape(-1)[:, None] * t[None, :]
        w = (weights[:, None] * grid_w[None, :]).reshape(-1)
        blocks = means.reshape(-1, n_robot, basis.n_basis)
        return mixture_robot_mean(w, basis, phases, blocks)
    out = np.zeros((t.shape[0], n_robot))
    kernel(
        writable(weights),
        writable(timing_mean),
        writable(timing_cov),
        writable(mean_r),
        writable(cross_r),
        float(t_ref),
        writable(t),
        grid,
        grid_w,
        _centres(basis),
        float(basis.centres[1] - basis.centres[0]),
        float(basis.width),
        basis.outside == "clamp",
        PINV_RCOND,
        out,
    )
    return out


@functools.cache
def _rule(order: int) -> tuple[FloatArray, FloatArray]:
    """The standard nodes (order**2, 2) and weights (order**2,), writable for the kernel."""
    return np.array(_gauss_hermite_grid(order)), np.array(gauss_hermite_weights(order))


@functools.cache
def _centres(basis: GaussianBasis) -> FloatArray:
    """The basis' centres as a writable copy (the basis holds them read-only)."""
    return np.array(basis.centres)


@functools.cache
def _compiled() -> Any:
    """The numba kernel, or None when numba is missing or switched off."""
    numba = _numba()
    if numba is None:
        return None

    @numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
    def kernel(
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
        C, n_w = mean_r.shape
        N = centres.shape[0]
        R = n_w // N
        shrink = np.exp(-(step * step) / width)
        psi = np.empty(N)
        acc = np.empty(R)
        gain = np.empty((2, n_w))
        cond = np.empty(n_w)
        for c in range(C):
            a = timing_cov[c, 0, 0]
            b = 0.5 * (timing_cov[c, 0, 1] + timing_cov[c, 1, 0])
            d = timing_cov[c, 1, 1]
            # eigendecomposition of the symmetric 2 x 2 (the nodes' square-root factor);
            # the tensor rule is symmetric, so eigenvector signs and order do not matter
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
            for n in range(grid.shape[0]):
                g0, g1 = grid[n, 0], grid[n, 1]
                dz = g0 * v00 * f0 + g1 * v01 * f1
                dr = g0 * v10 * f0 + g1 * v11 * f1
                # the conditioned robot weights, basis-major (cond[j * R + r]) for the sums
                for r in range(R):
                    for j in range(N):
                        src = r * N + j
                        cond[j * R + r] = mean_r[c, src] + dz * gain[0, src] + dr * gain[1, src]
                rate = np.exp(timing_mean[c, 1] + dr)
                offset = (timing_mean[c, 0] + dz) - rate * t_ref
                mass = weights[c] * grid_w[n]
                for i in range(t.shape[0]):
                    z = offset + rate * t[i]
                    if clamp:
                        z = min(max(z, 0.0), 1.0)
                    # normalised bases from the nearest centre out (as _kernels' basis)
                    nearest = min(max((z - centres[0]) / step + 0.5, 0.0), N - 0.5)
                    j0 = min(int(np.floor(nearest)), N - 1)
                    e = z - centres[j0]
                    psi[j0] = 1.0
                    total = 1.0
                    value, ratio = 1.0, np.exp((e * step - 0.5 * step * step) / width)
                    for j in range(j0 + 1, N):
                        value *= ratio
                        ratio *= shrink
                        psi[j] = value
                        total += value
                    value, ratio = 1.0, np.exp(-(e * step + 0.5 * step * step) / width)
                    for j in range(j0 - 1, -1, -1):
                        value *= ratio
                        ratio *= shrink
                        psi[j] = value
                        total += value
                    # R independent sums (one long dependent chain would be latency-bound)
                    acc[:] = 0.0
                    for j in range(N):
                        p = psi[j]
                        row = j * R
                        for r in range(R):
                            acc[r] += p * cond[row + r]
                    scale = mass / total
                    for r in range(R):
                        out[i, r] += scale * acc[r]
        return True

    return kernel


def warm_up_timing() -> None:
    """Load (or compile) the kernel now, so that the first robot command does not pay for it."""
    kernel = _compiled()
    if kernel is not None:
        basis = GaussianBasis(2)
        timing_robot_mean(
            np.ones(1),
            np.zeros((1, 2)),
            np.eye(2)[None] * 1e-4,
            np.zeros((1, 2)),
            np.zeros((1, 2, 2)),
            0.0,
            np.zeros(1),
            basis,
            3,
        )
