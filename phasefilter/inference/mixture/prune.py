"""Hypothesis management of the mixture: which components a sample's update keeps.

A component is dropped when its weight within its task falls more than ``prune`` nats
below the task's best, when its log rate lies outside the prior's plausible range
(``|log zdot - centre| > limit``), or when it is not finite; a task's best component always
stays, and a task keeps the :data:`~phasefilter.inference.mixture.onsets.MAX_SLOTS` onset
slots of most mass (:func:`~phasefilter.inference.mixture.onsets.slot_cap`). The rule runs
compiled (:mod:`phasefilter._core.prune_jit`) when numba is there; :func:`reference_keep`
is its numpy form, which the tests hold it to.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import compiled_keep_mask, writable
from phasefilter._core.types import FloatArray
from phasefilter.inference.mixture.onsets import MAX_SLOTS, slot_cap
from phasefilter.inference.mixture.state import MixtureState


def keep_mask(
    state: MixtureState,
    n_tasks: int,
    rate_centre: FloatArray,
    rate_limit: FloatArray,
    prune: float,
) -> NDArray[np.bool_]:
    """The components of ``state`` the pruning rule keeps, array of bool shape (C,).

    ``rate_centre`` and ``rate_limit`` (n_tasks,) bound each task's plausible log rates;
    ``prune`` (nats) is the weight floor below a task's best.
    """
    kernel = compiled_keep_mask()
    if kernel is not None:
        latent = state.onset is not None
        keep, applied = kernel(
            writable(state.within),
            writable(state.task, np.int64),
            n_tasks,
            writable(state.mean),
            rate_centre,
            rate_limit,
            float(prune),
            writable(state.onset) if latent else np.zeros(0),
            latent,
            MAX_SLOTS,
        )
        if applied:
            return keep
    return reference_keep(state, n_tasks, rate_centre, rate_limit, prune)


def reference_keep(
    state: MixtureState,
    n_tasks: int,
    rate_centre: FloatArray,
    rate_limit: FloatArray,
    prune: float,
) -> NDArray[np.bool_]:
    """The numpy form of :func:`keep_mask` (same arguments and result)."""
    within = state.within
    centre, limit = rate_centre[state.task], rate_limit[state.task]
    plausible = np.abs(state.mean[:, 1] - centre) <= limit
    finite = np.isfinite(state.mean).all(axis=1)
    best = np.full(n_tasks, -np.inf)
    np.maximum.at(best, state.task, within)
    keep = (within >= best[state.task] - prune) & plausible
    keep &= np.isfinite(within) & finite
    for k in range(n_tasks):  # the best of each task stays, whatever
        members = np.flatnonzero(state.task == k)
        if members.size and not keep[members].any():
            keep[members[np.argmax(within[members])]] = True
    if state.onset is not None:
        slot_cap(state.task, state.onset, within, keep)
    return keep
