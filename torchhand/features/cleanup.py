"""Binary masks in, one clean silhouette per image out."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..core import ShapeError

__all__ = ["as_mask_batch", "clean_mask", "refine_contour"]


def as_mask_batch(masks: object) -> np.ndarray:
    """(N, H, W) NumPy array or tensor -> (N, H, W) uint8 of 0/1 (C-contiguous; the input's
    own memory where it is a contiguous bool or 0/1 uint8 array, which the features only read).

    Accepted: bool; integers 0/1; uint8 grey levels 0-255 (the hand where > 127: 0/255 masks,
    also with a renderer's anti-aliased edge); floats in [0, 1] (a soft mask: the hand where
    > 0.5). Anything else is refused with the values seen."""
    if isinstance(masks, torch.Tensor):
        arr = masks.detach().cpu().numpy()
    elif isinstance(masks, np.ndarray):
        arr = masks
    else:
        raise TypeError(f"masks: expected a NumPy array or torch.Tensor shaped (N, H, W), "
                        f"got {type(masks).__name__}.")
    if arr.ndim != 3:
        hint = " (one image? add a batch dim: mask[None])" if arr.ndim == 2 else ""
        raise ShapeError(f"masks: expected (N, H, W), got {tuple(arr.shape)}{hint}.")
    if arr.shape[1] < 3 or arr.shape[2] < 3:
        raise ShapeError(f"masks: expected images of at least 3 x 3 px, got {tuple(arr.shape)}.")
    # masks already 0/1 are passed on as they are (no copy where contiguous): a batch of
    # fresh full-size temporaries is slow to touch on some machines
    if arr.dtype == np.bool_:
        return np.ascontiguousarray(arr).view(np.uint8)
    if arr.dtype == np.uint8 and (arr.size == 0 or int(arr.max()) <= 1):
        return np.ascontiguousarray(arr)
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise TypeError(f"masks: expected a bool, integer or float array, got {arr.dtype}.")
    if arr.dtype == np.uint8 and int(arr.max()) == 255:
        return np.ascontiguousarray(arr > 127, dtype=np.uint8)  # grey levels: 0/255, edges
    if np.issubdtype(arr.dtype, np.floating):
        bad = ~((arr >= 0) & (arr <= 1))  # NaN too
        if bool(bad.any()):
            fin = arr[np.isfinite(arr)]
            span = f" (from {fin.min():g} to {fin.max():g})" if fin.size else ""
            raise ValueError(f"masks: expected float values in [0, 1] (a soft mask: the hand "
                             f"where > 0.5), got {arr.dtype} values such as "
                             f"{_some(arr[bad])}{span}.")
        return np.ascontiguousarray(arr > 0.5, dtype=np.uint8)
    bad = ~((arr == 0) | (arr == 1))
    if bool(bad.any()):
        allowed = "0/1 (or grey levels 0-255 for uint8)" if arr.dtype == np.uint8 else "0/1"
        raise ValueError(f"masks: expected binary values {allowed}, got {arr.dtype} values "
                         f"such as {_some(arr[bad])}.")
    return np.ascontiguousarray(arr, dtype=np.uint8)


def _some(values: np.ndarray) -> str:
    """A few of the distinct ``values``, for an error message."""
    return ", ".join(repr(v.item()) for v in np.unique(values)[:5])


def _largest_outline(m: np.ndarray) -> np.ndarray | None:
    """The outer contour (K, 1, 2) int of the largest-area blob, or None."""
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return None
    return max(cs, key=cv2.contourArea)


def clean_mask(m: np.ndarray, sigma: float, min_area: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, W) uint8 0/1 -> clean (H, W) uint8 0/1, its outer contour (K, 2) int (x, y), and the
    smoothed mask (H, W) float32 whose 0.5 level the contour follows.

    Keeps the largest blob with its holes filled, smooths the edge (Gaussian of std ``sigma``,
    threshold 0.5) and keeps the largest blob again. A result under ``min_area`` px is empty.
    """
    empty = (np.zeros_like(m), np.zeros((0, 2), np.int32), np.zeros(m.shape, np.float32))
    c = _largest_outline(m)
    if c is None:
        return empty
    out = np.zeros_like(m)
    cv2.drawContours(out, [c], -1, 1, thickness=cv2.FILLED)
    k = 2 * int(np.ceil(3 * sigma)) + 1
    # the border replicates so a silhouette leaving the image is not eaten at its edge
    blur = cv2.GaussianBlur(out.astype(np.float32), (k, k), sigma,
                            borderType=cv2.BORDER_REPLICATE)
    c = _largest_outline((blur > 0.5).astype(np.uint8))
    if c is None:
        return empty
    out[:] = 0
    cv2.drawContours(out, [c], -1, 1, thickness=cv2.FILLED)
    if int(out.sum()) < min_area:
        return empty
    return out, c[:, 0, :], blur


def refine_contour(blur: np.ndarray, contour: np.ndarray) -> np.ndarray:
    """(K, 2) int contour -> (K, 2) float: each point moved across the outline to where the
    smoothed mask crosses 0.5 (bilinear). For a silhouette sampled at pixel centres that is
    the true outline, half a pixel beyond the boundary pixels' centres."""
    p = contour.astype(np.float32)
    K = len(p)
    if K < 5:
        return p.astype(np.float64)
    tang = np.roll(p, -2, 0) - np.roll(p, 2, 0)
    n = np.stack([tang[:, 1], -tang[:, 0]], 1)
    n /= np.linalg.norm(n, axis=1, keepdims=True).clip(1e-6)
    t = np.linspace(-2.0, 2.0, 17, dtype=np.float32)
    q = p[:, None, :] + t[None, :, None] * n[:, None, :]  # (K, 17, 2)
    val = cv2.remap(blur, q[..., 0], q[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)  # (K, 17)
    sgn = np.where(val[:, 0] >= val[:, -1], 1.0, -1.0).astype(np.float32)  # inside first
    v = np.where(sgn[:, None] > 0, val, val[:, ::-1])
    tt = np.where(sgn[:, None] > 0, t[None, :], t[::-1][None, :])  # positions along n
    cross = (v[:, :-1] >= 0.5) & (v[:, 1:] < 0.5)
    # the crossing nearest the pixel itself
    dist = np.where(cross, np.abs(tt[:, :-1] + tt[:, 1:]), np.inf)
    j = dist.argmin(1)
    ok = np.isfinite(dist[np.arange(K), j])
    r = np.arange(K)
    v0, v1 = v[r, j], v[r, j + 1]
    f = np.clip((v0 - 0.5) / np.maximum(v0 - v1, 1e-6), 0, 1)
    shift = tt[r, j] + f * (tt[r, j + 1] - tt[r, j])
    out = p + np.where(ok, shift, 0.0)[:, None] * n
    return out.astype(np.float64)
