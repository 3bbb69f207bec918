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
    top = float(d.max()) if d.size else 0.0
    if top >= 2048.0:  # no zero pixel (cv2's constant), or huge images
        return d
    if top >= 1024.0:
        return np.sqrt(np.rint(np.square(d, dtype=np.float64))).astype(np.float32)
    # d² < 2²⁰: float32 holds it to 1/16 px², far from the 1/2 that rounding must stay under,
    # and its sqrt of an exact integer rounds as float64's does (4× faster than float64)
    q = np.square(d)
    np.rint(q, out=q)
    return np.sqrt(q, out=q)
