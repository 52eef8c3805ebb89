"""What an estimator believes about time -> phase for one task: the phase map (SPEC section 9).

A :class:`PhaseMap` is a weighted mixture of linear time maps

    z_c(t) = offset_c + rate_c * t          (t in seconds since onset, rate in 1/s)

with the temporal scaling of a component ``alpha_c = rate_c * D_nom``. Every estimator
describes its timing belief this way, so predictions integrate the timing uncertainty with
one mechanism (a moment-matched mixture, :meth:`phasefilter.InteractionProMP.predict`):

- the alpha grid (:meth:`PhaseMap.from_grid`): hypotheses ``z = alpha t / D_nom``. The grid's
  posterior is made continuous between its nodes (the log posterior density over alpha
  interpolated by local parabolas, each cell split into sub-points that inherit the weight
  posterior of their nearest node). Without this, a posterior narrower than the grid
  spacing puts all mass on one node and reports a standard deviation of zero while the
  truth lies between nodes (measured: 42 % of true alphas inside +-2 std with 25 nodes,
  90 % with 400);
- the Kalman filter (:meth:`PhaseMap.from_gaussian`): a Gaussian over the phase and the
  log phase rate ``(z_k, log zdot_k)`` at its last sample time ``t_k``; the components are a
  5 x 5 Gauss-Hermite rule of that Gaussian, and the phase moments are computed in closed
  form (log-normal rate);
- a known scaling (:meth:`PhaseMap.constant`): one component, the classic ``z = alpha t / D``.

The quadrature the constructors use (Gauss-Hermite nodes of a Gaussian timing, a Gaussian
conditioned on them) is :mod:`phasefilter._core.quadrature`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._core import reprs as _repr
from phasefilter._core.kernels import writable
from phasefilter._core.map_kernels import compiled_compression, compiled_label_order
from phasefilter._core.quadrature import (
    GH_WEIGHTS,
    condition_on_nodes,
    gauss_hermite_points,
)
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_float_array, check_int, check_scalar

#: Sub-points per grid cell of the refined grid posterior.
DEFAULT_SUBDIVISIONS = 32
#: Components of relative weight below this are dropped from a refined grid map.
PRUNE_WEIGHT = 1e-12
#: Node mass on a grid's edge beyond which the map extends one cell past it.
EDGE_PILE = 0.5


def _frozen(arr: ArrayLike) -> FloatArray:
    out = np.array(arr, dtype=np.float64)
    out.setflags(write=False)
    return out


def log_normalize(log_weights: ArrayLike, axis: int = -1) -> FloatArray:
    """``log_weights - logsumexp(log_weights)`` along ``axis`` (the package's one normaliser)."""
    log_weights = np.asarray(log_weights, dtype=np.float64)
    top = log_weights.max(axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)  # no shift for a row without a finite value
    shifted = log_weights - top
    return shifted - np.log(np.exp(shifted).sum(axis=axis, keepdims=True))


@dataclass(frozen=True, slots=True)
class GaussianTiming:
    """A Gaussian over the phase and the log phase rate at a reference time.

    Attributes
    ----------
    t_ref : float
        Reference time (s since onset), e.g. the time of the last sample.
    mean : array, shape (2,)
        Mean of ``(z, log zdot)`` at ``t_ref`` (zdot in 1/s).
    cov : array, shape (2, 2)
        Their covariance.
    """

    t_ref: float
    mean: FloatArray
    cov: FloatArray

    def __repr__(self) -> str:
        rate, rate_std = self.rate_moments()
        return (
            f"GaussianTiming(t_ref={self.t_ref:.4g} s, "
            f"phase={_repr.estimate(self.mean[0], np.sqrt(self.cov[0, 0]))}, "
            f"rate={_repr.estimate(rate, rate_std)} 1/s)"
        )

    def moments(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Exact mean and variance of ``z(t) = z + exp(r) (t - t_ref)``, shapes of ``t``.

        With ``(z, r)`` jointly Gaussian, ``exp(r)`` is log-normal and, by Stein's lemma,
        ``Cov(z, exp(r)) = Cov(z, r) E[exp(r)]``.
        """
        (m_z, m_r), C = self.mean, self.cov
        rate_mean = np.exp(m_r + 0.5 * C[1, 1])
        rate_var = np.expm1(C[1, 1]) * rate_mean**2
        dt = t - self.t_ref
        mean = m_z + rate_mean * dt
        var = C[0, 0] + dt**2 * rate_var + 2.0 * dt * C[0, 1] * rate_mean
        return mean, np.maximum(var, 0.0)

    def phase(self, t: FloatArray, clip: bool = True) -> tuple[FloatArray, FloatArray]:
        """Mean and std of the phase at times ``t`` (1-D), clipped to [0, 1] (``clip``).

        The clipped moments are the censored moments of the Gaussian of :meth:`moments`.
        """
        mean, var = self.moments(t)
        if clip:
            mean, var = _censored_moments(mean, np.sqrt(var))
        return mean, np.sqrt(np.maximum(var, 0.0))

    def rate_moments(self) -> tuple[float, float]:
        """Mean and standard deviation of the phase rate ``exp(r)`` (1/s)."""
        m_r, v_r = float(self.mean[1]), float(self.cov[1, 1])
        mean = np.exp(m_r + 0.5 * v_r)
        return float(mean), float(np.sqrt(np.expm1(v_r)) * mean)


@dataclass(frozen=True, slots=True)
class PhaseMap:
    """A weighted mixture of linear time maps ``z_c(t) = offset_c + rate_c t``.

    Build it with :meth:`constant`, :meth:`from_grid` or :meth:`from_gaussian`.

    Attributes
    ----------
    offsets : array, shape (n_components,)
        Phase of each component at ``t = 0``.
    rates : array, shape (n_components,)
        Phase rate of each component (1/s), >= 0.
    weights : array, shape (n_components,)
        Non-negative, summing to one.
    duration : float or None
        Nominal duration ``D_nom`` (s) that turns rates into temporal scalings
        ``alpha = rate * D_nom``. None: a map given by ``alpha`` alone, resolved against the
        predicting model's duration (:meth:`resolve`).
    gaussian : GaussianTiming or None
        The exact Gaussian the components were drawn from (Kalman filter), used for the
        phase moments instead of the components.
    alphas : array, shape (n_components,) or None
        With ``duration=None``: the scalings of the components (offsets then zero).
    """

    offsets: FloatArray
    rates: FloatArray
    weights: FloatArray
    duration: float | None
    gaussian: GaussianTiming | None = None
    alphas: FloatArray | None = None

    def __post_init__(self) -> None:
        offsets = check_float_array(self.offsets, "offsets", ndim=1)
        rates = check_float_array(self.rates, "rates", ndim=1)
        weights = check_float_array(self.weights, "weights", ndim=1)
        if not offsets.shape == rates.shape == weights.shape or offsets.size == 0:
            raise ValueError(
                "Expected offsets, rates and weights with one equal, non-zero length, got "
                f"{offsets.shape}, {rates.shape} and {weights.shape}"
            )
        if (weights < 0).any() or abs(weights.sum() - 1.0) > 1e-9:
            raise ValueError(f"Expected weights >= 0 summing to 1, got sum {weights.sum()}")
        if (rates < 0).any():
            raise ValueError("Expected rates >= 0 (a movement does not run backwards)")
        if self.duration is not None:
            dur = check_scalar(self.duration, "duration", 0.0, strict_min=True)
            object.__setattr__(self, "duration", dur)
        elif self.alphas is None:
            raise ValueError("Expected alphas when duration is None")
        for name, arr in (("offsets", offsets), ("rates", rates), ("weights", weights)):
            object.__setattr__(self, name, _frozen(arr))
        if self.alphas is not None:
            object.__setattr__(self, "alphas", _frozen(self.alphas))

    # ------------------------------------------------------------ constructors
    @classmethod
    def constant(cls, alpha: float, duration: float | None = None) -> PhaseMap:
        """The known scaling ``z = alpha t / D_nom`` (one component).

        Parameters
        ----------
        alpha : float > 0
        duration : float, optional
            ``D_nom`` (s); without it the map is resolved by the predicting model.
        """
        alpha = check_scalar(alpha, "alpha", 0.0, strict_min=True)
        if duration is None:
            return cls(np.zeros(1), np.zeros(1), np.ones(1), None, alphas=np.array([alpha]))
        return cls(np.zeros(1), np.array([alpha / duration]), np.ones(1), duration)

    @classmethod
    def from_grid(
        cls,
        alphas: ArrayLike,
        log_density: ArrayLike,
        duration: float,
        n_sub: int = DEFAULT_SUBDIVISIONS,
    ) -> tuple[PhaseMap, NDArray[np.intp]]:
        """A continuous posterior over alpha from its values at grid nodes.

        Parameters
        ----------
        alphas : array_like, shape (n_alpha,)
            Increasing grid nodes.
        log_density : array_like, shape (n_alpha,)
            Unnormalised log posterior density at the nodes,
            ``log p(y* | alpha) + log N(alpha; mu_alpha, sigma_alpha^2)``.
        duration : float
            ``D_nom`` (s).
        n_sub : int
            Sub-points per cell.

        Returns
        -------
        phase_map : PhaseMap
            Components at the sub-points (those of relative weight < 1e-12 dropped).
        node : array of int, shape (n_components,)
            The grid node nearest to each component (whose weight posterior it uses).
        """
        alpha, weights, node = grid_components(alphas, log_density, n_sub)
        return cls(np.zeros(alpha.size), alpha / duration, weights, duration), node

    @classmethod
    def from_gaussian(
        cls, t_ref: float, mean: ArrayLike, cov: ArrayLike, duration: float
    ) -> PhaseMap:
        """The map of a Gaussian over ``(z, log zdot)`` at ``t_ref``.

        Parameters
        ----------
        t_ref : float
            Seconds since onset.
        mean : array_like, shape (2,)
        cov : array_like, shape (2, 2), symmetric positive semi-definite
        duration : float
            ``D_nom`` (s).

        Returns
        -------
        PhaseMap
            25 Gauss-Hermite components; phase moments from the exact Gaussian.
        """
        return _gaussian_map(t_ref, mean, cov, duration)[0]

    def compressed(
        self, max_components: int, labels: ArrayLike | None = None
    ) -> tuple[PhaseMap, NDArray[np.intp]]:
        """The map with about ``max_components`` components, for cheaper predictions.

        Components sorted by rate are split into consecutive groups of about equal mass
        (and never across a change of ``labels``, e.g. the grid hypothesis whose weights a
        component uses: then the components are sorted by label first and by rate within
        it, and a group may be cut in two, up to ``max_components`` plus the number of
        labels); each group becomes one component with the group's mass and its weighted
        mean offset and rate. A linear map's phase is linear in (offset, rate), so
        the mean phase at every time is exact; the spread within a group is lost (with 16
        groups of a Gaussian, 2.2 % of the rate's variance; of a prediction's variance,
        which also holds the weights' uncertainty, far less).

        Returns
        -------
        phase_map : PhaseMap
        representative : array of int, shape (n_new,)
            Per new component the heaviest old component of its group.
        """
        max_components = check_int(max_components, "max_components", minimum=1)
        if labels is not None:
            labels = np.asarray(labels)
            if labels.shape != (self.n_components,) or labels.dtype.kind not in "iu":
                raise ValueError(
                    f"Expected labels as {self.n_components} integers (one per component), "
                    f"got shape {labels.shape} of {labels.dtype}"
                )
        if self.n_components <= max_components:
            return self, np.arange(self.n_components)
        key = self.rates if self.alphas is None else self.alphas
        if labels is None:
            order = np.argsort(key, kind="stable")
        else:
            # by label, then rate: labels interleaved in rate (a grid's onset slots) would
            # cut a group at nearly every component (352 of 1341 left, against 32 now)
            order = _label_order(key, np.asarray(labels))
        kernel = compiled_compression()
        if kernel is not None:
            empty = np.empty(0)
            mass, offset, rate, alpha, heaviest = kernel(
                writable(order, np.intp),
                writable(self.weights),
                writable(self.offsets),
                writable(self.rates),
                empty if self.alphas is None else writable(self.alphas),
                np.empty(0, np.intp) if labels is None else writable(labels, np.intp),
                int(max_components),
            )
            merged = self._merged(
                offset / mass, rate / mass, mass, None if self.alphas is None else alpha / mass
            )
            return merged, heaviest
        w = self.weights[order]
        centre = np.cumsum(w) - 0.5 * w  # cumulative mass at each component's middle
        bins = np.minimum((centre * max_components).astype(np.intp), max_components - 1)
        if labels is not None:
            label = np.asarray(labels)[order]
            cut = np.concatenate([[False], (np.diff(bins) != 0) | (label[1:] != label[:-1])])
            bins = np.cumsum(cut)
        # the bins are sorted: number them in order (np.unique's inverse, without its sort)
        group = np.concatenate([[0], np.cumsum(np.diff(bins) != 0)])
        mass = np.bincount(group, w)

        def merge(values: FloatArray) -> FloatArray:
            return np.bincount(group, w * values[order]) / mass

        heaviest = order[_first_heaviest(w, group)]
        alphas = None if self.alphas is None else merge(self.alphas)
        return self._merged(merge(self.offsets), merge(self.rates), mass, alphas), heaviest

    def _merged(
        self, offsets: FloatArray, rates: FloatArray, mass: FloatArray, alphas: FloatArray | None
    ) -> PhaseMap:
        """The map of groups of this one's components (their mass, mean offset and rate)."""
        return unchecked_map(offsets, rates, mass / mass.sum(), self.duration, alphas)

    # ----------------------------------------------------------------- queries
    @property
    def n_components(self) -> int:
        """Number of mixture components."""
        return int(self.weights.shape[0])

    def resolve(self, duration: float) -> PhaseMap:
        """The map with ``D_nom`` filled in (a map built from alpha alone needs one)."""
        if self.duration is not None:
            return self
        return PhaseMap(self.offsets, self.alphas / duration, self.weights, duration, self.gaussian)

    def _resolved(self) -> PhaseMap:
        if self.duration is None:
            raise ValueError(
                "Expected a PhaseMap with a duration; this one holds alpha only, call "
                "resolve(model.duration) first"
            )
        return self

    def component_phases(self, t: ArrayLike) -> FloatArray:
        """``z_c(t)`` of every component, array shape (n_components, n_steps), unclipped."""
        pm = self._resolved()
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return pm.offsets[:, None] + pm.rates[:, None] * t[None, :]

    def phase(self, t: ArrayLike, clip: bool = True) -> tuple[FloatArray, FloatArray]:
        """Posterior mean and standard deviation of the phase at times ``t``.

        Parameters
        ----------
        t : array_like, shape (n_steps,) or scalar
            Seconds since onset.
        clip : bool
            Moments of the phase clipped to [0, 1] (the bases hold the start / end pose
            outside it, so this is the phase that matters); exact over the components, for a
            Gaussian map the censored moments of its moment-matched Gaussian.

        Returns
        -------
        mean, std : arrays of the shape of ``t``
        """
        t_arr = np.asarray(t, dtype=np.float64)
        flat = np.atleast_1d(t_arr)
        if self.gaussian is not None:
            mean, std = self.gaussian.phase(flat, clip)
            return mean.reshape(t_arr.shape), std.reshape(t_arr.shape)
        z = self.component_phases(flat)
        if clip:
            z = np.clip(z, 0.0, 1.0)
        mean = self.weights @ z
        var = self.weights @ (z - mean) ** 2
        if clip:  # weights summing to 1 + 1e-16 must not move the mean past an end
            mean = np.clip(mean, 0.0, 1.0)
        std = np.sqrt(np.maximum(var, 0.0))
        return mean.reshape(t_arr.shape), std.reshape(t_arr.shape)

    def alpha(self) -> tuple[float, float]:
        """Posterior mean and standard deviation of the temporal scaling alpha."""
        pm = self._resolved()
        if pm.gaussian is not None:
            mean, std = pm.gaussian.rate_moments()
            return mean * pm.duration, std * pm.duration
        a = pm.rates * pm.duration
        mean = float(pm.weights @ a)
        return mean, float(np.sqrt(max(pm.weights @ (a - mean) ** 2, 0.0)))

    @property
    def map_alpha(self) -> float:
        """The most probable temporal scaling (the mode of a Gaussian map's log-normal)."""
        pm = self._resolved()
        if pm.gaussian is not None:
            m_r, v_r = pm.gaussian.mean[1], pm.gaussian.cov[1, 1]
            return float(np.exp(m_r - v_r) * pm.duration)
        return float(pm.rates[np.argmax(pm.weights)] * pm.duration)

    def __repr__(self) -> str:
        if self.duration is None:
            return f"PhaseMap(alpha={float(self.weights @ self.alphas):.4g})"
        mean, std = self.alpha()
        kind = "gaussian" if self.gaussian is not None else f"{self.n_components} components"
        return f"PhaseMap({kind}, alpha={mean:.4g} ± {std:.4g}, D_nom={self.duration:.4g} s)"


def unchecked_map(
    offsets: FloatArray,
    rates: FloatArray,
    weights: FloatArray,
    duration: float | None,
    alphas: FloatArray | None = None,
) -> PhaseMap:
    """A :class:`PhaseMap` of arrays the package made itself, not validated again.

    For maps derived from a validated one or from a finite filter state (means with positive
    weights of finite values, non-negative rates), which a robot command builds after every
    sample; the arrays are frozen, not copied.
    """
    out = object.__new__(PhaseMap)
    fields = {
        "offsets": offsets,
        "rates": rates,
        "weights": weights,
        "duration": duration,
        "gaussian": None,
        "alphas": alphas,
    }
    for name, value in fields.items():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
        object.__setattr__(out, name, value)
    return out


def _gaussian_map(
    t_ref: float, mean: ArrayLike, cov: ArrayLike, duration: float
) -> tuple[PhaseMap, FloatArray]:
    """:meth:`PhaseMap.from_gaussian` and its nodes ``(z, log zdot)``, shape (25, 2)."""
    timing = GaussianTiming(float(t_ref), _frozen(mean), _frozen(cov))
    nodes = gauss_hermite_points(timing.mean, timing.cov)
    rates = np.exp(nodes[:, 1])
    offsets = nodes[:, 0] - rates * timing.t_ref
    weights = np.outer(GH_WEIGHTS, GH_WEIGHTS).reshape(-1)
    return PhaseMap(offsets, rates, weights, duration, timing), nodes


def grid_components(
    alphas: ArrayLike, log_density: ArrayLike, n_sub: int = DEFAULT_SUBDIVISIONS
) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
    """The components of :meth:`PhaseMap.from_grid`, as arrays (no map is built).

    Parameters
    ----------
    alphas, log_density, n_sub
        As :meth:`PhaseMap.from_grid`.

    Returns
    -------
    alpha : array, shape (n_components,)
        The sub-points' scalings.
    weights : array, shape (n_components,)
        Their probabilities, summing to one.
    node : array of int, shape (n_components,)
        Each one's nearest grid node (an index into ``alphas``).
    """
    alphas = np.asarray(alphas, dtype=np.float64)
    # nodes clamped to the same value (the grid's floor on alpha) count once
    alphas, first = np.unique(alphas, return_index=True)
    log_density = np.asarray(log_density, dtype=np.float64)[first]
    points, widths, node, cell, left, right = _refinement(alphas.tobytes(), n_sub)
    if alphas.size > 1:
        # Each cell takes the parabola centred on its higher node, so both cells beside
        # the best node use the parabola through it and its neighbours (a local Laplace
        # fit); far out in the tail, where the log density falls by thousands per cell,
        # no parabola may rise above its cell's nodes.
        use_left = log_density[cell] >= log_density[cell + 1]
        fine = np.where(use_left, left @ log_density, right @ log_density)
        cell_top = np.maximum(log_density[cell], log_density[cell + 1])
        far = cell_top < log_density.max() - 30.0
        fine = np.where(far, np.minimum(fine, cell_top), fine)
        # a posterior piled on an edge node says nothing of what lies beyond it: the
        # edge cell's profile mirrored past the edge, so the reported std is never zero
        # (the mean moves little; a flat cell there moved it by half a cell and cost the
        # grid 10 % on NuiSI's waving, whose people are faster than the grid)
        best = int(np.argmax(log_density))
        piled = np.exp(log_normalize(log_density))[best] > EDGE_PILE
        if best in (0, alphas.size - 1) and piled:
            inner = cell == (0 if best == 0 else alphas.size - 2)
            beyond = 2.0 * alphas[best] - points[inner]
            if beyond.min() > 0:
                points = np.concatenate([points, beyond])
                widths = np.concatenate([widths, widths[inner]])
                node = np.concatenate([node, np.full(beyond.size, best)])
                fine = np.concatenate([fine, fine[inner]])
    else:
        fine = log_density.copy()
    log_w = log_normalize(fine + np.log(widths))
    keep = log_w >= np.log(PRUNE_WEIGHT)
    weights = np.exp(log_w[keep])
    return points[keep], weights / weights.sum(), first[node[keep]]


def _label_order(key: FloatArray, labels: NDArray[np.intp]) -> NDArray[np.intp]:
    """``np.lexsort((key, labels))``, without the sort when the input is in that order.

    A grid's refined map comes out by hypothesis and by rate within each (up to the
    mirrored points past a piled edge); at a movement's start it holds thousands of
    components, whose sort took 0.4 of the compression's 2.2 ms. The check is linear, and
    the result is the same.
    """
    check = compiled_label_order()
    if check is not None:
        ordered = check(writable(key), writable(labels, np.intp))
    else:
        step = np.diff(labels)
        ordered = (step >= 0).all() and (np.diff(key)[step == 0] >= 0).all()
    return np.arange(key.size) if ordered else np.lexsort((key, labels))


def _first_heaviest(w: FloatArray, group: NDArray[np.intp]) -> NDArray[np.intp]:
    """Per group the position of its heaviest member, the first of equals, in linear time.

    ``group`` is sorted; the result is the first per group of
    ``np.lexsort((-w, group))``.
    """
    starts = np.flatnonzero(np.concatenate([[True], np.diff(group) != 0]))
    top = np.maximum.reduceat(w, starts)
    candidates = np.flatnonzero(w == top[group])
    first = np.concatenate([[True], np.diff(group[candidates]) != 0])
    return candidates[first]


def gaussian_components(
    t_ref: float,
    mean_s: FloatArray,
    cov_s: FloatArray,
    mean_w: FloatArray,
    cov_w: FloatArray | None,
    cross: FloatArray,
    duration: float,
    average: bool = True,
) -> tuple[PhaseMap, FloatArray, FloatArray | None]:
    """A Gaussian timing ``(z, log zdot)`` at ``t_ref`` with weights jointly Gaussian with it.

    Parameters
    ----------
    t_ref : float
        Seconds since onset.
    mean_s, cov_s : arrays, shapes (2,) and (2, 2)
    mean_w, cov_w : arrays, shapes (n_w,) and (n_w, n_w); ``cov_w`` None: means only
    cross : array, shape (2, n_w)
        ``Cov(timing, w)``.
    duration : float
        ``D_nom`` (s).
    average : bool
        True: the 25 Gauss-Hermite components (:meth:`PhaseMap.from_gaussian`) with the
        weights conditioned on each; False: one component at the mean phase and the median
        rate, with the marginal weights.

    Returns
    -------
    phase_map : PhaseMap
    means : array, shape (n_components, n_w)
    cov : array, shape (n_w, n_w), or None without ``cov_w``
    """
    if not average:
        rate = np.exp(mean_s[1])
        pm = PhaseMap(np.array([mean_s[0] - rate * t_ref]), np.array([rate]), np.ones(1), duration)
        return pm, mean_w[None, :], cov_w
    pm, nodes = _gaussian_map(t_ref, mean_s, cov_s, duration)
    means, cov = condition_on_nodes(mean_w, cov_w, mean_s, cov_s, cross, nodes)
    return pm, means, cov


def _censored_moments(mean: FloatArray, std: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Mean and variance of ``clip(x, 0, 1)`` for ``x ~ N(mean, std^2)`` (elementwise)."""
    safe = np.where(std > 0, std, 1.0)  # point masses are handled at the end
    a, b = (0.0 - mean) / safe, (1.0 - mean) / safe
    from scipy.special import ndtr  # scipy is imported on first use

    pa, pb = ndtr(a), ndtr(b)
    da, db = np.exp(-0.5 * a**2), np.exp(-0.5 * b**2)
    da, db = da / np.sqrt(2 * np.pi), db / np.sqrt(2 * np.pi)
    inside = pb - pa
    # E[x 1(a<u<b)] and E[x^2 1(a<u<b)] for x = mean + std u
    m1 = mean * inside + safe * (da - db)
    m2 = (mean**2 + safe**2) * inside + 2 * mean * safe * (da - db) + safe**2 * (a * da - b * db)
    first = m1 + (1.0 - pb)  # the mass above 1 sits at 1, below 0 at 0
    second = m2 + (1.0 - pb)
    var = second - first**2
    point = std <= 0
    first = np.where(point, np.clip(mean, 0.0, 1.0), first)
    var = np.where(point, 0.0, var)
    return first, np.maximum(var, 0.0)


@functools.lru_cache(maxsize=64)
def _refinement(alpha_bytes: bytes, n_sub: int) -> tuple[FloatArray, ...]:
    """Sub-points of a grid and their local quadratic interpolation matrices (cached).

    Returns ``points, widths, node, cell, left, right``: the sub-points (n_fine,), their
    widths, nearest node and cell, and two (n_fine, n_alpha) matrices that interpolate node
    values with the parabola through nodes ``(i - 1, i, i + 1)`` (``left``) or
    ``(i, i + 1, i + 2)`` (``right``) for a sub-point of cell ``[i, i + 1]``.
    """
    alphas = np.frombuffer(alpha_bytes, dtype=np.float64)
    n = alphas.size
    if n == 1:
        one = np.ones((1, 1))
        return alphas.copy(), np.ones(1), np.zeros(1, np.intp), np.zeros(1, np.intp), one, one
    frac = (np.arange(n_sub) + 0.5) / n_sub
    gaps = np.diff(alphas)
    points = (alphas[:-1, None] + frac[None, :] * gaps[:, None]).reshape(-1)
    widths = np.repeat(gaps / n_sub, n_sub)
    cell = np.repeat(np.arange(n - 1), n_sub)
    node = (cell + np.tile(frac >= 0.5, n - 1)).astype(np.intp)

    def parabola(first: NDArray[np.intp]) -> FloatArray:
        """Lagrange weights of the 3 nodes from ``first`` on (linear for a 2-node grid)."""
        matrix = np.zeros((points.size, n))
        rows = np.arange(points.size)
        idx = [np.clip(first + j, 0, n - 1) for j in range(min(3, n))]
        for j, ij in enumerate(idx):
            weight = np.ones(points.size)
            for m, im in enumerate(idx):
                if m != j:
                    weight *= (points - alphas[im]) / (alphas[ij] - alphas[im])
            matrix[rows, ij] += weight
        return matrix

    left = parabola(np.clip(cell - 1, 0, max(n - 3, 0)))
    right = parabola(np.clip(cell, 0, max(n - 3, 0)))
    out = (points, widths, node, cell, left, right)
    for arr in out:
        arr.setflags(write=False)
    return out
