"""What is learnt from demonstrations.

The basis, the Interaction ProMP of one task, the library of tasks, their timing (phase
maps, phase-aligned learning) and the onset of a movement.
"""

from phasefilter.model.alignment import Alignment, TimingProfile
from phasefilter.model.basis import GaussianBasis
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.library import TaskModels
from phasefilter.model.onset import OnsetDetector, detect_onset, trim_to_onset
from phasefilter.model.phase_map import PhaseMap
from phasefilter.model.posterior import TrajectoryDistribution, WeightPosterior
from phasefilter.model.promp import InteractionModel

__all__ = [
    "Alignment",
    "Demonstration",
    "GaussianBasis",
    "InteractionModel",
    "OnsetDetector",
    "PhaseMap",
    "TaskModels",
    "TimingProfile",
    "TrajectoryDistribution",
    "WeightPosterior",
    "detect_onset",
    "trim_to_onset",
]
