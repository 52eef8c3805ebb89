"""phasefilter: Interaction ProMPs with phase estimation for human-robot collaboration.

Recognise which task a person is doing, how far along and how fast they are, from sparse
and occluded samples, and predict the robot's trajectory by Gaussian conditioning.
"""

from phasefilter.aligned import TimeAlignedProMP
from phasefilter.alignment import Alignment, TimingProfile
from phasefilter.basis import GaussianBasis
from phasefilter.demos import Demonstration
from phasefilter.estimators import FilterResult
from phasefilter.grid import AlphaGrid, PhasePosterior, alpha_grid, phase_posterior
from phasefilter.online import Belief, Estimate, FilterHistory, OnlineFilter, filter_session
from phasefilter.onset import OnsetDetector, detect_onset, trim_to_onset
from phasefilter.phase import PhaseMap
from phasefilter.promp import InteractionProMP, TrajectoryDistribution, WeightPosterior
from phasefilter.session import Session, SessionRecorder
from phasefilter.smoother import FixedLagSmoother, SmoothResult, smooth
from phasefilter.tasks import Recognition, TaskLibrary

__version__ = "0.1.0"

__all__ = [
    "Alignment",
    "AlphaGrid",
    "Belief",
    "Estimate",
    "FilterHistory",
    "FilterResult",
    "FixedLagSmoother",
    "OnlineFilter",
    "OnsetDetector",
    "Demonstration",
    "GaussianBasis",
    "InteractionProMP",
    "PhaseMap",
    "PhasePosterior",
    "Recognition",
    "Session",
    "SessionRecorder",
    "SmoothResult",
    "TaskLibrary",
    "TimeAlignedProMP",
    "TimingProfile",
    "TrajectoryDistribution",
    "WeightPosterior",
    "alpha_grid",
    "detect_onset",
    "filter_session",
    "phase_posterior",
    "smooth",
    "trim_to_onset",
]
