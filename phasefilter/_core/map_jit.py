"""The numba kernels of :mod:`phasefilter._core.map_kernels` (imported only when numba is used).

Module-level functions, so that numba's on-disk cache holds them and the calls between them
(a closure's jitted helpers are compiled again in every process).
"""

import math

import numba
import numpy as np

from phasefilter._core.basis_jit import sqrt_factor_2x2
from phasefilter._core.prune_jit import group_logsumexp


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def compression(order, weights, offsets, rates, alphas, labels, max_components):
    """See :func:`phasefilter._core.map_kernels.compiled_compression`."""
    n = order.shape[0]
    with_labels = labels.shape[0] > 0
    with_alphas = alphas.shape[0] > 0
    mass = np.zeros(n)
    offset = np.zeros(n)
    rate = np.zeros(n)
    alpha = np.zeros(n)
    heaviest = np.empty(n, dtype=np.intp)
    top = np.empty(n)
    total = 0.0
    g = -1
    last_bin = -1
    last_label = 0
    for i in range(n):
        c = order[i]
        w = weights[c]
        centre = total + w - 0.5 * w  # numpy: cumsum(w) - 0.5 w
        total += w
        b = min(int(centre * max_components), max_components - 1)
        new = i == 0 or b != last_bin or (with_labels and labels[c] != last_label)
        if new:
            g += 1
            heaviest[g] = c
            top[g] = w
        elif w > top[g]:
            heaviest[g] = c
            top[g] = w
        last_bin = b
        if with_labels:
            last_label = labels[c]
        mass[g] += w
        offset[g] += w * offsets[c]
        rate[g] += w * rates[c]
        if with_alphas:
            alpha[g] += w * alphas[c]
    g += 1
    return mass[:g], offset[:g], rate[:g], alpha[:g], heaviest[:g]


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def label_ordered(key, labels):
    """See :func:`phasefilter._core.map_kernels.compiled_label_order`."""
    for i in range(1, key.shape[0]):
        if labels[i] < labels[i - 1] or (labels[i] == labels[i - 1] and key[i] < key[i - 1]):
            return False
    return True


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def log_sum_exp(values):
    """``log sum exp(values)``, shifted by the largest (-inf or inf as it is)."""
    top = -np.inf
    for v in values:
        top = max(top, v)
    if not np.isfinite(top):
        return top
    total = 0.0
    for v in values:
        total += np.exp(v - top)
    return top + np.log(total)


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def stable_order(key):
    """``np.argsort(key, kind="stable")``, by insertion.

    Linear on the nearly sorted keys here (rows come by slot and node), and seconds quicker
    to compile than numba's sorts.
    """
    order = np.arange(key.shape[0])
    for i in range(1, key.shape[0]):
        current = order[i]
        j = i - 1
        while j >= 0 and key[order[j]] > key[current]:
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = current
    return order


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def refine(alphas, density, n_sub, edge_pile, log_prune):
    """One slot: sub-point alphas, log weights (normalised) and nearest node, pruned."""
    n = alphas.shape[0]
    if n == 1:
        return alphas.copy(), np.zeros(1), np.zeros(1, dtype=np.intp)
    n_fine = (n - 1) * n_sub
    points = np.empty(n_fine + n_sub)
    log_w = np.empty(n_fine + n_sub)
    near = np.empty(n_fine + n_sub, dtype=np.intp)
    cells = np.empty(n_fine, dtype=np.intp)
    best = 0  # the first largest (np.argmax), in a loop: quicker to compile
    for i in range(1, n):
        if density[i] > density[best]:
            best = i
    top = density[best]
    last = max(n - 3, 0)
    p = 0
    k = min(3, n)
    idx = np.empty(3, dtype=np.intp)
    scaled = np.empty(3)
    for c in range(n - 1):
        gap = alphas[c + 1] - alphas[c]
        log_width = np.log(gap / n_sub)
        lower, upper = density[c], density[c + 1]
        cell_top = max(lower, upper)
        # the cell's parabola: through its higher node and that node's neighbours (the
        # nodes first .. first + 2; a line for 2 nodes), in Lagrange form
        first = min(max(c - 1, 0), last) if lower >= upper else min(max(c, 0), last)
        for j in range(k):
            idx[j] = min(max(first + j, 0), n - 1)
        for i in range(k):  # the Lagrange weights' denominators, with the node values
            denominator = 1.0
            for m in range(k):
                if m != i:
                    denominator *= alphas[idx[i]] - alphas[idx[m]]
            scaled[i] = density[idx[i]] / denominator
        for j in range(n_sub):
            frac = (j + 0.5) / n_sub
            point = alphas[c] + frac * gap
            fine = 0.0
            for i in range(k):
                weight = scaled[i]
                for m in range(k):
                    if m != i:
                        weight *= point - alphas[idx[m]]
                fine += weight
            if cell_top < top - 30.0:
                fine = min(fine, cell_top)
            points[p] = point
            log_w[p] = fine + log_width
            near[p] = c + 1 if frac >= 0.5 else c
            cells[p] = c
            p += 1
    # a posterior piled on an edge node: the edge cell mirrored past the edge
    if best == 0 or best == n - 1:
        mass_top = np.exp(density[best] - log_sum_exp(density))
        edge_cell = 0 if best == 0 else n - 2
        lowest = np.inf
        for q in range(n_fine):
            if cells[q] == edge_cell:
                lowest = min(lowest, 2.0 * alphas[best] - points[q])
        if mass_top > edge_pile and lowest > 0:
            for q in range(n_fine):
                if cells[q] == edge_cell:
                    points[p] = 2.0 * alphas[best] - points[q]
                    log_w[p] = log_w[q]
                    near[p] = best
                    p += 1
    total = log_sum_exp(log_w[:p])
    keep = 0
    for q in range(p):
        value = log_w[q] - total
        if value >= log_prune:
            points[keep] = points[q]
            log_w[keep] = value
            near[keep] = near[q]
            keep += 1
    return points[:keep], log_w[:keep], near[:keep]


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def grid_map(
    task_rows,
    slot_of,
    node_of,
    within_of,
    log_mass_of,
    onset_of,
    alphas,
    log_prior,
    t,
    shift,
    duration,
    n_sub,
    edge_pile,
    log_prune,
):
    """See :func:`phasefilter._core.map_kernels.compiled_grid_map`."""
    # the task's rows by slot, and by node within a slot (a waiting row, node -1, first)
    key = np.empty(task_rows.shape[0], dtype=np.int64)
    for i in range(task_rows.shape[0]):
        r = task_rows[i]
        key[i] = slot_of[r] * (alphas.shape[0] + 1) + node_of[r] + 1
    rows = task_rows[stable_order(key)]
    node = node_of[rows]
    within = within_of[rows]
    log_mass = log_mass_of[rows]
    onset = onset_of[rows]
    n_rows = rows.shape[0]
    starts = np.empty(n_rows + 1, dtype=np.intp)
    n_slots = 0
    for i in range(n_rows):
        if i == 0 or slot_of[rows[i]] != slot_of[rows[i - 1]]:
            starts[n_slots] = i
            n_slots += 1
    starts[n_slots] = n_rows
    n_alpha = alphas.shape[0]
    n_shift = shift.shape[0]
    # each slot's components in a row of fixed-size buffers (no lists: numba compiles
    # those slowly); a slot has at most n_sub points per cell and one mirrored cell
    width = max(n_alpha * n_sub, 1)
    part_alpha = np.empty((n_slots, width))
    part_weight = np.empty((n_slots, width))
    part_label = np.empty((n_slots, width), dtype=np.intp)
    part_size = np.zeros(n_slots, dtype=np.intp)
    first_label = np.empty(n_slots, dtype=np.intp)
    slot_mass = np.empty(n_slots)
    slot_onset = np.empty(n_slots)
    slot_atom = np.zeros(n_slots, dtype=np.bool_)
    u_alpha = np.empty(n_alpha)
    u_density = np.empty(n_alpha)
    u_first = np.empty(n_alpha, dtype=np.intp)
    for s in range(n_slots):
        a, b = starts[s], starts[s + 1]
        waiting = node[a] < 0  # every alpha, from now on
        m = n_alpha if waiting else b - a
        if waiting:
            slot_mass[s] = within[a] + log_mass[a]
            slot_onset[s] = t
        else:
            slot_mass[s] = log_sum_exp(within[a:b] + log_mass[a:b])
            slot_onset[s] = onset[a]
            slot_atom[s] = onset[a] == 0.0
        # nodes clamped to the same alpha (the grid's floor) count once: the first
        n_u = 0
        for i in range(m):
            j = i if waiting else node[a + i]
            value = alphas[j]
            if n_u == 0 or value != u_alpha[n_u - 1]:
                u_alpha[n_u] = value
                u_density[n_u] = (within[a] if waiting else within[a + i]) + log_prior[j]
                u_first[n_u] = i
                n_u += 1
        points, log_w, near = refine(u_alpha[:n_u], u_density[:n_u], n_sub, edge_pile, log_prune)
        weights = np.exp(log_w)
        weights /= weights.sum()
        size = points.shape[0]
        part_size[s] = size
        for q in range(size):
            part_alpha[s, q] = points[q]
            part_weight[s, q] = weights[q]
            part_label[s, q] = rows[a] if waiting else rows[a + u_first[near[q]]]
        first_label[s] = part_label[s, 0]
    # the slots by their first row; each slot's weight normalised over the task
    order = stable_order(first_label)
    top = slot_mass.max()
    shifted = slot_mass - (top if np.isfinite(top) else 0.0)
    log_norm = shifted - np.log(np.exp(shifted).sum())
    size = 0
    for s in range(n_slots):
        size += part_size[s] * n_shift
    offsets = np.empty(size)
    rates = np.empty(size)
    out_w = np.empty(size)
    out_label = np.empty(size, dtype=np.intp)
    q = 0
    total = 0.0
    for s in order:
        scale = np.exp(log_norm[s])
        for c in range(part_size[s]):
            rate = part_alpha[s, c] / duration
            weight = part_weight[s, c] * scale / n_shift
            if weight <= 0.0:  # underflowed: not a component
                continue
            for i in range(n_shift):
                cell = slot_onset[s] + (0.0 * shift[i] if slot_atom[s] else shift[i])
                offsets[q] = -rate * cell + 0.0
                rates[q] = rate
                out_w[q] = weight
                out_label[q] = part_label[s, c]
                total += weight
                q += 1
    return offsets[:q], rates[:q], out_w[:q] / total, out_label[:q]


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def grid_prediction_map(
    task_rows,
    slot_of,
    node_of,
    within_of,
    log_mass_of,
    onset_of,
    alphas,
    log_prior,
    t,
    shift,
    duration,
    n_sub,
    edge_pile,
    log_prune,
    max_components,
):
    """See :func:`phasefilter._core.map_kernels.compiled_grid_prediction_map`."""
    offsets, rates, weights, labels = grid_map(
        task_rows,
        slot_of,
        node_of,
        within_of,
        log_mass_of,
        onset_of,
        alphas,
        log_prior,
        t,
        shift,
        duration,
        n_sub,
        edge_pile,
        log_prune,
    )
    if offsets.shape[0] <= max_components:
        return offsets, rates, weights, labels, True
    if not label_ordered(rates, labels):
        return offsets, rates, weights, labels, False
    order = np.arange(offsets.shape[0])
    mass, offset, rate, _, heaviest = compression(
        order, weights, offsets, rates, np.empty(0), labels, max_components
    )
    return offset / mass, rate / mass, mass / mass.sum(), labels[heaviest], True


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def gaussian_sum_moments(weights, mean, cov, grid, grid_w, t_ref, t, duration):
    """Phase moments at ``t`` (clipped to [0, 1]) and alpha moments of a Gaussian sum.

    The arithmetic of the mixture's phase map (each component's tensor Gauss-Hermite nodes
    ``grid`` of its ``(z, log zdot)`` Gaussian at ``t_ref``, weights ``weights[c] *
    grid_w[n]``) and of :meth:`PhaseMap.phase` / :meth:`PhaseMap.alpha` on it, without
    forming the map: returns ``(phase_mean (m,), phase_std (m,), alpha_mean, alpha_std)``.
    """
    C, n = weights.size, grid_w.size
    z = np.empty((C * n,))
    rate = np.empty((C * n,))
    w = np.empty((C * n,))
    for c in range(C):
        a = cov[c, 0, 0]
        b = 0.5 * (cov[c, 0, 1] + cov[c, 1, 0])
        d = cov[c, 1, 1]
        s00, s01, s10, s11 = sqrt_factor_2x2(a, b, d)
        for j in range(n):
            g0, g1 = grid[j, 0], grid[j, 1]
            i = c * n + j
            z[i] = mean[c, 0] + g0 * s00 + g1 * s01
            rate[i] = np.exp(mean[c, 1] + g0 * s10 + g1 * s11)
            w[i] = weights[c] * grid_w[j]
    m = t.size
    phase_mean = np.empty(m)
    phase_std = np.empty(m)
    for k in range(m):
        dt = t[k] - t_ref
        s = 0.0
        for i in range(C * n):
            s += w[i] * min(max(z[i] + rate[i] * dt, 0.0), 1.0)
        v = 0.0
        for i in range(C * n):
            e = min(max(z[i] + rate[i] * dt, 0.0), 1.0) - s
            v += w[i] * e * e
        phase_mean[k] = min(max(s, 0.0), 1.0)
        phase_std[k] = np.sqrt(max(v, 0.0))
    s = 0.0
    for i in range(C * n):
        s += w[i] * rate[i] * duration
    v = 0.0
    for i in range(C * n):
        e = rate[i] * duration - s
        v += w[i] * e * e
    return phase_mean, phase_std, s, np.sqrt(max(v, 0.0))


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def censored_moments_one(mean, std):
    """Mean and variance of ``clip(x, 0, 1)``, ``x ~ N(mean, std^2)`` (as ``_censored_moments``)."""
    if not std > 0.0:
        return min(max(mean, 0.0), 1.0), 0.0
    a, b = (0.0 - mean) / std, (1.0 - mean) / std
    pa, pb = 0.5 * math.erfc(-a / np.sqrt(2.0)), 0.5 * math.erfc(-b / np.sqrt(2.0))
    da = np.exp(-0.5 * a * a) / np.sqrt(2.0 * np.pi)
    db = np.exp(-0.5 * b * b) / np.sqrt(2.0 * np.pi)
    inside = pb - pa
    m1 = mean * inside + std * (da - db)
    m2 = (mean * mean + std * std) * inside + 2.0 * mean * std * (da - db)
    m2 += std * std * (a * da - b * db)
    first = m1 + (1.0 - pb)
    second = m2 + (1.0 - pb)
    return first, max(second - first * first, 0.0)


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False)
def task_moments_now(within, task, n_tasks, floor, mean, cov, grid, grid_w, t_ref, durations,
                     out, count):  # fmt: skip
    """Every task's :func:`gaussian_sum_moments` at ``t_ref``, its members picked here.

    Task ``k``'s members are the components with ``task == k`` whose weight within the task
    (``exp(within)`` normalised) is at least ``floor`` times the heaviest's, renormalised:
    the mixture bank's ``_members``. ``out[k]`` gets ``(phase mean, phase std, alpha mean,
    alpha std)`` and ``count[k]`` the number of members (a lone member's moments are its
    Gaussian's exact ones, as ``GaussianTiming`` gives them; ``out[k]`` is left alone, and
    ``count[k]`` is 0, for a task without a member of finite weight).
    """
    C = within.shape[0]
    t_now = np.array([t_ref])
    idx = np.empty(C, np.int64)
    w = np.empty(C)
    lse = group_logsumexp(within, task, n_tasks)
    for k in range(n_tasks):
        count[k] = 0
        if not np.isfinite(lse[k]):  # no member of finite weight: the caller's own path
            continue
        n_k = 0
        heaviest = 0.0
        for c in range(C):
            if task[c] == k:
                idx[n_k] = c
                w[n_k] = np.exp(within[c] - lse[k])
                heaviest = max(heaviest, w[n_k])
                n_k += 1
        kept = 0
        mass = 0.0
        for i in range(n_k):
            if w[i] >= floor * heaviest:
                idx[kept] = idx[i]
                w[kept] = w[i]
                mass += w[i]
                kept += 1
        count[k] = kept
        if kept == 1:  # a lone Gaussian: its exact moments (GaussianTiming's)
            c = idx[0]
            rate = np.exp(mean[c, 1] + 0.5 * cov[c, 1, 1])
            rate_std = np.sqrt(np.expm1(cov[c, 1, 1])) * rate
            z, z_var = censored_moments_one(mean[c, 0], np.sqrt(max(cov[c, 0, 0], 0.0)))
            out[k, 0], out[k, 1] = z, np.sqrt(max(z_var, 0.0))
            out[k, 2], out[k, 3] = rate * durations[k], rate_std * durations[k]
            continue
        if kept == 0:
            continue
        wk = np.empty(kept)
        mk = np.empty((kept, 2))
        ck = np.empty((kept, 2, 2))
        for i in range(kept):
            c = idx[i]
            wk[i] = w[i] / mass
            mk[i, 0], mk[i, 1] = mean[c, 0], mean[c, 1]
            ck[i, 0, 0], ck[i, 0, 1] = cov[c, 0, 0], cov[c, 0, 1]
            ck[i, 1, 0], ck[i, 1, 1] = cov[c, 1, 0], cov[c, 1, 1]
        pm, ps, a, a_std = gaussian_sum_moments(wk, mk, ck, grid, grid_w, t_ref, t_now,
                                                durations[k])  # fmt: skip
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = pm[0], ps[0], a, a_std
    return True
