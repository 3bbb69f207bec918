"""Independent reference implementations (float64 NumPy), used as test oracles and by peers."""

from .numpy_hand import NumpyHand, numpy_hand

__all__ = ["NumpyHand", "numpy_hand"]
