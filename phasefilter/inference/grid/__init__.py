"""The alpha grid of the paper: one Gaussian per (task, onset, alpha) hypothesis (SPEC 5).

- :mod:`~phasefilter.inference.grid.nodes`: the grid of alpha values and its prior weights;
- :mod:`~phasefilter.inference.grid.posterior`: the batch alpha posterior and recognition;
- :mod:`~phasefilter.inference.grid.increments`: the per-sample timing likelihood at each node;
- :mod:`~phasefilter.inference.grid.onsets`, :mod:`~phasefilter.inference.grid.slots`: the
  latent onset's hypotheses and the slots refined when the data turn to them;
- :mod:`~phasefilter.inference.grid.bank` (:class:`GridBank`, registered as ``"grid"``),
  its :mod:`~phasefilter.inference.grid.state` and :mod:`~phasefilter.inference.grid.maps`.
"""

from phasefilter.inference.grid.bank import GridBank
from phasefilter.inference.grid.state import GridFilterState

__all__ = ["GridBank", "GridFilterState"]
