"""The alpha grid: the nodes of the temporal-scaling posterior and their prior masses.

The core of a grid is ``n_alpha`` nodes spread over the alpha prior widened by ``widen``.
Two layouts (``spacing``):

- ``"log"`` (the default): evenly spaced in log alpha over ``mu exp(+-LOG_SPAN s_w)``,
  ``s_w`` the log-scale std of the widened prior, each node's mass the prior density times
  its cell's width. Speed is a scale: a node gap of x % in alpha is a phase error of x % of
  the phase wherever it lies, so the gaps are the same everywhere. With few nodes its ends
  lie far out and the centre, where the typical person is, goes thin: with 2-10 nodes the
  quantiles below gave a smaller error (``experiments.alpha_samples``; equal at 35).
- ``"quantile"``: the ``(k + 0.5) / A`` quantiles of the widened normal, as in the paper.
  The core points are then themselves a (stratified) sample of a widened prior ``q``; the
  prior mass of point k is the importance weight ``N(alpha_k; mu, s^2) / q(alpha_k)``,
  normalised. With ``widen = 1`` and no tails all masses are equal and the posterior is
  the normalised likelihood over a prior sample. Adding the prior density on top of a
  quantile grid (as a literal reading of SPEC section 5 suggests) would count the prior
  twice. Its nodes crowd the prior's centre (4 % apart in alpha on the toy tasks) and thin
  out in its tails (17-28 % apart 1.5x slower than the slowest demo), where the likelihood
  of a person that slow is no less sharp: there the grid was 4 stds off on the toy tasks
  (phase coverage 0.32 on people 1.25-1.6x slower or faster than every demonstration,
  ``experiments.calibration``'s "beyond" case; 0.856 with 35 log-spaced nodes).

Beyond the core, tail points reach people slower or faster than every demonstration
(:func:`alpha_grid`'s ``reach``) under a heavy-tailed prior (:func:`_alpha_grid`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from phasefilter._core.linalg import LOG_2PI
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_choice, check_int, check_scalar
from phasefilter.model.phase_map import log_normalize
from phasefilter.model.promp import InteractionModel

#: Core nodes per task. With the log spacing 35 nodes (gaps of 6-8 % in alpha on the toy
#: tasks) kept the constant-speed phase coverage of the 25 quantile nodes (0.911 against
#: 0.900, ``experiments.calibration``); 25 log-spaced nodes gave 0.856.
DEFAULT_N_ALPHA = 35
DEFAULT_WIDEN = 1.5
SPACINGS = ("log", "quantile")
DEFAULT_SPACING = "log"
#: The log-spaced core spans this many log-scale stds of the widened prior either side.
LOG_SPAN = 2.5
#: Tail points reach people this many times slower / faster than every demonstration; the
#: default, 1, adds none. With 2 the grid tracks toy trials 1.5x faster than every demo
#: (0.1-0.3 phase error at 30-250 stds without), but on NuiSI v2 (real skeletons) it cost
#: recognition (1.00 -> 0.91 at 30-50 % observed), alpha coverage (0.45 -> 0.36) and up to
#: 30 % on the authors' protocol: wrong tasks fit better at extreme speeds too.
DEFAULT_REACH = 1.0
#: Largest spacing of tail points in log alpha.
TAIL_STEP = 0.15
MIN_ALPHA_FRACTION = 0.05


@dataclass(frozen=True, slots=True)
class AlphaGrid:
    """Grid of temporal scalings with their prior log-masses.

    Attributes
    ----------
    alphas : array, shape (n_alpha,)
        Increasing, positive.
    log_prior : array, shape (n_alpha,)
        Normalised log prior mass of each grid point.
    log_prior_density : array, shape (n_alpha,), optional
        ``log N(alpha_k; mu_alpha, sigma_alpha^2)``: the prior density at the points, from
        which the posterior is made continuous between them (:class:`phasefilter.PhaseMap`).
    """

    alphas: FloatArray
    log_prior: FloatArray
    log_prior_density: FloatArray | None = None

    def __repr__(self) -> str:
        return (
            f"AlphaGrid(n_alpha={self.alphas.size}, alpha={self.alphas[0]:.4g}.."
            f"{self.alphas[-1]:.4g})"
        )

    @property
    def n_alpha(self) -> int:
        """Number of grid points A."""
        return int(self.alphas.shape[0])


def alpha_grid(
    model: InteractionModel,
    n_alpha: int = DEFAULT_N_ALPHA,
    widen: float = DEFAULT_WIDEN,
    reach: float = DEFAULT_REACH,
    n_tail: int | None = None,
    spacing: str = DEFAULT_SPACING,
) -> AlphaGrid:
    """Deterministic alpha grid from the model's prior (cached per prior and size).

    Parameters
    ----------
    model : InteractionModel
    n_alpha : int
        Number of core grid points A >= 1; A = 1 gives the prior mean.
    widen : float >= 1
        The core covers the prior widened by this factor: ``N(mu, (widen sigma)^2)``.
    reach : float >= 1
        Tail points cover people up to ``reach`` times slower than the slowest and faster
        than the fastest demonstration (``model.info["durations"]``) where the core does not
        reach so far; 1 (or a model without durations, or ``n_alpha = 1``) gives the core
        alone. The tails carry a heavy-tailed prior (:func:`_alpha_grid`).
    n_tail : int, optional
        Number of tail points (default: as many as keep them at most ``TAIL_STEP`` apart in
        log alpha); :func:`alpha_grids` gives every task of a bank the same number.
    spacing : {"log", "quantile"}
        The core's layout (see the module's notes): evenly spaced in log alpha over
        ``mu exp(+-2.5 s_w)`` (``s_w`` the log-scale std of the widened prior), or the
        ``(k + 0.5) / A`` quantiles of the widened normal (kept above ``0.05 mu``).

    Returns
    -------
    AlphaGrid
        The tail points below, the ``n_alpha`` core points, the tail points above.
    """
    n_alpha = check_int(n_alpha, "n_alpha", minimum=1)
    widen = check_scalar(widen, "widen", minimum=1.0)
    reach = check_scalar(reach, "reach", minimum=1.0)
    spacing = check_choice(spacing, "spacing", SPACINGS)
    durations = model.info.get("durations")
    span = None
    if durations and reach > 1.0 and n_alpha > 1:
        demo_alphas = model.duration / np.asarray(durations, dtype=np.float64)
        span = (float(demo_alphas.min()), float(demo_alphas.max()), len(durations))
    return _alpha_grid(
        model.alpha_mean, model.alpha_std, n_alpha, widen, reach, span, n_tail, spacing
    )


def alpha_grids(
    models: Sequence[InteractionModel],
    n_alpha: int = DEFAULT_N_ALPHA,
    widen: float = DEFAULT_WIDEN,
    reach: float = DEFAULT_REACH,
    spacing: str = DEFAULT_SPACING,
) -> list[AlphaGrid]:
    """One grid per model, all of one size (a filter bank stacks them).

    Each task gets as many tail points as the task that needs most (its tails are then
    more finely spaced), so the recursive grid and the batch ``recognize`` of a library
    use the same points.
    """
    grids = [alpha_grid(m, n_alpha, widen, reach, spacing=spacing) for m in models]
    n_tail = max(g.n_alpha for g in grids) - check_int(n_alpha, "n_alpha", minimum=1)
    if all(g.n_alpha == n_alpha + n_tail for g in grids):
        return grids
    return [alpha_grid(m, n_alpha, widen, reach, n_tail, spacing) for m in models]


def _cell_widths(points: FloatArray) -> FloatArray:
    """Widths of the cells between midpoints of increasing ``points`` (half cells at the ends)."""
    edges = np.concatenate([[points[0]], 0.5 * (points[1:] + points[:-1]), [points[-1]]])
    return np.diff(edges)


def _normal_logpdf(x: FloatArray, mu: float, sigma: float) -> FloatArray:
    return -0.5 * ((x - mu) / sigma) ** 2 - np.log(sigma) - 0.5 * LOG_2PI


def tail_points(
    core: FloatArray, low: float, high: float, n_total: int | None = None
) -> tuple[FloatArray, FloatArray]:
    """Points beyond the core out to ``low`` and ``high``, evenly spaced in log alpha.

    Default: on each side the fewest points at most ``TAIL_STEP`` apart (none on a side the
    core already covers). With ``n_total`` (at least that default count) the extra points
    go to the sides in proportion to their length, or past ``high`` when neither side has
    any. Returns ``(below, above)``, each increasing.
    """
    length = np.array([np.log(core[0] / low), np.log(high / core[-1])]).clip(min=0.0)
    count = np.ceil(length / TAIL_STEP - 1e-9).astype(int)
    if n_total is not None and n_total > count.sum():
        extra = n_total - int(count.sum())
        if length.sum() > 0:
            share = np.floor(extra * length / length.sum()).astype(int)
            share[int(np.argmax(length))] += extra - int(share.sum())
        else:
            share = np.array([0, extra])
            length = np.array([0.0, extra * TAIL_STEP])
        count = count + share
    below = core[0] * np.exp(-length[0] * np.arange(count[0], 0, -1) / max(count[0], 1))
    above = core[-1] * np.exp(length[1] * np.arange(1, count[1] + 1) / max(count[1], 1))
    return below, above


@functools.lru_cache(maxsize=256)
def _alpha_grid(
    mu: float,
    sigma: float,
    n_alpha: int,
    widen: float,
    reach: float = 1.0,
    span: tuple[float, float, int] | None = None,
    n_tail: int | None = None,
    spacing: str = DEFAULT_SPACING,
) -> AlphaGrid:
    """The grid; ``span`` = (slowest demo alpha, fastest, number of demos) adds the tails.

    The prior is ``(1 - eps) N(mu, sigma^2) + eps LogUniform(low / reach, high * reach)``
    with ``eps = 1 / (M + 1)`` for M demonstrations: a new person lies beyond the slowest
    or the fastest of M demonstrations with probability ``2 / (M + 1)`` whatever the
    distribution of speeds, and a normal fitted to so few carries too little of that (a
    person 1.5x slower than every demo of a tight task is 5 prior stds out). A quantile
    core point k has the mass ``p(alpha_k) / q(alpha_k) / A`` (the importance weight of a
    quantile point of ``q = N(mu, (widen sigma)^2)``); a log-spaced core point and a tail
    point ``p(alpha_k)`` times its cell's width. Without tails the masses are those of the
    normal prior alone.
    """
    from scipy.special import ndtri  # the normal quantile; scipy is imported on first use

    if n_alpha == 1:
        core = np.array([mu])
    elif spacing == "log":
        s_w = np.sqrt(np.log1p((widen * sigma / mu) ** 2))
        core = mu * np.exp(LOG_SPAN * s_w * np.linspace(-1.0, 1.0, n_alpha))
    else:
        levels = (np.arange(n_alpha) + 0.5) / n_alpha
        core = mu + widen * sigma * ndtri(levels)
        core = np.maximum(core, MIN_ALPHA_FRACTION * mu)
    if spacing == "log" and n_alpha > 1:
        # "q" of a midpoint rule: the mass density + log(width) = density - q - log(A)
        q = -np.log(_cell_widths(core) * n_alpha)
    else:
        q = _normal_logpdf(core, mu, widen * sigma)
    if span is None:
        density = _normal_logpdf(core, mu, sigma)
        alphas, log_mass = core, log_normalize(density - q)
    else:
        low, high, n_demos = span
        lo, hi = max(low / reach, MIN_ALPHA_FRACTION * mu), high * reach
        below, above = tail_points(core, lo, hi, n_tail)
        hi = max(hi, above[-1]) if above.size else hi
        alphas = np.concatenate([below, core, above])
        eps = 1.0 / (n_demos + 1.0)
        broad = np.where(alphas <= hi * (1 + 1e-12), 1.0 / (alphas * np.log(hi / lo)), 0.0)
        broad[alphas < lo * (1 - 1e-12)] = 0.0
        normal = np.exp(_normal_logpdf(alphas, mu, sigma))
        with np.errstate(divide="ignore"):
            density = np.log((1.0 - eps) * normal + eps * broad)
        width = _cell_widths(alphas)
        core_mass = density[below.size : below.size + n_alpha] - q - np.log(n_alpha)
        tail_mass = density + np.log(np.maximum(width, 1e-300))
        log_mass = (
            tail_mass
            if spacing == "log"
            else np.concatenate(
                [tail_mass[: below.size], core_mass, tail_mass[below.size + n_alpha :]]
            )
        )
        log_mass = log_normalize(log_mass)
    for arr in (alphas, log_mass, density):
        arr.setflags(write=False)
    return AlphaGrid(alphas, log_mass, density)
