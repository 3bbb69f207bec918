"""The distance transform the features and the score use: exact (so the same bits on every
run, which cv2's float32 round-off was not)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from torchhand.core.distance import exact_distance


def _masks(seed: int, n: int = 6, shape=(61, 83)):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        m = (rng.random(shape) > 0.02 + 0.1 * k).astype(np.uint8)  # sparse to dense zeros
        out.append(m)
    return out


def test_exact_distance_equals_the_euclidean_distance_in_float64():
    """Bit for bit scipy's exact transform (cv2's own is off in the last bits on ~5 % of these
    pixels)."""
    for m in _masks(0):
        want = ndimage.distance_transform_edt(m).astype(np.float32)  # sqrt of exact integers
        np.testing.assert_array_equal(exact_distance(m), want)


def test_exact_distance_is_exact_over_a_thousand_pixels():
    """Distances past 1024 px (squared in float64 there, float32 below) are scipy's too."""
    m = np.ones((1100, 1100), np.uint8)
    m[0, 0] = m[5, 900] = 0
    want = ndimage.distance_transform_edt(m).astype(np.float32)
    assert want.max() > 1024
    np.testing.assert_array_equal(exact_distance(m), want)
    np.testing.assert_array_equal(exact_distance(m[:700, :700]),
                                  ndimage.distance_transform_edt(m[:700, :700]).astype(np.float32))


def test_exact_distance_of_a_mask_without_zeros_is_cv2s_constant():
    full = np.ones((5, 7), np.uint8)
    assert (exact_distance(full) > 1e4).all()
    assert (exact_distance(np.zeros((3, 4), np.uint8)) == 0).all()
