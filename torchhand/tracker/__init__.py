"""The constrained EKF tracker built from the filter functions and a hand model."""

from .config import TrackerConfig
from .constrained_ekf import ConstrainedEKF, Track, initial_belief
from .hypotheses import HypothesisSet, MultiHypothesisEKF, MultiTrack
from .process import process_noise, transition_matrix

__all__ = ["TrackerConfig", "ConstrainedEKF", "Track", "initial_belief", "transition_matrix",
           "process_noise", "HypothesisSet", "MultiHypothesisEKF", "MultiTrack"]
