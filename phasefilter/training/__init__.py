"""Learning from demonstrations: the user-facing model classes and their held-out choices.

- :mod:`~phasefilter.training.models`: :class:`InteractionProMP` and :class:`TaskLibrary`,
  the learnt models of :mod:`phasefilter.model` with ``fit`` (and batch recognition);
- :mod:`~phasefilter.training.fitting`: the regression, the noise choice and the alpha prior;
- :mod:`~phasefilter.training.task_time`: the task evidence's held-out correlation time.

This layer sits above :mod:`phasefilter.inference`: its held-out choices run the alpha grid
on demonstrations left out of a fit.
"""

from phasefilter.training.models import InteractionProMP, TaskLibrary

__all__ = ["InteractionProMP", "TaskLibrary"]
