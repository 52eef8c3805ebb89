"""The Gaussian-sum filter, the default estimator (SPEC section 10).

- :mod:`~phasefilter.inference.mixture.bank`: :class:`MixtureBank` (registered as
  ``"mixture"``): Kalman components over speed and onset hypotheses;
- :mod:`~phasefilter.inference.mixture.state`: its stacked, immutable state;
- :mod:`~phasefilter.inference.mixture.onsets`: the onset lattice and the components it spawns.
"""

from phasefilter.inference.mixture.bank import MixtureBank
from phasefilter.inference.mixture.state import MixtureState

__all__ = ["MixtureBank", "MixtureState"]
