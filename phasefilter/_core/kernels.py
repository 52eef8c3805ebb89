"""Compiled per-sample update of a bank of Gaussians (numba), with the numpy reference.

(And the normalised Gaussian bases themselves, :func:`normalised_gaussians`.)

Both filter banks update B Gaussians over ``n`` states with one sample of ``m <= n_human``
observed components whose observation rows have the same structure:

    H[b, r] = [lead[b, r, :L], 0, ..., 0, psi[b] in the block at column offsets[r], 0, ...]

a dense part on the first ``L`` states (the Kalman filter's phase derivative; ``L = 0`` for
the alpha grid) and one basis row ``psi[b]`` (``N`` values) placed in the observed DoF's
weight block. :func:`structured_update` does the whole Kalman step of every Gaussian in one
pass over its covariance, touching only the blocks the rows hit for ``H cov`` and writing
``cov - U^T U`` once, with no temporaries beyond a few ``m x n`` rows: numpy needs several
passes and (B, m, n) temporaries for the same thing (:func:`reference_update`, the tests'
reference, which is also used whenever numba is not installed).

The kernel is compiled on first use and cached on disk (``cache=True``), so a clean checkout
pays the compile once; ``numba`` is imported lazily, not with :mod:`phasefilter`.
Set ``PHASEFILTER_KERNELS=numpy`` to force the reference.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.linalg import batched_kalman_update
from phasefilter._core.types import FloatArray


def structured_rows(
    lead: FloatArray, psi: FloatArray, offsets: NDArray[np.intp], n: int
) -> FloatArray:
    """The dense rows ``H``, array shape (B, m, n), of the structure above (for the reference)."""
    B, m, L = lead.shape
    N = psi.shape[1]
    H = np.zeros((B, m, n))
    H[:, :, :L] = lead
    for r, offset in enumerate(offsets):
        H[:, r, offset : offset + N] = psi
    return H


def reference_update(
    mean: FloatArray,
    cov: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    offsets: NDArray[np.intp],
    residual: FloatArray,
    r_diag: FloatArray,
    out: tuple[FloatArray, FloatArray] | None = None,
    source: NDArray[np.intp] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The numpy form of :func:`structured_update` (same arguments and results)."""
    if source is not None:
        mean, cov = mean[source], cov[source]
    H = structured_rows(lead, psi, offsets, mean.shape[1])
    N = psi.shape[1]
    L = lead.shape[2]
    # H cov from the hit rows only (block rows, plus the dense lead part)
    HC = np.stack([psi[:, None, :] @ cov[:, o : o + N, :] for o in offsets], axis=1)[:, :, 0, :]
    if L:
        HC = HC + lead @ cov[:, :L, :]
    return batched_kalman_update(mean, cov, H, residual, r_diag, out, HC)


def _numba() -> Any:
    """The numba module, or None when it is missing or switched off."""
    if os.environ.get("PHASEFILTER_KERNELS", "numba") == "numpy":
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


def writable(x: Any, dtype: Any = np.float64) -> NDArray[Any]:
    """``x`` as a C-contiguous, writable array: one compiled signature per kernel.

    A read-only array (a frozen state or map holds them) would compile another; it is
    copied, and so is anything else that is not already such an array (``np.array``: a
    fifth of ``np.require``'s 1.6-2.8 us on the small arrays the kernels take per sample).
    """
    if type(x) is np.ndarray and x.dtype == dtype and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, dtype, order="C")


def reference_basis(z: FloatArray, centres: FloatArray, width: float) -> FloatArray:
    """The numpy form of :func:`normalised_gaussians` (a stable softmax)."""
    logits = -((z[:, None] - centres) ** 2) / (2.0 * width)
    logits -= logits.max(axis=-1, keepdims=True)
    b = np.exp(logits)
    return b / b.sum(axis=-1, keepdims=True)


@functools.cache
def _compiled_basis() -> Any:
    """The numba form of :func:`normalised_gaussians` (module ``basis_jit``), or None."""
    if _numba() is None:
        return None
    from phasefilter._core import basis_jit as _basis_jit

    return _basis_jit.normalised_gaussians


