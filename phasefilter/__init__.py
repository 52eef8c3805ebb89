"""phasefilter: Interaction ProMPs with phase estimation for human-robot collaboration.

Recognise which task a person is doing, how far along and how fast they are, from sparse
and occluded samples, and predict the robot's trajectory by Gaussian conditioning.

The sub-packages follow the architecture: :mod:`phasefilter.model` (what is learnt),
:mod:`phasefilter.inference` (what is estimated, online and offline),
:mod:`phasefilter.baselines`, :mod:`phasefilter.io` (files and data sets),
:mod:`phasefilter.sim` (the simulated human and arm), :mod:`phasefilter.cli`; the names
below are the public API.
"""

from phasefilter._core.deprecation import renamed_attributes
from phasefilter.baselines.time_aligned import TimeAlignedProMP
from phasefilter.inference.belief import Belief
from phasefilter.inference.filter_result import FilterResult
from phasefilter.inference.grid.posterior import (
    AlphaGrid,
    AlphaPosterior,
    alpha_grid,
    alpha_posterior,
    phase_posterior,
)
from phasefilter.inference.online import FilterHistory, OnlineFilter
from phasefilter.inference.run import Recognition, filter_session
from phasefilter.inference.smoother import FixedLagSmoother, SmoothResult, smooth
from phasefilter.inference.task_posterior import Estimate, TaskPosterior
from phasefilter.io.session import Session, SessionRecorder
from phasefilter.model.alignment import Alignment, TimingProfile
from phasefilter.model.basis import GaussianBasis
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.onset import OnsetDetector, detect_onset, trim_to_onset
from phasefilter.model.phase_map import PhaseMap
from phasefilter.model.posterior import TrajectoryDistribution, WeightPosterior
from phasefilter.training.models import InteractionProMP, TaskLibrary

__version__ = "0.1.0"

#: Old names served with a DeprecationWarning for one release.
__getattr__ = renamed_attributes(__name__, {"PhasePosterior": ("AlphaPosterior", AlphaPosterior)})

__all__ = [
    "Alignment",
    "AlphaGrid",
    "AlphaPosterior",
    "Belief",
    "Demonstration",
    "Estimate",
    "FilterHistory",
    "FilterResult",
    "FixedLagSmoother",
    "GaussianBasis",
    "InteractionProMP",
    "OnlineFilter",
    "OnsetDetector",
    "PhaseMap",
    "PhasePosterior",
    "Recognition",
    "Session",
    "SessionRecorder",
    "SmoothResult",
    "TaskLibrary",
    "TaskPosterior",
    "TimeAlignedProMP",
    "TimingProfile",
    "TrajectoryDistribution",
    "WeightPosterior",
    "alpha_grid",
    "alpha_posterior",
    "detect_onset",
    "filter_session",
    "phase_posterior",
    "smooth",
    "trim_to_onset",
]
