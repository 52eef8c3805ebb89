"""The recursive alpha grid's timing belief as a phase map (SPEC section 9).

Per task, the alpha posterior over every onset slot made continuous between the grid nodes
(:meth:`phasefilter.PhaseMap.from_grid`): the compiled construction, its numpy reference,
and the map a forecast averages over (the heaviest components).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import writable
from phasefilter._core.map_kernels import (
    compiled_grid_map,
    compiled_grid_prediction_map,
)
from phasefilter._core.types import FloatArray
from phasefilter.inference.grid.posterior import (
    PREDICTION_COMPONENTS,
)
from phasefilter.inference.grid.state import GridFilterState
from phasefilter.model.phase_map import (
    DEFAULT_SUBDIVISIONS,
    EDGE_PILE,
    PRUNE_WEIGHT,
    PhaseMap,
    grid_components,
    log_normalize,
    unchecked_map,
)

#: Where in its lattice cell a slot's onset may lie (in lattice steps): a discrete uniform
#: over the cell (std 0.27 steps against 0.29 for the continuous one).
ONSET_CELL = np.array([-1.0, 0.0, 1.0]) / 3.0


class GridMaps:
    """The phase-map readings of :class:`~phasefilter.inference.grid.bank.GridBank` (a mixin)."""

    __slots__ = ()

    def phase_map(self, state: GridFilterState, k: int) -> PhaseMap:
        """The continuous timing posterior of task ``k`` over its onsets and alphas."""
        return self._full_map(state, k)[0]

    def _full_map(self, state: GridFilterState, k: int) -> tuple[PhaseMap, NDArray[np.intp]]:
        """Task ``k``'s refined phase map and its components' rows, built once per state.

        Per onset slot, the continuous alpha posterior of its hypotheses
        (:meth:`PhaseMap.from_grid`), shifted to start at the slot's onset and weighted by
        the slot's posterior mass; the waiting hypothesis is the alpha prior starting now.
        The belief's timing, the edge check and the robot prediction after one sample all
        need it; states are immutable, so the latest state's map is kept per task.
        """
        memo = self._maps.get(k)
        if memo is not None and memo[0] is state:
            return memo[1]
        value = self._build_map(state, k)
        self._maps[k] = (state, value)
        return value

    def _build_map(self, state: GridFilterState, k: int) -> tuple[PhaseMap, NDArray[np.intp]]:
        kernel = compiled_grid_map()
        if kernel is None:
            return self._reference_map(state, k)
        offsets, rates, weights, labels = kernel(*self._map_args(state, k))
        return PhaseMap(offsets, rates, weights, float(self.durations[k])), labels

    def _map_args(self, state: GridFilterState, k: int) -> tuple:
        """The compiled map kernels' arguments for task ``k`` (:func:`compiled_grid_map`)."""
        hyp = state.hypotheses
        return (
            writable(self._rows(state, k), np.intp),
            writable(hyp.slot, np.intp),
            writable(hyp.node, np.intp),
            writable(state.within),
            writable(hyp.log_mass),
            writable(hyp.onset),
            writable(self.alphas[k]),
            writable(self.log_prior_density[k]),
            float(state.t),
            writable(self._onset_shift()),
            float(self.durations[k]),
            DEFAULT_SUBDIVISIONS,
            EDGE_PILE,
            float(np.log(PRUNE_WEIGHT)),
        )

    def _onset_shift(self) -> FloatArray:
        """A slot stands for the onsets of its lattice cell: the shifts spread over it (s)."""
        return self.onset_prior.step * ONSET_CELL if self.onset_prior.latent else np.zeros(1)

    def _reference_map(self, state: GridFilterState, k: int) -> tuple[PhaseMap, NDArray[np.intp]]:
        """:meth:`_build_map` in numpy (without numba; the compiled one's reference)."""
        hyp, rows = state.hypotheses, self._rows(state, k)
        within = state.within
        duration = float(self.durations[k])
        lpd = self.log_prior_density[k]
        parts = []
        for s in np.unique(hyp.slot[rows]):
            r = rows[hyp.slot[rows] == s]
            if hyp.node[r[0]] < 0:  # waiting: every alpha, from now on
                nodes = np.arange(self.n_alpha)
                values = np.full(self.n_alpha, within[r[0]])
                mass = within[r[0]] + hyp.log_mass[r[0]]
                onset, labels = state.t, np.full(self.n_alpha, r[0])
            else:
                r = r[np.argsort(hyp.node[r])]
                nodes = hyp.node[r]  # every node, or a coarse slot's few
                values = within[r]
                mass = logsumexp(values + hyp.log_mass[r])
                onset, labels = float(hyp.onset[r[0]]), r
            alpha, weights, node = grid_components(self.alphas[k, nodes], values + lpd[nodes])
            parts.append((alpha / duration, weights, labels[node], onset, mass))
        # by row: a slot's components come by row and by rate, so the compression of the
        # prediction map finds them in its order and need not sort them
        parts.sort(key=lambda part: int(part[2][0]))
        log_w = log_normalize(np.array([p[4] for p in parts]))
        # a slot stands for the onsets of its lattice cell: spread evenly over it (the
        # std of the phase then holds the lattice's resolution, alpha (t - t_0) / D_nom);
        # not the clock's own onset, an atom of the prior (spread, the grid's constant-speed
        # coverage went from 0.911 to 1.000: stds too wide)
        shift = self._onset_shift()

        def cell(onset: float, labels: NDArray[np.intp]) -> FloatArray:
            atom = onset == 0.0 and hyp.node[labels[0]] >= 0
            return onset + (0.0 * shift if atom else shift)

        rates = np.concatenate([np.repeat(p[0], shift.size) for p in parts])
        offsets = np.concatenate(
            [-np.repeat(p[0], shift.size) * np.tile(cell(p[3], p[2]), p[0].size) for p in parts]
        )
        weights = np.concatenate(
            [
                np.repeat(p[1] * np.exp(w) / shift.size, shift.size)
                for p, w in zip(parts, log_w, strict=True)
            ]
        )
        labels = np.concatenate([np.repeat(p[2], shift.size) for p in parts])
        keep = weights > 0
        weights = weights[keep] / weights[keep].sum()
        return PhaseMap(offsets[keep] + 0.0, rates[keep], weights, duration), labels[keep]

    def _prediction_map(
        self, state: GridFilterState, k: int, average: bool
    ) -> tuple[PhaseMap, NDArray[np.intp]]:
        """The map a prediction uses and each component's row.

        ``average``: the refined map compressed to ``PREDICTION_COMPONENTS`` mass groups
        (never across rows); otherwise the most probable hypothesis at its known timing
        (the paper's plug-in; a waiting one at its prior's most probable alpha, from now).
        """
        if average:
            memo = self._maps.get(k)
            fused = compiled_grid_prediction_map()
            if fused is not None and (memo is None or memo[0] is not state):
                # a robot command right after a sample: the compressed map in one call,
                # the same arithmetic as the full map's compression below
                offsets, rates, weights, rows, ok = fused(
                    *self._map_args(state, k), PREDICTION_COMPONENTS
                )
                if ok:
                    return unchecked_map(offsets, rates, weights, float(self.durations[k])), rows
            full, labels = self._full_map(state, k)
            pm, representative = full.compressed(PREDICTION_COMPONENTS, labels)
            return pm, labels[representative]
        h = self._best(state, k, state.within)
        hyp = state.hypotheses
        if hyp.node[h] >= 0:
            rate, onset = float(hyp.rate[h]), float(hyp.onset[h])
        else:
            rate = float(self._rates[k, np.argmax(self.log_prior[k])])
            onset = state.t
        pm = PhaseMap(
            np.array([-rate * onset + 0.0]), np.array([rate]), np.ones(1), float(self.durations[k])
        )
        return pm, np.array([h])


def logsumexp(values: FloatArray) -> float:
    """``log sum exp(values)`` of a non-empty 1-D array (its maximum when that is not finite)."""
    top = float(np.max(values))
    if not np.isfinite(top):
        return top
    return top + float(np.log(np.exp(values - top).sum()))
