"""The posteriors a model hands out: weights with their timing, and trajectories.

:class:`WeightPosterior` is a Gaussian (or a mixture over a phase map's components) over
the stacked weights; :class:`TrajectoryDistribution` the per-step moments of every DoF that
:meth:`phasefilter.InteractionProMP.predict` maps it to.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_float_array, check_scalar
from phasefilter.model.phase_map import PhaseMap


def _frozen(arr: ArrayLike) -> FloatArray:
    out = np.array(arr, dtype=np.float64)
    out.setflags(write=False)
    return out


def group_index(n_components: int, n_groups: int, cov_index: ArrayLike | None) -> NDArray[np.intp]:
    """Each component's covariance group, shape (n_components,).

    ``cov_index`` itself, or by default the component's own group (one per component) or
    the only one.
    """
    if cov_index is not None:
        return np.asarray(cov_index, dtype=np.intp)
    if n_groups == n_components:
        return np.arange(n_components)
    return np.zeros(n_components, np.intp)


@dataclass(frozen=True, slots=True)
class WeightPosterior:
    """Gaussian (or Gaussian mixture) over the stacked weights ``wbar``, with its timing.

    The posterior is a mixture over the components of its :class:`phasefilter.PhaseMap`:
    component c has the time map ``z_c(t)`` and the weight Gaussian
    ``N(component_means[c], component_covs[cov_index[c]])``; without component moments
    every component shares ``(mean, cov)`` (timing independent of the weights).
    :meth:`InteractionModel.predict` integrates over the components, so trajectory bands
    widen when the timing is uncertain.

    Attributes
    ----------
    mean : array, shape (n_dofs * n_basis,)
        Mean of the weights (over all components).
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
        Covariance of the weights (over all components).
    phase_map : PhaseMap or float
        The time -> phase belief. A bare float is the temporal scaling of the classic
        ``z = alpha t / D_nom`` (kept for compatibility; stored as
        ``PhaseMap.constant(alpha)``).
    n_observed : int
        Number of scalar components it was conditioned on (0 for the prior).
    component_means : array, shape (n_components, n_dofs * n_basis), optional
    component_covs : array, shape (n_groups, n_dofs * n_basis, n_dofs * n_basis), optional
    cov_index : array of int, shape (n_components,), optional
        Which of ``component_covs`` each component uses (default: its own, or the only one).
    """

    mean: FloatArray
    cov: FloatArray
    phase_map: PhaseMap | float
    n_observed: int = 0
    component_means: FloatArray | None = None
    component_covs: FloatArray | None = None
    cov_index: NDArray[np.intp] | None = None

    def __post_init__(self) -> None:
        mean = check_float_array(self.mean, "mean", ndim=1)
        cov = check_float_array(self.cov, "cov", ndim=2)
        n = mean.shape[0]
        if cov.shape != (n, n):
            raise ValueError(f"Expected cov with shape ({n}, {n}), got {cov.shape}")
        object.__setattr__(self, "mean", _frozen(mean))
        object.__setattr__(self, "cov", _frozen(cov))
        pm = self.phase_map
        if not isinstance(pm, PhaseMap):
            pm = PhaseMap.constant(check_scalar(pm, "alpha", 0.0, strict_min=True))
            object.__setattr__(self, "phase_map", pm)
        if self.component_means is None:
            if self.component_covs is not None:
                raise ValueError("Expected component_means together with component_covs")
            return
        means = check_float_array(self.component_means, "component_means", ndim=2)
        covs = check_float_array(self.component_covs, "component_covs", ndim=3)
        if means.shape != (pm.n_components, n) or covs.shape[1:] != (n, n):
            raise ValueError(
                f"Expected component_means with shape ({pm.n_components}, {n}) and "
                f"component_covs (n_groups, {n}, {n}), got {means.shape} and {covs.shape}"
            )
        index = self.cov_index
        if index is None:
            index = np.zeros(pm.n_components, np.intp) if covs.shape[0] == 1 else None
            index = np.arange(pm.n_components) if index is None else index
        index = np.asarray(index, dtype=np.intp)
        if index.shape != (pm.n_components,) or index.min() < 0 or index.max() >= len(covs):
            raise ValueError(
                f"Expected cov_index with shape ({pm.n_components},) indexing "
                f"{len(covs)} covariances"
            )
        object.__setattr__(self, "component_means", _frozen(means))
        object.__setattr__(self, "component_covs", _frozen(covs))
        object.__setattr__(self, "cov_index", index)

    @classmethod
    def mixture(
        cls,
        phase_map: PhaseMap,
        component_means: FloatArray,
        component_covs: FloatArray,
        cov_index: NDArray[np.intp] | None = None,
        n_observed: int = 0,
    ) -> WeightPosterior:
        """A posterior from per-component moments; ``mean`` and ``cov`` are moment-matched."""
        w = phase_map.weights
        index = group_index(w.size, len(component_covs), cov_index)
        mean = w @ component_means
        dev = component_means - mean
        group_w = np.bincount(index, weights=w, minlength=len(component_covs))
        cov = np.tensordot(group_w, component_covs, axes=1) + (dev.T * w) @ dev
        return cls(
            mean,
            0.5 * (cov + cov.T),
            phase_map,
            n_observed,
            component_means,
            component_covs,
            index,
        )

    @property
    def alpha(self) -> float:
        """Posterior mean of the temporal scaling (the conditioning alpha of a constant map)."""
        pm = self.phase_map
        if pm.duration is None:
            return float(pm.weights @ pm.alphas)
        return pm.alpha()[0]

    def component(self, c: int) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance of the weights in component ``c``."""
        if self.component_means is None:
            return self.mean, self.cov
        return self.component_means[c], self.component_covs[self.cov_index[c]]

    def __repr__(self) -> str:
        kind = "" if self.component_means is None else f", {len(self.component_means)} components"
        return (
            f"WeightPosterior(n_weights={self.mean.shape[0]}, n_observed={self.n_observed}, "
            f"{self.phase_map!r}{kind})"
        )


