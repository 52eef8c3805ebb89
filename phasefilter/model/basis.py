"""Normalised Gaussian basis functions over phase (SPEC section 2)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._core.kernels import (
    gaussians_and_derivative,
    normalised_gaussians,
    reference_basis,
)
from phasefilter._core.validation import check_choice, check_int, check_scalar

OUTSIDE_MODES = ("clamp", "extend")


@dataclass(frozen=True, slots=True)
class GaussianBasis:
    """N normalised Gaussian bases ``psi_i(z)`` over the phase ``z``.

    ``b_i(z) = exp(-(z - c_i)^2 / (2 h))`` with centres ``c_i`` evenly over [0, 1] and
    ``psi_i = b_i / sum_j b_j`` (SPEC eq. section 2). The normalisation is evaluated as a
    softmax, so it is stable for any phase.

    Parameters
    ----------
    n_basis : int
        Number of bases N, at least 2.
    width : float or None
        Variance ``h`` of each Gaussian in phase units squared. ``None`` uses the squared
        spacing of the centres, ``(1 / (N - 1))^2``: neighbouring bases overlap at one
        standard deviation, which gives smooth fits without losing detail.
    outside : {"clamp", "extend"}
        What phases outside [0, 1] mean. ``"clamp"`` (default): before the onset the start
        pose, after the end the final pose is held (the derivative is zero there).
        ``"extend"``: the normalised bases are evaluated as they are; they saturate towards
        the first / last basis within a few widths.
    """

    n_basis: int = 20
    width: float | None = None
    outside: str = "clamp"
    _centres: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _step: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = check_int(self.n_basis, "n_basis", minimum=2)
        object.__setattr__(self, "n_basis", n)
        if self.width is None:
            object.__setattr__(self, "width", (1.0 / (n - 1)) ** 2)
        else:
            object.__setattr__(
                self, "width", check_scalar(self.width, "width", minimum=0.0, strict_min=True)
            )
        check_choice(self.outside, "outside", OUTSIDE_MODES)
        centres = np.linspace(0.0, 1.0, n)
        centres.setflags(write=False)
        object.__setattr__(self, "_centres", centres)
        object.__setattr__(self, "_step", float(centres[1] - centres[0]))

    @property
    def centres(self) -> NDArray[np.float64]:
        """Centres ``c_i``, array shape (n_basis,)."""
        return self._centres

    def _prepare(self, z: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        z = np.asarray(z, dtype=np.float64)
        if self.outside == "clamp":
            inside = (z >= 0.0) & (z <= 1.0)
            return np.clip(z, 0.0, 1.0), inside
        return z, np.ones(z.shape, dtype=bool)

    def _softmax(self, z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        diff = z[..., None] - self.centres
        psi = reference_basis(z.reshape(-1), self.centres, self.width)
        return psi.reshape(diff.shape), diff

    def __call__(self, z: ArrayLike) -> NDArray[np.float64]:
        """Evaluate the bases.

        Parameters
        ----------
        z : array_like, any shape S
            Phases (dimensionless).

        Returns
        -------
        psi : array, shape S + (n_basis,)
            Rows sum to one.
        """
        zc, _ = self._prepare(z)
        flat = normalised_gaussians(zc.reshape(-1), self.centres, self.width, self._step)
        return flat.reshape(zc.shape + (self.n_basis,))

    def value_and_derivative(self, z: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bases and their phase derivative ``dpsi_i/dz`` (SPEC section 2).

        ``dpsi_i/dz = psi_i (g_i - sum_j psi_j g_j)`` with ``g_i = -(z - c_i) / h``.
        With ``outside="clamp"`` the derivative is zero outside [0, 1].

        Returns
        -------
        psi, dpsi : arrays, shape S + (n_basis,)
        """
        zc, inside = self._prepare(z)
        compiled = gaussians_and_derivative(
            zc.reshape(-1), inside.reshape(-1), self.centres, self.width, self._step
        )
        if compiled is None:  # no numba: the numpy form
            return self._numpy_value_and_derivative(zc, inside)
        shape = zc.shape + (self.n_basis,)
        return compiled[0].reshape(shape), compiled[1].reshape(shape)

    def _numpy_value_and_derivative(
        self, zc: NDArray[np.float64], inside: NDArray[np.bool_]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`value_and_derivative` in numpy (the compiled pass is tested against it)."""
        psi, diff = self._softmax(zc)
        g = -diff / self.width
        dpsi = psi * (g - (psi * g).sum(axis=-1, keepdims=True))
        dpsi = np.where(inside[..., None], dpsi, 0.0)
        return psi, dpsi

    def derivative(self, z: ArrayLike) -> NDArray[np.float64]:
        """Phase derivative of the bases, array shape S + (n_basis,)."""
        return self.value_and_derivative(z)[1]
