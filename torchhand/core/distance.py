"""The exact Euclidean distance transform, bit for bit the same on every run.

``cv2.distanceTransform(..., DIST_L2, DIST_MASK_PRECISE)`` is exact up to float32 round-off,
and that round-off is not reproducible: one mask gave distances differing in the last bit
between runs of one process (seen on the foreign-hand masks of the tracker tests). A tracker's
discrete choices (best candidate, hypothesis kept) can grow such a bit into pixels. The
distance to the nearest zero pixel is ``sqrt(dx² + dy²)`` of integers: squaring, rounding to
that integer and taking the root again gives the exact value, the same every time (exact
while the round-off of d² stays under 1/2, i.e. distances under ~2000 px).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["exact_distance"]


def exact_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) uint8 -> float32 distance of every pixel to the nearest zero pixel (0 there).

    A mask with no zero pixel gives cv2's large constant, as ``cv2.distanceTransform``."""
    d = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if d.size and float(d.max()) >= 2048.0:  # no zero pixel (cv2's constant), or huge images
        return d
    return np.sqrt(np.rint(np.square(d, dtype=np.float64))).astype(np.float32)
