"""torchhand: pose and individual shape of an articulated hand from monocular silhouettes.

Data flow: masks -> features -> coarse candidates -> constrained EKF -> results.
The model layer (``torchhand.model``), the filter (``torchhand.filter``), the trackers
(``torchhand.tracker``, ``torchhand.track``) and the tool around them: ``torchhand.fit``
(tensors in, tensors out), ``torchhand.fitting`` (data sets), ``torchhand.io`` (inputs, configs,
result files), ``torchhand.data.FitResults`` (a torch Dataset of fitted sequences),
``torchhand.plots``.
"""

import importlib

from . import filter, model
from .core.reproducible import enable_strict_mkl, mkl_reproducibility
from .model import Camera, HandModel, load_model

__version__ = "0.1.0"
__all__ = ["load_model", "HandModel", "Camera", "filter", "model", "fit", "__version__",
           "mkl_reproducibility", "enable_strict_mkl"]

_LAZY = {"fit", "fitting", "io", "data", "plots", "evaluate", "track", "synth", "tracker"}


def __getattr__(name: str):
    # the tool's layers pull in OpenCV, the renderer and the coarse stage: load them on first use
    if name == "fit":
        from .fitting import fit
        return fit
    if name in _LAZY:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'torchhand' has no attribute {name!r}")