@dataclass(frozen=True, slots=True)
class TrajectoryDistribution:
    """Per-time-step Gaussian marginals of a predicted trajectory.

    Attributes
    ----------
    t : array, shape (n_steps,)
        Seconds since onset.
    mean : array, shape (n_steps, n_dofs)
    var : array, shape (n_steps, n_dofs)
        Marginal variances of each DoF.
    cov : array, shape (n_steps, n_dofs, n_dofs) or None
        Full covariance between DoFs at each time step, when requested.
    n_human : int
        The first ``n_human`` columns are human DoFs, the rest robot DoFs.
    """

    t: FloatArray
    mean: FloatArray
    var: FloatArray
    n_human: int
    cov: FloatArray | None = None

    def __post_init__(self) -> None:
        for name in ("t", "mean", "var"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        if self.cov is not None:
            object.__setattr__(self, "cov", _frozen(self.cov))
        if self.mean.shape != self.var.shape or self.mean.shape[0] != self.t.shape[0]:
            raise ValueError(
                f"Expected mean and var with shape ({self.t.shape[0]}, n_dofs), "
                f"got {self.mean.shape} and {self.var.shape}"
            )

    def __repr__(self) -> str:
        span = f", t={self.t[0]:.4g}..{self.t[-1]:.4g}" if self.t.size else ""
        cov = ", with cov" if self.cov is not None else ""
        return (
            f"TrajectoryDistribution(n_steps={self.t.size}, n_dofs={self.mean.shape[1]}, "
            f"n_human={self.n_human}{span}{cov})"
        )

    @property
    def std(self) -> FloatArray:
        """Marginal standard deviations, array shape (n_steps, n_dofs)."""
        return np.sqrt(np.maximum(self.var, 0.0))

    def band(self, k: float = 2.0) -> tuple[FloatArray, FloatArray]:
        """Lower and upper ``mean -/+ k std`` curves, each shape (n_steps, n_dofs)."""
        return self.mean - k * self.std, self.mean + k * self.std

    def _columns(self, cols: slice, n_human: int) -> TrajectoryDistribution:
        cov = None if self.cov is None else self.cov[:, cols, cols]
        return TrajectoryDistribution(
            self.t, self.mean[:, cols], self.var[:, cols], n_human=n_human, cov=cov
        )

    @property
    def human(self) -> TrajectoryDistribution:
        """The human DoFs only."""
        return self._columns(slice(0, self.n_human), self.n_human)

    @property
    def robot(self) -> TrajectoryDistribution:
        """The robot DoFs only (``n_human`` of the result is 0)."""
        return self._columns(slice(self.n_human, None), 0)

    @staticmethod
    def mixture(
        components: Sequence[TrajectoryDistribution], weights: ArrayLike
    ) -> TrajectoryDistribution:
        """Moment-matched Gaussian of a mixture of trajectory distributions.

        Parameters
        ----------
        components : sequence of TrajectoryDistribution on the same times
        weights : array_like, shape (n_components,)
            Non-negative; normalised here.
        """
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 1 or w.shape[0] != len(components) or (w < 0).any() or w.sum() <= 0:
            raise ValueError(
                f"Expected weights with shape ({len(components)},), non-negative and not all "
                f"zero, got {w!r}"
            )
        w = w / w.sum()
        means = np.stack([c.mean for c in components])
        second = np.stack([c.var + c.mean**2 for c in components])
        mean = np.tensordot(w, means, axes=1)
        var = np.tensordot(w, second, axes=1) - mean**2
        cov = None
        if all(c.cov is not None for c in components):
            outer = np.stack([c.cov + c.mean[:, :, None] * c.mean[:, None, :] for c in components])
            cov = np.tensordot(w, outer, axes=1) - mean[:, :, None] * mean[:, None, :]
        return TrajectoryDistribution(
            components[0].t, mean, np.maximum(var, 0.0), components[0].n_human, cov
        )


def trajectory_from_weights(
    psi: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    n_human: int,
    noise_var: FloatArray | None,
    full_cov: bool,
    t: FloatArray,
) -> TrajectoryDistribution:
    """Map a weight Gaussian through the bases.

    Parameters
    ----------
    psi : array, shape (n_steps, n_basis)
    mean : array, shape (n_dofs * n_basis,)
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
    n_human : int
    noise_var : array, shape (n_dofs,) or None
    full_cov : bool
    t : array, shape (n_steps,)
    """
    n_basis = psi.shape[1]
    n_dofs = mean.shape[0] // n_basis
    mu = psi @ mean.reshape(n_dofs, n_basis).T
    blocks = cov.reshape(n_dofs, n_basis, n_dofs, n_basis)
    diag_blocks = blocks[np.arange(n_dofs), :, np.arange(n_dofs), :]  # (n_dofs, N, N)
    var = ((psi @ diag_blocks) * psi).sum(axis=-1).T  # psi_t^T Sigma_dd psi_t
    full = None
    if full_cov:
        full = np.einsum("tn,dnem,tm->tde", psi, blocks, psi, optimize=True)
        full = 0.5 * (full + full.transpose(0, 2, 1))
    if noise_var is not None:
        var = var + noise_var
        if full is not None:
            full = full + np.diag(noise_var)
    return TrajectoryDistribution(t, mu, np.maximum(var, 0.0), n_human, full)
