"""torchhand: pose and individual shape of an articulated hand from monocular silhouettes.

Data flow: masks -> features -> coarse candidates -> constrained EKF -> results.
This release holds the model layer (``torchhand.model``), the filter (``torchhand.filter``),
synthetic sequences (``torchhand.synth``) and the tracker (``torchhand.track``).
"""

from . import filter, model
from .model import Camera, HandModel, load_model

__version__ = "0.1.0"
__all__ = ["load_model", "HandModel", "Camera", "filter", "model", "__version__"]
