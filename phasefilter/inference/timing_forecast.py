"""The robot mean over a stack of Gaussian timings in one compiled pass (numba), and its numpy form.

The Kalman filter and the Gaussian-sum estimator predict over their timing belief: each
component's Gaussian timing ``s = (z, log zdot)`` is integrated on an ``order`` x ``order``
Gauss-Hermite rule, the robot weights conditioned on each node,

    w_R | s_n = mean_r + (s_n - mean_s) P_ss^+ Cov(s, w_R),

and the robot mean at time ``t`` is ``sum_c pi_c sum_n omega_n psi(z_n(t)) w_R | s_n``, with
``z_n(t) = z_n + zdot_n (t - t_ref)``. numpy does that in a dozen small calls (nodes, gains,
conditioned means, the bases of every node and time, one product), most of a robot command's
cost at every control step; :func:`timing_robot_mean` does it in one compiled pass over the
components: per component the nodes, gains and conditioned weights, the scaled bases of all
its nodes and times, and one BLAS product of the two. The numpy composition
(``compiled=False``) is the reference the tests hold it to, and what runs without numba or
with ``PHASEFILTER_KERNELS=numpy``.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from phasefilter._core.kernels import _numba, writable
from phasefilter._core.linalg import mixture_robot_mean
from phasefilter._core.quadrature import (
    PINV_RCOND,
    condition_on_nodes,
    gauss_hermite_grid,
    gauss_hermite_points,
    gauss_hermite_weights,
)
from phasefilter._core.types import FloatArray
from phasefilter.model.basis import GaussianBasis

#: The Gauss-Hermite order of :meth:`PhaseMap.from_gaussian` (a lone Gaussian's timing).
MAP_ORDER = 5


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

    In the compiled pass when numba is there, else in the numpy form; they agree to rounding
    (tested).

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
        default: the compiled pass if numba is there.
    """
    grid, grid_w = _rule(order)
    kernel = None if compiled is False else _compiled()
    if compiled and kernel is None:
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
        _even_step(t),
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


def _even_step(t: FloatArray) -> float:
    """The spacing of equally spaced times, else 0.

    Equal to rounding: within 1e-13 of the times' magnitude (what ``np.linspace`` or
    ``t0 + dt * np.arange(n)`` give), so that stepping the bases in time agrees with a row
    per time to 1e-12.
    """
    if t.shape[0] < 3:
        return 0.0
    steps = np.diff(t)
    dt = float(steps.mean())
    scale = max(abs(float(t[0])), abs(float(t[-1])), dt)
    if dt > 0.0 and float(np.abs(steps - dt).max()) <= 1e-13 * scale:
        return dt
    return 0.0


@functools.cache
def _rule(order: int) -> tuple[FloatArray, FloatArray]:
    """The standard nodes (order**2, 2) and weights (order**2,), writable for the kernel."""
    return np.array(gauss_hermite_grid(order)), np.array(gauss_hermite_weights(order))


@functools.cache
def _centres(basis: GaussianBasis) -> FloatArray:
    """The basis' centres as a writable copy (the basis holds them read-only)."""
    return np.array(basis.centres)


@functools.cache
def _compiled() -> Any:
    """The numba kernel (:func:`phasefilter._core.basis_jit.timing_robot_mean`), or None."""
    if _numba() is None:
        return None
    from phasefilter._core import basis_jit as _basis_jit

    return _basis_jit.timing_robot_mean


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
