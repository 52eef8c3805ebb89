"""Late onset slots start coarse, and are made the full grid, exactly, when the data turn to them.

With a latent onset (:mod:`phasefilter.inference.grid.onsets`) a stream at rest keeps up to
``MAX_SLOTS`` onset slots per task. With every alpha node in each, a sample at rest cost
about eight times the onset-free grid's (6.5 ms against 0.8 ms for 3 tasks x 35 nodes). Yet
while the person rests, the samples say next to nothing about the speed of a movement that
has not begun. So a late slot is spawned with ``SLOT_NODES`` nodes of its task's grid
(:func:`coarse_nodes`: evenly spread, both edges included; each carries the prior mass of
the fine nodes nearest to it, :func:`coarse_log_prior`), and becomes the full grid as soon
as it matters: when its best hypothesis outweighs its task's waiting one and lies within
``REFINE_NATS`` of the task's best (:func:`slots_to_refine`).

The refinement is exact, not an interpolation. A slot's Gaussians are a function of the
waiting Gaussian it was copied from and of the samples since its onset, so the copy (its
:class:`Seed`) and those samples are kept (:class:`SlotReplay`) and replayed through every
node (:func:`replay`). A refined slot equals, to rounding, the slot that the full grid would
have held since its onset (``tests/inference/test_grid.py``). Only a slot still coarse is an
approximation: its alpha posterior is sampled at fewer nodes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.types import FloatArray, IntArray
from phasefilter.inference.grid.increments import grid_step
from phasefilter.model.correlation import timing_weight

#: Alpha nodes of a late slot until it is refined. 12 were tried: the calibration's late-onset
#: and streaming coverage is then that of full slots (0.922 / 0.611 against 0.900 / 0.589),
#: but an update on a clock started early costs 2.49 ms instead of 1.75 ms (3 tasks x 35
#: nodes, ``experiments.latent_onset``'s streams).
SLOT_NODES = 7
#: Most slots refined by one sample (the heaviest first; the others wait for the next): at
#: a movement's start every task's recent onsets qualify at once, and replaying them all in
#: one sample took up to 50 ms. 1 was tried: the update's p99 on the bench trials fell from
#: 18.6 to 11-13 ms, but the calibration's late-onset coverage from 0.889 / 0.885 to 0.833
#: / 0.807 (seeds 1 / 11, 90 trials; phase error 0.0107 -> 0.0137 / 0.0108 -> 0.0148): a
#: slot left coarse for a few samples more misses the alpha the data want.
MAX_REFINE = 3
#: A coarse slot whose best hypothesis comes this close (nats) to its task's best, and
#: outweighs the task's waiting hypothesis, is refined. A coarse slot can miss the peak of
#: a sharp alpha likelihood by a few nats (its nodes are about 6 fine cells apart), so this
#: is wider than that, and narrower than the onsets' pruning (10 nats).
REFINE_NATS = 8.0


def coarse_nodes(n_alpha: int, n_nodes: int) -> IntArray:
    """``n_nodes`` indices evenly spread over ``0 .. n_alpha - 1``, both ends included."""
    if n_nodes >= n_alpha:
        return np.arange(n_alpha)
    return np.unique(np.round(np.linspace(0, n_alpha - 1, max(n_nodes, 2))).astype(np.intp))


def coarse_log_prior(log_prior: FloatArray, nodes: IntArray) -> FloatArray:
    """The prior log mass each coarse node carries: its nearest fine nodes', summed.

    Parameters
    ----------
    log_prior : array, shape (n_tasks, n_alpha)
        The grids' prior log masses.
    nodes : array of int, shape (n_nodes,)

    Returns
    -------
    array, shape (n_tasks, n_nodes)
        Per task the masses sum to the grid's.
    """
    fine = np.arange(log_prior.shape[1])
    nearest = np.argmin(np.abs(fine[:, None] - nodes[None, :]), axis=1)  # ties: the lower
    out = np.full((log_prior.shape[0], nodes.size), -np.inf)
    for j in range(nodes.size):
        group = log_prior[:, nearest == j]
        top = group.max(axis=1)
        out[:, j] = top + np.log(np.exp(group - top[:, None]).sum(axis=1))
    return out


@dataclass(frozen=True, slots=True)
class Seed:
    """What a coarse slot was copied from: its task's waiting hypothesis at its onset.

    Attributes
    ----------
    slot : int
        The slot's id (:attr:`phasefilter.inference.grid.onsets.GridHypotheses.slot`).
    task : int
    onset : float
        The slot's onset (s on the stream's clock).
    log_onset : float
        The prior log mass of the onset (without the alpha node's).
    mean : array, shape (n,)
    cov : array, shape (n, n)
    loglik : float
    timing : float or None
        The waiting hypothesis' evidence (and tempered evidence) then.
    first : int
        Index of the first sample the slot took (``SlotReplay.n_next`` at its spawn).
    """

    slot: int
    task: int
    onset: float
    log_onset: float
    mean: FloatArray
    cov: FloatArray
    loglik: float
    timing: float | None
    first: int


@dataclass(frozen=True, slots=True)
class SlotReplay:
    """The seeds of a grid state's coarse slots and the samples they took since.

    Attributes
    ----------
    seeds : mapping of slot id to Seed
        Never modified: a state that changes them holds a new mapping.
    samples : tuple of (index, t, y, dt)
        The accepted samples from the oldest seed's first on: their index, time (s), the
        sample (shape (n_human,), NaN = not observed) and the time since the sample before
        (the tempering weight's argument, :func:`phasefilter.model.correlation.timing_weight`).
    n_next : int
        Index the next accepted sample gets.
    """

    seeds: Mapping[int, Seed] = dataclasses.field(default_factory=dict)
    samples: tuple[tuple[int, float, FloatArray, float], ...] = ()
    n_next: int = 0

    def keeping(self, slots: IntArray) -> SlotReplay:
        """Without the seeds of slots not in ``slots`` (pruned or refined)."""
        alive = set(slots.tolist())
        if all(s in alive for s in self.seeds):
            return self
        seeds = {s: seed for s, seed in self.seeds.items() if s in alive}
        return dataclasses.replace(self, seeds=seeds)._trimmed()

    def without(self, slots: list[int]) -> SlotReplay:
        """Without the seeds of ``slots`` (refined)."""
        seeds = {s: seed for s, seed in self.seeds.items() if s not in slots}
        return dataclasses.replace(self, seeds=seeds)._trimmed()

    def adding(self, new: Mapping[int, Seed]) -> SlotReplay:
        """With the seeds of newly spawned coarse slots."""
        return dataclasses.replace(self, seeds={**self.seeds, **new}) if new else self

    def logged(self, t: float, y: FloatArray, dt: float) -> SlotReplay:
        """After one more accepted sample (kept only while a coarse slot may replay it)."""
        if not self.seeds:
            return SlotReplay(self.seeds, (), self.n_next + 1)
        kept = np.array(y, dtype=np.float64)  # a copy: the caller may reuse its buffer
        kept.setflags(write=False)
        samples = (*self.samples, (self.n_next, t, kept, dt))
        return SlotReplay(self.seeds, samples, self.n_next + 1)

    def _trimmed(self) -> SlotReplay:
        if not self.seeds:
            return dataclasses.replace(self, samples=())
        first = min(seed.first for seed in self.seeds.values())
        drop = 0
        while drop < len(self.samples) and self.samples[drop][0] < first:
            drop += 1
        return dataclasses.replace(self, samples=self.samples[drop:]) if drop else self


def replay(
    seeds: Sequence[Seed],
    samples: tuple[tuple[int, float, FloatArray, float], ...],
    basis: Callable[[FloatArray], FloatArray],
    rates: FloatArray,
    noise_var: FloatArray,
    noise_time: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]:
    """The slots of ``seeds`` begun at every alpha node, after the samples since their onsets.

    All slots in one pass, one compiled update per sample for all of them (up to
    ``MAX_REFINE`` slots replay at a movement's start, each through every sample since its
    onset). The rows are stacked in the order of ``seeds``, which must be sorted by
    ``first``: a slot joins the stack at its first sample, its rows starting from its seed,
    so a sample updates the leading rows. Every row's arithmetic is that of its slot
    replayed alone. Measured against the slots one by one, the update's p99 on the bench
    trials did not move beyond noise (18.9 / 19.7 against 17.0 / 20.9 ms): the compiled
    update, not the Python around it, is the cost of a replay.

    Parameters
    ----------
    seeds : sequence of Seed, sorted by ``first``
    samples : the :attr:`SlotReplay.samples`
    basis : callable, ``basis(z) -> psi`` of shape (B, N)
    rates : array, shape (n_tasks, n_alpha)
        Every task's phase rates (1/s).
    noise_var : array, shape (n_tasks, n_human)
    noise_time : array, shape (n_tasks,)
        Residual correlation times (s).

    Returns
    -------
    mean (S n_alpha, n), cov (S n_alpha, n, n), loglik (S n_alpha,), timing or None
    """
    firsts = [seed.first for seed in seeds]
    if firsts != sorted(firsts):
        raise ValueError(f"Expected seeds sorted by their first sample, got {firsts}")
    A, S = rates.shape[1], len(seeds)
    task = np.repeat([seed.task for seed in seeds], A)
    onset = np.repeat([seed.onset for seed in seeds], A)
    row_rates = rates[task, np.tile(np.arange(A), S)]
    noise = noise_var[task]
    seed_mean = np.stack([seed.mean for seed in seeds])
    seed_cov = np.stack([seed.cov for seed in seeds])
    loglik = np.repeat([seed.loglik for seed in seeds], A).astype(np.float64)
    timing = None
    if seeds[0].timing is not None:
        timing = np.repeat([seed.timing for seed in seeds], A).astype(np.float64)
    mean, cov = seed_mean[:0], seed_cov[:0]  # the joined slots' rows (none yet)
    joined = 0  # slots joined
    for index, t, y, dt in samples:
        n_slots = int(np.searchsorted(firsts, index, side="right"))
        if n_slots == 0:
            continue
        rows = n_slots * A
        source = None
        if n_slots > joined:  # new slots' rows continue their seeds (gathered by the update)
            fresh = np.repeat(np.arange(joined, n_slots), A) - joined + mean.shape[0]
            source = np.concatenate([np.arange(mean.shape[0]), fresh])
            mean = np.concatenate([mean, seed_mean[joined:n_slots]])
            cov = np.concatenate([cov, seed_cov[joined:n_slots]])
            joined = n_slots
        lead = slice(0, rows)
        mean, cov, increment = grid_step(
            basis, row_rates[lead], mean, cov, noise[lead], t - onset[lead], y, None, source
        )
        loglik[lead] = loglik[lead] + increment
        if timing is not None:
            weight = timing_weight(dt, noise_time)[task[lead]]  # per task, as the grid's
            timing[lead] = timing[lead] + weight * increment
    if joined < S:  # slots without a sample since their onset: their seeds at every node
        mean = np.concatenate([mean, np.repeat(seed_mean[joined:], A, axis=0)])
        cov = np.concatenate([cov, np.repeat(seed_cov[joined:], A, axis=0)])
    return mean, cov, loglik, timing


def slots_to_refine(
    slot: IntArray,
    task: IntArray,
    waiting: NDArray[np.bool_],
    joint: FloatArray,
    coarse: Mapping[int, Seed],
    n_tasks: int,
) -> list[int]:
    """The coarse slots the data now turn to (see the module's description).

    Parameters
    ----------
    slot, task : arrays of int, shape (n_hypotheses,)
    waiting : array of bool, shape (n_hypotheses,)
        The waiting hypotheses.
    joint : array, shape (n_hypotheses,)
        Ranking weight within the task (evidence plus prior log mass).
    coarse : mapping of slot id to Seed
        The slots still coarse.
    n_tasks : int
    """
    if not coarse:
        return []
    task_best = np.full(n_tasks, -np.inf)
    np.maximum.at(task_best, task, joint)
    task_waiting = np.full(n_tasks, -np.inf)
    np.maximum.at(task_waiting, task[waiting], joint[waiting])
    ids = np.fromiter(coarse, np.intp, len(coarse))
    member = np.isin(slot, ids)
    order = np.argsort(ids)
    position = order[np.searchsorted(ids, slot[member], sorter=order)]
    best = np.full(ids.size, -np.inf)
    np.maximum.at(best, position, joint[member])
    k = np.array([coarse[int(s)].task for s in ids])
    wanted = np.flatnonzero((best >= task_waiting[k]) & (best >= task_best[k] - REFINE_NATS))
    heaviest = wanted[np.argsort(-(best[wanted] - task_best[k[wanted]]), kind="stable")]
    return [int(s) for s in ids[heaviest[:MAX_REFINE]]]