def normalised_gaussians(
    z: FloatArray, centres: FloatArray, width: float, step: float | None = None
) -> FloatArray:
    """``exp(-(z - c_j)^2 / 2h) / sum_k exp(-(z - c_k)^2 / 2h)``, shape (n, N).

    One pass per phase instead of numpy's several over (n, N) temporaries, and one
    exponential per phase instead of N (the centres are equally spaced, so neighbouring
    bases differ by a factor that changes geometrically): predictions over a timing belief
    evaluate the bases at every component and query time (about 30 000 phases for a
    150-step prediction of the Gaussian-sum estimator).

    Parameters
    ----------
    z : array, shape (n,)
        Phases (finite).
    centres : array, shape (N,)
        Equally spaced (otherwise the numpy softmax is used).
    width : float
        The variance ``h`` (> 0).
    step : float, optional
        The centres' spacing, from a caller that knows them equally spaced (a
        :class:`GaussianBasis`); otherwise it is checked here.
    """
    kernel = _compiled_basis()
    if step is None:
        spacing = np.diff(centres)
        step = float(spacing[0]) if spacing.size else 0.0
        if step <= 0 or float(np.abs(spacing - step).max()) > 1e-12 * step:
            step = None
    if kernel is None or step is None:
        return reference_basis(z, centres, width)
    out = np.empty((z.shape[0], centres.shape[0]))
    # one compiled signature: C-contiguous, writable (the basis' centres are read-only)
    return kernel(writable(z), writable(centres), step, float(width), out)


def gaussians_and_derivative(
    z: FloatArray, inside: NDArray[np.bool_], centres: FloatArray, width: float, step: float
) -> tuple[FloatArray, FloatArray] | None:
    """The bases of :func:`normalised_gaussians` and their phase derivative, both (n, N).

    In one compiled pass (the derivative is zero where ``inside`` is False; equally spaced
    centres ``step`` apart); None without numba, for the caller's numpy form.
    """
    kernel = _compiled_derivative()
    if kernel is None:
        return None
    n, N = z.shape[0], centres.shape[0]
    psi, dpsi = np.empty((n, N)), np.empty((n, N))
    flags = writable(inside, np.bool_)
    kernel(writable(z), flags, writable(centres), step, float(width), psi, dpsi)
    return psi, dpsi


@functools.cache
def _compiled_derivative() -> Any:
    """The numba form of :func:`gaussians_and_derivative` (:mod:`phasefilter._core.basis_jit`)."""
    if _numba() is None:
        return None
    from phasefilter._core import basis_jit as _basis_jit

    return _basis_jit.gaussians_and_derivative


def linearisation_errors(
    prior_z: FloatArray,
    mean: FloatArray,
    offsets: NDArray[np.intp],
    psi0: FloatArray,
    slope0: FloatArray,
    noise: FloatArray,
    centres: FloatArray,
    step: float,
    width: float,
    clamp: bool,
) -> FloatArray | None:
    """The compiled form of :func:`phasefilter.inference.kalman.iterated.linearisation_errors`.

    Shapes: ``prior_z`` (n,), ``mean`` (n, n_state), ``offsets`` (m,), ``psi0`` (n, N),
    ``slope0`` and ``noise`` (n, m); returns (n,), or None without numba (the caller's
    numpy form).
    """
    if _numba() is None:
        return None
    from phasefilter._core import basis_jit as _basis_jit

    return _basis_jit.linearisation_errors(
        writable(prior_z),
        writable(mean),
        writable(offsets, np.intp),
        writable(psi0),
        writable(slope0),
        writable(noise),
        writable(centres),
        float(step),
        float(width),
        bool(clamp),
    )


@functools.cache
def _compiled() -> Any:
    """The numba update (``update_jit.structured_kernel``), or None (numba off or missing)."""
    if _numba() is None:
        return None
    from phasefilter._core import update_jit

    return update_jit.structured_kernel


@functools.cache
def _compiled_temper() -> Any:
    """The numba form of :func:`phasefilter.model.correlation.temper_timing`, or None.

    For a 2-D timing (:func:`phasefilter._core.update_jit.temper_kernel`): closed-form 2 x 2
    inverses, and the rank-2 correction written row by row in a form symmetric to the bit,
    so the covariance stays exactly symmetric.
    """
    if _numba() is None:
        return None
    from phasefilter._core import update_jit

    return update_jit.temper_kernel


