"""Compiled hypothesis management of the banks (imported only when numba is used).

:func:`heaviest_per_group` picks the Gaussians the outlier gate asks
(:func:`phasefilter.inference.robust.candidates`), :func:`group_logsumexp` sums a mixture's
weights per task, and :func:`keep_mask` is the mixture's pruning rule
(:mod:`phasefilter.inference.mixture.prune`) with the slot cap of
:func:`phasefilter.inference.mixture.onsets.slot_cap` in one pass over the components (numpy
takes a dozen small calls and a loop per task for it, a sixth of an update at the start of a
trial); the numpy forms are the reference the tests hold them to.
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def keep_mask(within, task, n_tasks, mean, centre, limit, prune, onset, latent, max_slots):
    """Which components stay (bool array, shape (B,)), and whether the rule applied.

    Not applied (False; the caller's numpy form decides) when a weight is NaN.

    Parameters
    ----------
    within : array (B,)
        Log weights within the task.
    task : int array (B,)
    n_tasks : int
    mean : array (B, n)
        The components' means (column 1: the log rate); a mean with a non-finite entry goes.
    centre, limit : arrays (n_tasks,)
        A log rate further than ``limit`` from its task's ``centre`` goes.
    prune : float
        Nats below the task's best (finite).
    onset : array (B,)
        Each component's onset (s; inf: waiting); read only when ``latent``.
    max_slots : int
        Most onset slots a task keeps (its onset-0 slot and its best component's always).
    """
    B, n_state = mean.shape
    keep = np.empty(B, np.bool_)
    for b in range(B):
        if np.isnan(within[b]):
            return keep, False
    best = np.full(n_tasks, -np.inf)
    arg = np.full(n_tasks, -1)
    for b in range(B):
        k = task[b]
        if arg[k] < 0 or within[b] > best[k]:
            best[k], arg[k] = within[b], b
    any_kept = np.zeros(n_tasks, np.bool_)
    for b in range(B):
        w, k = within[b], task[b]
        ok = w >= best[k] - prune and np.isfinite(w)
        ok = ok and abs(mean[b, 1] - centre[k]) <= limit[k]
        for j in range(n_state):
            ok = ok and np.isfinite(mean[b, j])
        keep[b] = ok
        if ok:
            any_kept[task[b]] = True
    for k in range(n_tasks):  # the best of each task stays, whatever
        if arg[k] >= 0 and not any_kept[k]:
            keep[arg[k]] = True
    if not latent:
        return keep, True
    # the slot cap: per task its kept components' distinct onsets, by mass
    for k in range(n_tasks):
        rows = np.empty(B, np.int64)
        n = 0
        for b in range(B):
            if task[b] == k and keep[b] and np.isfinite(onset[b]):
                rows[n] = b
                n += 1
        if n <= max_slots:
            continue
        values = np.sort(onset[rows[:n]])
        onsets = np.empty(n)
        m = 0
        for i in range(n):
            if m == 0 or values[i] != onsets[m - 1]:
                onsets[m] = values[i]
                m += 1
        if m <= max_slots:
            continue
        onsets = onsets[:m]
        mass = np.full(m, -np.inf)
        slot = np.searchsorted(onsets, onset[rows[:n]])
        for i in range(n):
            mass[slot[i]] = np.logaddexp(mass[slot[i]], within[rows[i]])
        for j in range(m):
            if onsets[j] == 0.0:
                mass[j] = np.inf
        top = arg[k]
        if np.isfinite(onset[top]):
            j = np.searchsorted(onsets, onset[top])
            if j < m:
                mass[j] = np.inf
        order = np.argsort(-mass, kind="mergesort")  # stable, as the reference's
        evicted = np.zeros(m, np.bool_)
        for j in range(max_slots, m):
            evicted[order[j]] = True
        for i in range(n):
            if evicted[slot[i]]:
                keep[rows[i]] = False
    return keep, True


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def heaviest_per_group(log_weight, group, n_groups, per_group):
    """Indices (sorted) of the ``per_group`` heaviest entries of each group, ties by index.

    The rule of :func:`phasefilter.inference.robust.candidates` (which Gaussians the outlier
    gate asks) for weights without NaN: one stable sort instead of a lexsort and its
    bookkeeping.
    """
    order = np.argsort(-log_weight, kind="mergesort")
    taken = np.zeros(n_groups, np.int64)
    keep = np.zeros(log_weight.shape[0], np.bool_)
    for i in order:
        g = group[i]
        if taken[g] < per_group:
            keep[i] = True
            taken[g] += 1
    return np.flatnonzero(keep)


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def group_logsumexp(log_weight, group, n_groups):
    """``log sum exp`` of the weights of each group, array shape (n_groups,) (-inf if empty)."""
    top = np.full(n_groups, -np.inf)
    for i in range(log_weight.shape[0]):
        if log_weight[i] > top[group[i]]:
            top[group[i]] = log_weight[i]
    total = np.zeros(n_groups)
    for i in range(log_weight.shape[0]):
        g = group[i]
        if np.isfinite(top[g]):
            total[g] += np.exp(log_weight[i] - top[g])
    out = np.empty(n_groups)
    for g in range(n_groups):
        out[g] = top[g] + np.log(total[g]) if np.isfinite(top[g]) else top[g]
    return out
