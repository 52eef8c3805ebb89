"""The recursive alpha grid's state and the plan of its next update (immutable)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phasefilter._core import reprs as _repr
from phasefilter._core.types import FloatArray
from phasefilter.inference.grid.onsets import (
    GridHypotheses,
)
from phasefilter.inference.grid.slots import (
    Seed,
    SlotReplay,
)
from phasefilter.model.correlation import (
    EvidenceCount,
)


@dataclass(frozen=True, slots=True)
class GridFilterState:
    """Per-hypothesis Gaussian over the human weight blocks and running log-likelihood.

    Row ``h`` is the hypothesis ``hypotheses`` describes (task, alpha node, onset); without
    a latent onset ``h = k * n_alpha + i`` is task k at grid value i.

    Attributes
    ----------
    mean : array, shape (n_hypotheses, n_human * n_basis)
    cov : array, shape (n_hypotheses, n_human * n_basis, n_human * n_basis)
    loglik : array, shape (n_hypotheses,)
        ``log p(y_1..j | hypothesis)`` so far (chain rule of the increments).
    n_observed : int
        Scalar components observed so far.
    t : float
        Time of the latest sample (s on the stream's clock).
    n_outliers : int
        Samples the outlier gate kept out (:mod:`phasefilter.inference.robust`).
    timing : array, shape (n_hypotheses,), optional
        The tempered evidence ``sum_j w_j log p(y_j | y_<j, hypothesis)`` that the timing
        posterior is made of (:mod:`phasefilter.model.correlation`); None: ``loglik``.
    t_seen : float
        Time of the latest sample with an observed component (``-inf``: none yet).
    hypotheses : GridHypotheses
        Task, alpha node, onset and prior mass of every row.
    next_onset : float
        The next onset lattice point to spawn a slot at (s; ``inf``: none).
    replay : SlotReplay, optional
        The seeds of the coarse onset slots and the samples since
        (:mod:`phasefilter.inference.grid.slots`); None: every slot is full.
    settled : bool
        Whether the rows already are what the evidence decided (the slots it ruled out
        dropped, those it turned to refined): true after :meth:`GridBank.predict`, so that
        a prediction before an update changes nothing the update would not.
    evidence : EvidenceCount
        The samples taken and their timing weights: the power of the task evidence
        (:class:`phasefilter.model.correlation.EvidenceCount`).
    """

    mean: FloatArray
    cov: FloatArray
    loglik: FloatArray
    n_observed: int = 0
    t: float = 0.0
    n_outliers: int = 0
    timing: FloatArray | None = None
    t_seen: float = -np.inf
    hypotheses: GridHypotheses | None = None
    next_onset: float = np.inf
    replay: SlotReplay | None = None
    settled: bool = False
    evidence: EvidenceCount = EvidenceCount()

    def __repr__(self) -> str:
        return _repr.state(self, "n_hypotheses")

    @property
    def within(self) -> FloatArray:
        """The evidence that ranks the timing hypotheses within their task."""
        return self.loglik if self.timing is None else self.timing


@dataclass(frozen=True, slots=True)
class _Plan:
    """What a grid state becomes at the next time, before that sample is taken.

    Attributes
    ----------
    hypotheses : GridHypotheses
        The main rows (kept, then spawned), then every refined slot's full rows.
    rows : array of int, or None
        The state's row each main row continues (None: every row as it is, nothing new).
    next_onset : float
    replay : SlotReplay or None
        The coarse slots' seeds, refined ones removed and spawned ones added.
    refined : list of Seed
        The coarse slots to refine, in the order of their rows.
    """

    hypotheses: GridHypotheses
    rows: NDArray[np.intp] | None
    next_onset: float
    replay: SlotReplay | None
    refined: list[Seed]