@functools.cache
def _compiled_step() -> Any:
    """The fused time update, Kalman update and tempering (``update_jit.step_kernel``)."""
    if _numba() is None:
        return None
    from phasefilter._core import update_jit

    return update_jit.step_kernel


@functools.cache
def compiled_observation_rows() -> Any:
    """The compiled observation rows (``basis_jit.observation_rows``), or None."""
    if _numba() is None:
        return None
    from phasefilter._core import basis_jit as _basis_jit

    return _basis_jit.observation_rows


@functools.cache
def compiled_keep_mask() -> Any:
    """The mixture's compiled pruning rule (``prune_jit.keep_mask``), or None."""
    if _numba() is None:
        return None
    from phasefilter._core import prune_jit

    return prune_jit.keep_mask


@functools.cache
def compiled_heaviest_per_group() -> Any:
    """The gate's compiled choice of Gaussians to ask (``prune_jit.heaviest_per_group``)."""
    if _numba() is None:
        return None
    from phasefilter._core import prune_jit

    return prune_jit.heaviest_per_group


@functools.cache
def compiled_group_logsumexp() -> Any:
    """A compiled per-group ``log sum exp`` (``prune_jit.group_logsumexp``), or None."""
    if _numba() is None:
        return None
    from phasefilter._core import prune_jit

    return prune_jit.group_logsumexp


def warm_up() -> None:
    """Load (or compile) the kernels now, so that the first sample does not pay for it."""
    normalised_gaussians(np.zeros(1), np.zeros(2), 1.0)
    gaussians_and_derivative(np.zeros(1), np.ones(1, bool), np.array([0.0, 1.0]), 1.0, 1.0)
    row, one = np.zeros((1, 2)), np.ones((1, 1))
    linearisation_errors(row[0, :1], row, np.zeros(1, np.intp), row, one, one, row[0], 1, 1, True)
    rows = compiled_observation_rows()
    if rows is not None:
        h, lead, psi = np.empty((1, 1)), np.empty((1, 1, 2)), np.empty((1, 2))
        rows(np.zeros((1, 4)), np.array([2]), 2, np.array([0.0, 1.0]), 1.0, 1.0, True, h, lead, psi)
    keep = compiled_keep_mask()
    if keep is not None:
        one = np.zeros(1)
        keep(one, np.zeros(1, np.int64), 1, np.zeros((1, 2)), one, one, 10.0, one, True, 4)
        compiled_heaviest_per_group()(one, np.zeros(1, np.int64), 1, 8)
        compiled_group_logsumexp()(one, np.zeros(1, np.int64), 1)
    temper = _compiled_temper()
    if temper is not None:
        prior = np.eye(3)[None]
        temper(np.zeros((1, 3)), prior, np.zeros((1, 3)), 0.5 * prior, np.array([0.5]), 1e-9)
    kernel = _compiled()
    if kernel is not None:
        mean, cov = np.zeros((1, 2)), np.eye(2)[None]
        structured_update(
            mean,
            cov,
            np.zeros((1, 1, 0)),
            np.ones((1, 1)),
            np.zeros(1, np.intp),
            np.zeros((1, 1)),
            np.ones((1, 1)),
        )


def kernel_available() -> bool:
    """Whether the compiled kernel is in use (numba installed and not switched off)."""
    return _compiled() is not None


