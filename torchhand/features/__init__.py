"""Hand features of binary silhouettes: palm, finger-like protrusions, palm side lines, wrist.

``extract_features(masks)`` turns (N, H, W) masks into one :class:`HandFeatures` of padded,
batched tensors with validity masks and confidences (``FeatureWorkers`` does the same in worker
processes, ahead of use); ``cut_forearm`` clears a forearm off the masks at the wrist;
``fit_line`` fits (α, ρ) lines to ordered
points in the observation model's convention (e.g. to pieces of a finger's centreline).
"""

from .extract import FeatureWorkers, extract_features
from .forearm import cut_forearm
from .lines import fit_line, line_from_points
from .types import FeatureConfig, HandFeatures

__all__ = ["FeatureConfig", "FeatureWorkers", "HandFeatures", "cut_forearm", "extract_features",
           "fit_line", "line_from_points"]
