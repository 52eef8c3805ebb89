"""Compiled construction of a grid's timing maps (numba), for the robot commands.

A robot command over the grid's timing belief needs, after every sample, the refined map of
each onset slot (:func:`phasefilter.model.phase_map.grid_components`: parabolas through the
log posterior between the alpha nodes, 32 sub-points per cell, each spread over the slot's
onset cell) and its compression to a few mass groups (:meth:`PhaseMap.compressed`). In numpy
that is a few dozen calls per slot on arrays of a few hundred to a few thousand components:
0.6-1 ms, most of it the calls themselves. The kernels here do the same arithmetic in one
pass each; the numpy code stays the reference (and what runs without numba), and the tests
hold the two equal.

``PHASEFILTER_KERNELS=numpy`` switches them off, as it does the bank kernel.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from phasefilter._core.kernels import _numba


@functools.cache
def _jit() -> Any:
    """The compiled module (:mod:`phasefilter._core.map_jit`), or None without numba."""
    if _numba() is None:
        return None
    from phasefilter._core import map_jit as _map_jit

    return _map_jit


def compiled_compression() -> Any:
    """The numba form of the grouping in :meth:`PhaseMap.compressed`, or None.

    ``kernel(order, weights, offsets, rates, alphas, labels, max_components)``: the
    components in ``order`` (by label, then rate), cut into consecutive groups of about
    ``1 / max_components`` of the mass and at every change of label (``labels`` empty:
    no labels). Returns the groups' mass, their weighted sums of offset, rate and alpha
    (``alphas`` empty: none), and each group's heaviest member (the first of equals).
    """
    jit = _jit()
    return None if jit is None else jit.compression


def compiled_label_order() -> Any:
    """The numba check of the order :meth:`PhaseMap.compressed` needs, or None.

    ``kernel(key, labels) -> bool``: labels nondecreasing and, within equal labels, the key
    nondecreasing.
    """
    jit = _jit()
    return None if jit is None else jit.label_ordered


def compiled_grid_map() -> Any:
    """The numba form of the grid's refined timing map of one task, or None.

    ``kernel(rows, slot, node, within, log_mass, onset, alphas, log_prior, t, shift,
    duration, n_sub, edge_pile, log_prune)``: ``rows`` the task's hypotheses (indices into
    the per-hypothesis arrays ``slot`` .. ``onset`` of the grid's state; a node of -1 is
    the waiting hypothesis), the task's alpha nodes and log prior density at them, the
    onset shifts of a slot's lattice cell. Returns the map's ``offsets, rates, weights,
    labels`` (each component's row): the arithmetic of
    :func:`phasefilter.model.phase_map.grid_components` per slot and of the grid's map over
    its slots.
    """
    jit = _jit()
    return None if jit is None else jit.grid_map


def compiled_grid_prediction_map() -> Any:
    """The grid's prediction map in one compiled call (a robot command's), or None.

    ``kernel(*args, max_components)`` with the arguments of :func:`compiled_grid_map`:
    that map compressed as :meth:`PhaseMap.compressed` does it (groups never across a row),
    ``offsets, rates, weights, rows, ok`` with each group's heaviest member's row; ``ok``
    False when the map is not in the order the compression reads (it is then the
    uncompressed map, for the caller to sort).
    """
    jit = _jit()
    return None if jit is None else jit.grid_prediction_map


def compiled_gaussian_sum_moments() -> Any:
    """The numba form of a Gaussian-sum timing's phase and alpha moments, or None.

    ``kernel(weights, mean, cov, grid, grid_w, t_ref, t, duration)`` with the components'
    weights (C,), ``(z, log zdot)`` means (C, 2) and covariances (C, 2, 2) at ``t_ref``, the
    standard tensor Gauss-Hermite nodes and weights: ``(phase_mean, phase_std, alpha_mean,
    alpha_std)`` of that map, the phase clipped to [0, 1] at the times ``t``, as
    :meth:`PhaseMap.phase` and :meth:`PhaseMap.alpha` give them.
    """
    jit = _jit()
    return None if jit is None else jit.gaussian_sum_moments


def compiled_task_moments_now() -> Any:
    """The numba form of every task's timing moments at the state's time, or None.

    ``kernel(within, task, n_tasks, floor, mean, cov, grid, grid_w, t_ref, durations, out,
    count)``: see :func:`phasefilter._core.map_jit.task_moments_now`.
    """
    jit = _jit()
    return None if jit is None else jit.task_moments_now


def warm_up_maps() -> None:
    """Load (or compile) the map kernels now, so that the first robot command does not."""
    grid_map = compiled_grid_map()
    if grid_map is None:
        return
    one = np.zeros(1, np.intp)
    args = (
        one,  # rows
        one,  # slot
        one,  # node
        np.zeros(1),  # within
        np.zeros(1),  # log_mass
        np.zeros(1),  # onset
        np.ones(1),  # alphas
        np.zeros(1),  # log_prior
        0.0,
        np.zeros(1),  # shift
        1.0,
        2,
        0.5,
        -27.0,
    )
    grid_map(*args)
    compiled_grid_prediction_map()(*args, 1)
    compiled_compression()(one, np.ones(1), np.zeros(1), np.ones(1), np.empty(0), one, 1)
    compiled_label_order()(np.zeros(1), one)
    compiled_gaussian_sum_moments()(
        np.ones(1), np.zeros((1, 2)), np.eye(2)[None], np.zeros((1, 2)), np.ones(1), 0.0,
        np.zeros(1), 1.0,
    )  # fmt: skip
    compiled_task_moments_now()(
        np.zeros(2), np.zeros(2, np.int64), 1, 0.0, np.zeros((2, 2)), np.stack([np.eye(2)] * 2),
        np.zeros((1, 2)), np.ones(1), 0.0, np.ones(1), np.empty((1, 4)), np.empty(1, np.int64),
    )  # fmt: skip
