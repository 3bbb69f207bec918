"""Fitting sequences and whole data sets.

``api``       ``fit(masks=, keypoints=)``: tensors in, a :class:`FitOutput` out;
``keypoints`` keypoints as observations and a first-frame pose from them;
``dataset``   a data set of sequence files → result files, resumable, one chunk at a time;
``engines``   where the chunks run: this process, or a Ray cluster.
"""

from .api import FitOutput, fit

__all__ = ["fit", "FitOutput"]
