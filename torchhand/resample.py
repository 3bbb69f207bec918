"""Masks of large hands resampled to the hand size the pipeline's pixel settings are tuned for.

The coarse raster's grid, the search's steps and spreads, the outline's noise and the
feature thresholds are lengths in pixels, tuned on hands whose palm spans ~22 px in radius
(the silhouette experiment's 240×320 masks). A hand twice as large costs about four times
the raster work (and its maps the memory) for no better estimate. So the tracker measures the
hands' size on the first frame and, where it is well above the tuned one, resamples every
mask down by one factor ``s`` (a quarter-octave, ``2^(k/4)``) and maps the estimates back.
Small hands are left as they are: growing their masks would also grow their edges' noise
past what the noise settings assume (measured: the σ grew overconfident, for no clear gain).

Resampling by ``s`` (OpenCV's convention: pixel centres at integers, the image's corner at
-½) takes an image point ``p`` to ``s (p + ½) - ½``. Under weak perspective the image is
``|q|² R(q/|q|) X + t``, so the state maps as ``t -> s (t + ½) - ½``, ``q -> √s q``; joint
angles and the shape (in the model's units) stay.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
from torch import Tensor

from .core.distance import exact_distance
from .model.layout import ParameterLayout

__all__ = ["palm_radius", "palm_radii", "working_factor", "resample_masks", "StateScaling"]


def palm_radius(mask: np.ndarray) -> float:
    """(H, W) uint8 0/1 -> radius (px) of the largest disc inside its largest blob, holes
    filled (the palm's, for a hand); NaN for an empty mask."""
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return math.nan
    blob = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), np.uint8)  # a zero border
    cv2.drawContours(blob, [max(cs, key=cv2.contourArea)], -1, 1, thickness=cv2.FILLED,
                     offset=(1, 1))
    return float(exact_distance(blob).max())


def palm_radii(masks: np.ndarray) -> np.ndarray:
    """(N, H, W) uint8 0/1 -> (N,) :func:`palm_radius` of each."""
    return np.array([palm_radius(m) for m in masks], dtype=np.float64).reshape(len(masks))


def working_factor(radii: np.ndarray, palm_px: float, beyond: float) -> tuple[float, float]:
    """The resampling factor of B sequences, and the palm radius it is based on.

    Args:
        radii: (B, F) :func:`palm_radius` of each sequence's first F frames (NaN: nothing
            seen). A sequence's radius is the median of its finite ones, the batch's the
            median over its sequences.
        palm_px: the palm radius the pixel settings are tuned for.
        beyond: resample where the measured radius is more than this many times ``palm_px``
            (<= 1: never).

    Returns:
        (s, measured): s = 1 up to ``beyond`` times ``palm_px``, where nothing is seen, or
        where ``beyond <= 1``; else ``palm_px / measured`` rounded to a quarter-octave (< 1).
        ``measured`` is NaN where nothing is seen.
    """
    radii = np.asarray(radii, dtype=np.float64).reshape(len(radii), -1)
    radii = np.where(radii > 0, radii, np.nan)
    seen = np.isfinite(radii).any(1)
    if not seen.any():
        return 1.0, math.nan
    measured = float(np.median(np.nanmedian(radii[seen], axis=1)))
    ratio = palm_px / measured
    if beyond <= 1 or ratio >= 1 / beyond:
        return 1.0, measured
    return min(2.0 ** (round(4 * math.log2(ratio)) / 4), 2 ** -0.25), measured


def resample_masks(masks: np.ndarray, s: float) -> np.ndarray:
    """(N, H, W) uint8 0/1 -> (N, round(s H), round(s W)) uint8 0/1, resampled by ``s``
    about OpenCV's pixel-centre convention (area-averaged when shrinking, bilinear when
    growing, then halved at ½)."""
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    out = [cv2.resize(m * np.uint8(255), (0, 0), fx=s, fy=s, interpolation=interp)
           for m in masks]
    if not out:
        H, W = round(s * masks.shape[1]), round(s * masks.shape[2])
        return np.zeros((0, H, W), np.uint8)
    return (np.stack(out) >= 128).astype(np.uint8)


class StateScaling:
    """The map of states and their covariances from input pixels to pixels resampled by
    ``s`` (:meth:`to_working`) and back (:meth:`to_input`); affine in t, linear in q."""

    def __init__(self, layout: ParameterLayout, s: float):
        self.layout, self.s = layout, float(s)

    def _gain(self, like: Tensor, inverse: bool) -> Tensor:  # (n,) the diagonal linear part
        g = torch.ones(self.layout.n, dtype=like.dtype, device=like.device)
        s = 1 / self.s if inverse else self.s
        g[self.layout.t] = s
        g[self.layout.q] = math.sqrt(s)
        return g

    def _map(self, x: Tensor, inverse: bool) -> Tensor:
        """x (..., n) states."""
        y = x * self._gain(x, inverse)
        t = self.layout.t
        # s (t + ½) - ½ = s t + (s - 1)/2; its inverse (t + ½)/s - ½
        off = (self.s - 1) / 2 if not inverse else (1 / self.s - 1) / 2
        y[..., t] = y[..., t] + off
        return y

    def to_working(self, x: Tensor) -> Tensor:
        return self._map(x, False)

    def to_input(self, x: Tensor) -> Tensor:
        return self._map(x, True)

    def cov_to_working(self, cov: Tensor) -> Tensor:
        """cov (..., n, n)."""
        g = self._gain(cov, False)
        return cov * g[:, None] * g

    def cov_to_input(self, cov: Tensor) -> Tensor:
        g = self._gain(cov, True)
        return cov * g[:, None] * g

    def std_to_input(self, std: Tensor) -> Tensor:
        """std (..., n)."""
        return std * self._gain(std, True)

    def rows_to_working(self, M: Tensor) -> Tensor:
        """M (..., n, k): derivatives of the state with respect to errors that are not
        states (``bias_gain``): their rows scale as the state does."""
        return M * self._gain(M, False)[:, None]