def structured_update(
    mean: FloatArray,
    cov: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    offsets: NDArray[np.intp],
    residual: FloatArray,
    r_diag: FloatArray,
    out: tuple[FloatArray, FloatArray] | None = None,
    d2: FloatArray | None = None,
    source: NDArray[np.intp] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One Kalman step of each of B Gaussians on m observed components (structure above).

    Parameters
    ----------
    mean : array, shape (B_in, n)
    cov : array, shape (B_in, n, n), symmetric
        The Gaussians before the sample (``B_in = B`` unless ``source`` is given).
    lead : array, shape (B, m, L)
        Dense part of each row on the first L states (L may be 0).
    psi : array, shape (B, N)
        The basis row of each Gaussian (the same for all its m rows).
    offsets : array of int, shape (m,)
        First column of the block each row's ``psi`` sits in.
    residual : array, shape (B, m)
        ``y - h(mean)``.
    r_diag : array, shape (B, m)
        Noise variances.
    out : (array (B, n), array (B, n, n)), optional
        Buffers for the result (must not alias ``mean`` / ``cov``).
    d2 : array, shape (B,), optional
        Filled with each Gaussian's squared innovation distance ``v^T S^-1 v`` (what the
        outlier gate tests, :func:`innovation_distance`), which
        the update computes anyway.
    source : array of int, shape (B,), optional
        Row ``b`` of the result updates the input's Gaussian ``source[b]`` (default: row
        ``b``). A bank that spawns or drops hypotheses passes the rows it keeps and copies,
        and the update gathers them as it reads: no copy of the (B, n, n) stack first.

    Returns
    -------
    mean_new, cov_new, loglik
        As :func:`phasefilter._core.linalg.batched_kalman_update`, equal to it to rounding.
    """
    kernel = _compiled()
    if kernel is None:
        if d2 is not None:
            picked = cov if source is None else cov[source]
            d2[:] = innovation_distance(picked, lead, psi, offsets, residual, r_diag)
        return reference_update(mean, cov, lead, psi, offsets, residual, r_diag, out, source)
    B = mean.shape[0] if source is None else len(source)
    if source is None:
        source = np.arange(B)
    elif B and not 0 <= int(np.min(source)) <= int(np.max(source)) < mean.shape[0]:
        raise ValueError(f"Expected source rows in [0, {mean.shape[0]}), got {source}")
    n = mean.shape[1]
    if out is None:
        out = (np.empty((B, n)), np.empty((B, n, n)))
    loglik = np.empty(B)

    ok = kernel(
        writable(mean),
        writable(cov),
        writable(source, np.int64),
        writable(lead),
        writable(psi),
        writable(offsets, np.int64),
        writable(residual),
        writable(np.broadcast_to(r_diag, residual.shape)),
        out[0],
        out[1],
        loglik,
        np.empty(B) if d2 is None else d2,
    )
    if not ok:  # let the reference raise its clear error
        return reference_update(mean, cov, lead, psi, offsets, residual, r_diag, None, source)
    return out[0], out[1], loglik


def innovation_distance(
    cov: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    offsets: NDArray[np.intp],
    residual: FloatArray,
    r_diag: FloatArray,
) -> FloatArray:
    """``d^2 = v^T S^-1 v`` of each of B Gaussians, array shape (B,).

    The observation rows have the structure of :func:`phasefilter._core.kernels.structured_update`
    (``lead`` on the first ``L`` states, ``psi`` in the block at each row's offset); ``S`` is
    built from products with the covariance blocks those rows touch, never the dense rows.

    Parameters
    ----------
    cov : array, shape (B, n, n)
    lead : array, shape (B, m, L)
    psi : array, shape (B, N)
    offsets : array of int, shape (m,)
    residual : array, shape (B, m)
    r_diag : array, shape (B, m)
    """
    S = innovation_covariance(cov, lead, psi, offsets, r_diag)
    return np.einsum("br,br->b", residual, np.linalg.solve(S, residual[:, :, None])[..., 0])


def innovation_covariance(
    cov: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    offsets: NDArray[np.intp],
    r_diag: FloatArray,
) -> FloatArray:
    """``S = H P H^T + R`` of each of B Gaussians, shape (B, m, m) (arguments as above)."""
    B, m, L = lead.shape
    N = psi.shape[1]
    cols = offsets[:, None] + np.arange(N)[None, :]  # (m, N): each row's basis block
    # U[:, :, s] = P h_s: the lead part plus the basis row in block s, shape (B, n, m)
    U = cov[:, :, :L] @ np.swapaxes(lead, 1, 2) + np.einsum("bisn,bn->bis", cov[:, :, cols], psi)
    S = np.einsum("brl,bls->brs", lead, U[:, :L, :])
    S += np.einsum("bn,brns->brs", psi, U[:, cols, :])
    S += r_diag[:, :, None] * np.eye(m)
    return S
