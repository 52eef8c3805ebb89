"""What keeps every estimator sane on a real stream: the outlier gate (SPEC section 10).

A motion-capture stream has marker swaps and tracking glitches. Before a sample enters a
filter, each of its Gaussians (grid hypothesis, Kalman filter, mixture component) measures
the squared Mahalanobis distance of the sample's innovation,

    d^2 = v^T S^-1 v,   v = y - h(x),   S = H P H^T + R,

which follows a chi-square law with ``m`` degrees of freedom (``m`` observed components)
when the Gaussian is right. A sample that no Gaussian of any task explains, ``d^2`` above
the chi-square quantile of tail probability ``gate`` for all of them, is gated: it is
counted (``n_outliers`` in the state and the belief) and never enters a state. The gate's
default tail probability, 1e-20 (``d^2`` beyond 96 for three components: ten standard
deviations), leaves a wide margin for real skeleton data, whose residuals the model
describes only roughly (on NuiSI's protocol 2, 1e-9 and no gate at all gave the same errors);
a glitch of a marker swap or a tracking loss, metres off against centimetres of noise, lies
far beyond it.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import compiled_heaviest_per_group, writable
from phasefilter._core.types import FloatArray

#: The gate's default tail probability (0 or None switches the gate off).
DEFAULT_GATE = 1e-20
#: Per task, the gate asks the heaviest this many Gaussians (the light ones cannot decide).
GATE_CANDIDATES = 8


@functools.lru_cache(maxsize=64)
def gate_threshold(n_components: int, tail: float) -> float:
    """The chi-square quantile with ``n_components`` degrees of freedom and tail ``tail``."""
    from scipy.special import chdtri  # scipy.special loads fast; scipy.stats does not

    return float(chdtri(n_components, tail))


def check_gate(gate: float | None) -> float:
    """A gate's tail probability in [0, 1) (0 = no gate); ``ValueError`` otherwise."""
    if gate is None:
        return 0.0
    if isinstance(gate, bool) or not isinstance(gate, int | float) or not 0.0 <= gate < 1.0:
        raise ValueError(f"Expected gate as a tail probability in [0, 1) or None, got {gate!r}")
    return float(gate)


def candidates(
    log_weight: FloatArray, group: NDArray[np.intp], per_group: int = GATE_CANDIDATES
) -> NDArray[np.intp]:
    """Indices of the ``per_group`` heaviest Gaussians of each group (task), sorted.

    The gate measures only these: a sample that the most probable hypotheses of every task
    reject is an outlier whatever the negligible ones say, and the cost stays bounded.
    Compiled when numba is there (:func:`phasefilter._core.prune_jit.heaviest_per_group`);
    the lexsort below is its reference, and decides where a weight is NaN.
    """
    kernel = compiled_heaviest_per_group()
    if kernel is not None and log_weight.size and not np.isnan(log_weight).any():
        group = writable(group, np.int64)
        return kernel(writable(log_weight), group, int(group.max()) + 1, per_group)
    order = np.lexsort((-log_weight, group))  # by group, heaviest first
    sorted_groups = group[order]
    starts = np.searchsorted(sorted_groups, sorted_groups, side="left")
    rank = np.arange(order.size) - starts
    return np.sort(order[rank < per_group])


def gated(d2: FloatArray, n_components: int, gate: float) -> bool:
    """Whether a sample is an outlier for every Gaussian (``gate`` 0: never)."""
    if gate <= 0.0 or d2.size == 0:
        return False
    return bool(np.nanmin(d2) > gate_threshold(n_components, gate))


def screen(
    gate: float,
    d2: FloatArray,
    log_weight: FloatArray,
    group: NDArray[np.intp],
    n_components: int,
) -> tuple[bool, NDArray[np.intp], FloatArray]:
    """One sample through the gate: (an outlier?, the Gaussians asked, their ``d^2``).

    Parameters
    ----------
    gate : float
        Tail probability (0: nobody is asked, nothing is an outlier).
    d2 : array, shape (B,)
        Every Gaussian's squared innovation distance (:func:`innovation_distance`; the
        compiled update fills it as it goes, ``structured_update(..., d2=)``).
    log_weight, group : arrays, shape (B,)
        Pick the :func:`candidates` asked.
    n_components : int
        Observed components of the sample.
    """
    if gate <= 0.0:
        return False, np.zeros(0, np.intp), np.zeros(0)
    ask = candidates(log_weight, group)
    return gated(d2[ask], n_components, gate), ask, d2[ask]
