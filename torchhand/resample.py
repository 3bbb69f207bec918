"""Masks of large hands resampled to the hand size the pipeline's pixel settings are tuned for.

The coarse raster's grid, the search's steps and spreads, the outline's noise and the
feature thresholds are lengths in pixels, tuned on hands of the silhouette experiment's size
(240×320 masks; :func:`hand_size` ~70 px). A hand twice as large costs about four times the
raster work (and its maps the memory) for no better estimate. So the tracker measures each
hand's size on its first frame and, where it is well above the tuned one, resamples every
mask down by one factor ``s`` (a quarter-octave, ``2^(k/4)``) and maps the estimates back.
Small hands' masks are left as they are: growing them would also grow their edges' noise
past what the noise settings assume (measured: the σ grew overconfident); their coarse stage
takes a finer grid instead (:class:`~torchhand.track.SilhouetteTracker`).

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

from .model.layout import ParameterLayout

__all__ = ["hand_size", "hand_sizes", "resample_factors", "resample_masks", "StateScaling"]


def hand_size(mask: np.ndarray) -> float:
    """(H, W) uint8 0/1 -> the square root of the area (px) inside its largest blob's outer
    outline (holes filled, other blobs left out); NaN for an empty mask. It varies less with
    the pose than the palm's width does: on the silhouette experiment's first frames its
    largest over its smallest is 1.4-1.6, the palm's inscribed radius' 2.0 (a palm seen
    edge-on is thin for many frames)."""
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return math.nan
    return math.sqrt(max(cv2.contourArea(c) for c in cs)) or math.nan


def hand_sizes(masks: np.ndarray) -> np.ndarray:
    """(N, H, W) uint8 0/1 -> (N,) :func:`hand_size` of each."""
    return np.array([hand_size(m) for m in masks], dtype=np.float64).reshape(len(masks))


def resample_factors(sizes: np.ndarray, tuned_px: float, beyond: float) -> np.ndarray:
    """(B,) resampling factors of hands of (B,) :func:`hand_size` ``sizes`` (NaN: nothing
    seen): 1 up to ``beyond`` times ``tuned_px``, where nothing is seen, or where ``beyond
    <= 1``; beyond, ``tuned_px / size`` rounded to a quarter-octave (and under 1)."""
    sizes = np.asarray(sizes, dtype=np.float64)
    if beyond <= 1:
        return np.ones_like(sizes)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = tuned_px / sizes
        s = np.minimum(2.0 ** (np.round(4 * np.log2(ratio)) / 4), 2 ** -0.25)
        return np.where(ratio < 1 / beyond, s, 1.0)  # NaN compares False: 1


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
