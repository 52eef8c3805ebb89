"""The onset of the movement as a latent variable of the alpha grid (SPEC section 5.3).

A stream's clock may start before the person moves: a recording that opens at rest, a live
stream switched on early. The grid then carries, per task, hypotheses of the form (onset
``t_0``, alpha): phase ``z = alpha (t - t_0) / D_nom``, held at 0 (the bases' start pose)
before ``t_0``, which is what a person waiting to start looks like.

The prior over the onset: at the clock's ``t = 0`` with probability ``aligned``, otherwise
after an exponential delay of mean ``mean`` seconds, on a lattice of step ``step``
seconds. It is evaluated lazily, as a change point: one *waiting* hypothesis per task holds
the person at rest (phase 0 whatever alpha, so one Gaussian serves every alpha) and the
prior mass of every later onset; as the clock passes a lattice point it hands the share
``h = 1 - exp(-step / mean)`` of its mass to a new *slot*, one hypothesis per alpha node,
each a copy of the waiting Gaussian. Before its onset a slot's phase is 0, so the copies are
exactly the hypotheses the full (onset, alpha) grid would hold.

The count stays bounded: a slot (all its alpha nodes together) whose best hypothesis falls
``prune`` nats below its task's best is dropped, and so is the waiting hypothesis once the
movement is under way (no slot is spawned for that task afterwards); a task keeps the
``MAX_SLOTS`` slots of most mass (and always the one of its best hypothesis). Single alpha
nodes are never dropped: tried at 15 nats, the onset-free grid's phase coverage on toy
streams fell from 0.77 to 0.60 (a node the early samples ruled out was wanted later).
Without pruning (``prune=inf``) the grid equals the full grid over the onsets passed so
far (``tests/inference/test_grid.py`` checks it against the onset-free grid run on shifted
clocks).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from phasefilter._core.types import FloatArray, IntArray
from phasefilter._core.validation import check_scalar

#: Onset lattice step (s). At 0.05 s the grid ran about twice as long per sample on a stream
#: that starts at rest, for an onset error that the tests' two-sample target already meets
#: at 0.1 s (between lattice points the slots' posterior interpolates).
DEFAULT_STEP = 0.1
#: Mean of the exponential prior over the delay of a late onset (s). NuiSI's raw recordings
#: open with 0.3-3.6 s at rest.
DEFAULT_MEAN = 1.0
#: Prior probability that the clock starts at the onset.
DEFAULT_ALIGNED = 0.5
#: Slots whose best hypothesis is this far (nats) below their task's best are dropped: a
#: posterior share below 5e-5 each. At 10 instead of 15 the calibration's grid cases (90
#: trials each, seeds 1 and 11) kept their phase coverage within 0.004 and their error
#: within 0.002, ``experiments.latent_onset``'s streams and both NuiSI protocols their
#: numbers exactly, and the update (bench trials, 3 tasks) fell from 1.43 to 1.17 ms median;
#: at 7 one late-onset check of seed 11 went wrong (NEES 1.59 -> 2.59).
DEFAULT_PRUNE = 10.0
#: Most onset slots a task keeps (the heaviest); the waiting hypothesis is not counted.
#: A slow start looks like rest: for a person slower than every demo every later onset fits
#: a nat or two better than the true one until the movement shows, so the slots must span
#: the whole slow start. With 8 (0.8 s of onsets) such a person lost the true onset and was
#: read as a later, faster one; on toy streams 4.5 / 6 / 7 s long (demos 1.9-4.6 s) on
#: clocks started 0.5-2 s early, every 3rd sample, 36 checks each, the phase coverage was
#: 0.86 / 0.47 / 0.36 with 8, 0.97 / 0.92 / 0.53 with 12, 0.97 / 0.94 / 0.86 with 16 and
#: 0.97 / 0.94 / 0.92 with 24; the calibration's late-onset case (90 trials, seed 1) 0.889
#: with 8 and 0.974 with 16. The price (50 Hz streams at rest, then moving, 3 tasks): update
#: median 2.0 -> 2.8 ms, p99 24 -> 45 ms (more slots to refine as the movement starts).
#: Tried instead: 8 slots thinned by merging neighbours (the onset posterior reduced like a
#: Gaussian mixture, each merged slot's mass handed on): coverage 0.72 on those streams.
#: Tried 4 (``experiments.latent_onset``): the phase coverage on clocks started 0.2-3 s early
#: fell from 0.88 to 0.48 (the right onset was evicted before the movement told the slots
#: apart).
MAX_SLOTS = 16
#: Most slots spawned by one sample (after a long gap only the latest onsets are kept; the
#: older ones predict the end pose long since, like the latest of them).
MAX_SPAWN = MAX_SLOTS


@dataclass(frozen=True, slots=True)
class OnsetPrior:
    """The onset prior of a grid; ``step == 0``: the clock starts at the onset (no latent onset).

    Attributes
    ----------
    step : float
        Lattice step (s), >= 0.
    mean : float
        Mean delay (s) of an onset after ``t = 0``, > 0.
    aligned : float
        Probability of the onset at ``t = 0``, in (0, 1].
    prune : float
        Slots this many nats below their task's best are dropped (``inf``: never).
    """

    step: float = DEFAULT_STEP
    mean: float = DEFAULT_MEAN
    aligned: float = DEFAULT_ALIGNED
    prune: float = DEFAULT_PRUNE

    def __post_init__(self) -> None:
        object.__setattr__(self, "step", check_scalar(self.step, "onset_step", minimum=0.0))
        mean = check_scalar(self.mean, "onset_mean", 0.0, strict_min=True)
        object.__setattr__(self, "mean", mean)
        aligned = check_scalar(self.aligned, "aligned", 0.0, strict_min=True)
        if aligned > 1.0:
            raise ValueError(f"Expected aligned as a probability in (0, 1], got {aligned}")
        object.__setattr__(self, "aligned", aligned)
        prune = self.prune
        if isinstance(prune, bool) or not isinstance(prune, int | float) or not prune > 0:
            raise ValueError(f"Expected prune as nats > 0 (inf: never), got {prune!r}")
        object.__setattr__(self, "prune", float(prune))

    @property
    def latent(self) -> bool:
        """Whether the onset is latent (there is a waiting hypothesis)."""
        return self.step > 0.0 and self.aligned < 1.0

    @property
    def log_hazard(self) -> tuple[float, float]:
        """``(log h, log(1 - h))`` of one lattice step."""
        return float(np.log(-np.expm1(-self.step / self.mean))), -self.step / self.mean


@dataclass(frozen=True, slots=True)
class GridHypotheses:
    """What each row of a grid state is: its task, alpha node, onset and prior mass.

    All arrays have shape (n_hypotheses,). States share one instance until a slot is
    spawned or pruned.

    Attributes
    ----------
    task : array of int
    node : array of int
        Alpha grid index; -1 for a task's waiting hypothesis.
    onset : array
        ``t_0`` (s on the stream's clock); 0 for a waiting hypothesis (its rate is 0).
    rate : array
        Phase rate ``alpha / D_nom`` (1/s); 0 for a waiting hypothesis.
    log_mass : array
        Prior log mass: the onset's (the slot's share) plus the alpha node's; a waiting
        hypothesis holds the mass of every onset not yet spawned.
    slot : array of int
        Hypotheses with one slot id share a task and onset.
    """

    task: IntArray
    node: IntArray
    onset: FloatArray
    rate: FloatArray
    log_mass: FloatArray
    slot: IntArray

    @property
    def size(self) -> int:
        """Number of hypotheses."""
        return int(self.task.size)

    def take(self, rows: IntArray) -> GridHypotheses:
        """The hypotheses at ``rows``, in that order."""
        return GridHypotheses(*(getattr(self, f.name)[rows] for f in dataclasses.fields(self)))


def initial_hypotheses(
    rates: FloatArray, log_prior: FloatArray, prior: OnsetPrior
) -> GridHypotheses:
    """Per task a slot at onset 0 (mass ``aligned``) and, with a latent onset, its waiting one.

    Parameters
    ----------
    rates, log_prior : arrays, shape (n_tasks, n_alpha)
        The grids' phase rates (1/s) and prior log masses.
    """
    K, A = rates.shape
    task = np.repeat(np.arange(K), A)
    node = np.tile(np.arange(A), K)
    latent = prior.latent
    log_aligned = np.log(prior.aligned) if latent else 0.0
    hyp = GridHypotheses(
        task,
        node,
        np.zeros(K * A),
        rates.reshape(-1).copy(),
        log_prior.reshape(-1) + log_aligned,
        task.copy(),
    )
    if not latent:
        return hyp
    waiting = GridHypotheses(
        np.arange(K),
        np.full(K, -1),
        np.zeros(K),
        np.zeros(K),
        np.full(K, np.log1p(-prior.aligned)),
        K + np.arange(K),
    )
    return concatenate(hyp, waiting)


def concatenate(a: GridHypotheses, b: GridHypotheses) -> GridHypotheses:
    """The hypotheses of ``a`` then ``b``."""
    return GridHypotheses(
        *(np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in dataclasses.fields(a))
    )


def spawn_rows(
    hyp: GridHypotheses,
    next_onset: float,
    t: float,
    prior: OnsetPrior,
    rates: FloatArray,
    log_prior: FloatArray,
    nodes: IntArray | None = None,
    nodes_log_prior: FloatArray | None = None,
    first_slot: int | None = None,
) -> tuple[GridHypotheses, IntArray, float]:
    """The slots whose onsets the clock passed up to ``t``, split off the waiting hypotheses.

    Parameters
    ----------
    hyp : GridHypotheses
    next_onset : float
        The next lattice point not yet spawned (s).
    t : float
        The clock now (s), ``>= next_onset``.
    prior : OnsetPrior
    rates, log_prior : arrays, shape (n_tasks, n_alpha)
    nodes : array of int, shape (n_nodes,), optional
        The alpha nodes a new slot holds (default: all); see
        :mod:`phasefilter.inference.grid.slots`.
    nodes_log_prior : array, shape (n_tasks, n_nodes), optional
        Their prior log masses (each node's share of the grid; required with ``nodes``).
    first_slot : int, optional
        The id of the first new slot (default: one past ``hyp``'s largest). Slots held
        elsewhere (a coarse slot being refined) must not share an id with a new one.

    Returns
    -------
    hypotheses : GridHypotheses
        ``hyp`` with the waiting masses reduced, followed by the new slots' hypotheses.
    source : array of int, shape (n_new,)
        The waiting row each new hypothesis copies its Gaussian and evidence from.
    next_onset : float
        The next lattice point after ``t`` (``inf`` once no task waits).
    """
    waiting = np.flatnonzero(hyp.node < 0)
    if waiting.size == 0:
        return hyp, np.zeros(0, np.intp), np.inf
    n_passed = int(np.floor((t - next_onset) / prior.step + 1e-9)) + 1
    onsets = next_onset + prior.step * np.arange(n_passed)
    keep = onsets[-MAX_SPAWN:]  # the older ones' mass is left out (renormalised away)
    first = n_passed - keep.size
    log_h, log_stay = prior.log_hazard
    if nodes is None:
        nodes, nodes_log_prior = np.arange(rates.shape[1]), log_prior
    A = nodes.size
    tasks = hyp.task[waiting]
    # (waiting w, onset o, node i), row-major
    n_w, n_o = waiting.size, keep.size
    source = np.repeat(waiting, n_o * A)
    task = np.repeat(tasks, n_o * A)
    position = np.tile(np.arange(A), n_w * n_o)
    node = nodes[position]
    onset = np.tile(np.repeat(keep, A), n_w)
    steps_before = np.tile(np.repeat(first + np.arange(n_o), A), n_w)
    log_onset = hyp.log_mass[source] + steps_before * log_stay + log_h
    log_mass = log_onset + nodes_log_prior[task, position]
    if first_slot is None:
        first_slot = int(hyp.slot.max()) + 1
    slot = first_slot + np.repeat(np.arange(n_w * n_o), A)
    new = GridHypotheses(task, node, onset, rates[task, node], log_mass, slot)
    reduced = hyp.log_mass.copy()
    reduced[waiting] += n_passed * log_stay
    old = dataclasses.replace(hyp, log_mass=reduced)
    return concatenate(old, new), source, next_onset + n_passed * prior.step


def surviving_rows(hyp: GridHypotheses, joint: FloatArray, prune: float) -> IntArray | None:
    """Rows worth keeping, or None when every row stays.

    A slot (all its alpha nodes together) or a waiting hypothesis is dropped when its best
    ranking weight falls ``prune`` nats below its task's best, and a task keeps the
    ``MAX_SLOTS`` started slots of most mass (always the one of its best hypothesis and the
    one at onset 0).

    Parameters
    ----------
    hyp : GridHypotheses
    joint : array, shape (n_hypotheses,)
        Each hypothesis' ranking weight within its task (evidence plus prior log mass).
    prune : float
        Nats below the task's best at which a slot is dropped (``inf``: never).
    """
    if np.isinf(prune):
        return None
    slots, inverse = np.unique(hyp.slot, return_inverse=True)
    best = np.full(slots.size, -np.inf)
    np.maximum.at(best, inverse, joint)
    slot_task = np.empty(slots.size, np.intp)
    slot_task[inverse] = hyp.task
    task_best = np.full(int(hyp.task.max()) + 1, -np.inf)
    np.maximum.at(task_best, slot_task, best)
    keep = best >= task_best[slot_task] - prune
    started = np.zeros(slots.size, bool)
    started[inverse] = hyp.node >= 0
    if (keep & started).sum() > MAX_SLOTS:
        # ranked by total mass, not by their best hypothesis: at rest an old slot keeps its
        # slowest alphas near the top, and ranking by them would evict every new onset
        mass = np.full(slots.size, -np.inf)
        np.logaddexp.at(mass, inverse, joint)
        mass[best == task_best[slot_task]] = np.inf  # a task's best slot always stays
        # and so does the clock's own onset (its prior mass is ``aligned``, not a lattice
        # step's share): a person slower than every demo, still near rest after a second,
        # lost it to later onsets and was read as one of them
        aligned = np.zeros(slots.size, bool)
        aligned[inverse] = hyp.onset == 0.0
        mass[aligned & started] = np.inf
        candidates = np.flatnonzero(keep & started)
        order = candidates[np.lexsort((-mass[candidates], slot_task[candidates]))]
        sorted_task = slot_task[order]
        rank = np.arange(order.size) - np.searchsorted(sorted_task, sorted_task, side="left")
        keep[order[rank >= MAX_SLOTS]] = False
    if keep.all():
        return None
    return np.flatnonzero(keep[inverse])


def marginal_over_onsets(
    hyp: GridHypotheses,
    values: FloatArray,
    rows: IntArray,
    log_prior: FloatArray,
) -> FloatArray:
    """``log sum_onset p(onset) exp(value)`` per alpha node of one task, shape (n_alpha,).

    Parameters
    ----------
    hyp : GridHypotheses
    values : array, shape (n_hypotheses,)
        Per hypothesis a log-likelihood (its evidence, tempered or not).
    rows : array of int
        The task's rows.
    log_prior : array, shape (n_alpha,)
        The task's alpha prior log masses (taken out of the slots' masses).
    """
    node = hyp.node[rows]
    started = node >= 0
    s_rows = rows[started]
    out = np.full(log_prior.size, -np.inf)
    onset_mass = hyp.log_mass[s_rows] - log_prior[node[started]]
    np.logaddexp.at(out, node[started], values[s_rows] + onset_mass)
    for w in rows[~started]:  # the waiting hypothesis, at rest whatever alpha
        out = np.logaddexp(out, values[w] + hyp.log_mass[w])
    return out
