"""Line fits in the observation model's (α, ρ) convention.

A directed line with unit direction d = (cos α, sin α) through a point m has
ρ = m_x d_y - m_y d_x, which is ``HandObservation._lines``' ρ = (x₀y₁ - x₁y₀)/|d| for any
segment u₀ → u₁ on it. Fits are total least squares (perpendicular residuals), so they do not
depend on the line's orientation in the image.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from ..core import ShapeError
from ..core.linalg import on_whole_blocks

__all__ = ["fit_line", "line_from_points"]


def fit_line(points: Tensor, weights: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Weighted total-least-squares line through ordered points, directed first → last.

    Args:
        points: (..., L, 2) image points (x, y), float32 or float64.
        weights: (..., L) non-negative weights (a 0 drops a point, e.g. padding); default all 1.

    Returns:
        alpha, rho, rms: each (...). ``alpha`` = atan2 of the line direction, oriented so that
        later points lie further along it (the weighted trend of position against index);
        ``rho`` its signed distance as in the observation model; ``rms`` the weighted RMS
        perpendicular residual (px). NaN where fewer than two distinct points have weight.
    """
    if not isinstance(points, Tensor):
        raise TypeError(f"points: expected a torch.Tensor shaped (..., L, 2), "
                        f"got {type(points).__name__}.")
    if points.dim() < 2 or points.shape[-1] != 2:
        raise ShapeError(f"points: expected (..., L, 2), got {tuple(points.shape)}.")
    if points.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"points: expected float32 or float64, got {points.dtype}.")
    if weights is None:
        w = torch.ones(points.shape[:-1], dtype=points.dtype, device=points.device)
    else:
        if not isinstance(weights, Tensor):
            raise TypeError(f"weights: expected a torch.Tensor shaped (..., L), "
                            f"got {type(weights).__name__}.")
        if weights.shape != points.shape[:-1]:
            raise ShapeError(f"weights: expected {tuple(points.shape[:-1])} to match points "
                             f"{tuple(points.shape)}, got {tuple(weights.shape)}.")
        w = weights.to(points.dtype)
        if bool((w < 0).any()):
            raise ValueError("weights: expected non-negative values, got a negative one.")
    # padding may hold NaN coordinates: weight 0 must mean "absent", not NaN·0
    w = torch.where(torch.isfinite(points).all(-1), w, torch.zeros_like(w))
    p = torch.nan_to_num(points, nan=0.0, posinf=0.0, neginf=0.0)
    sw = w.sum(-1)  # (...)
    safe = sw.clamp(min=torch.finfo(p.dtype).tiny)
    m = (w.unsqueeze(-1) * p).sum(-2) / safe.unsqueeze(-1)  # (..., 2)
    q = p - m.unsqueeze(-2)
    cxx = (w * q[..., 0] ** 2).sum(-1) / safe
    cyy = (w * q[..., 1] ** 2).sum(-1) / safe
    cxy = (w * q[..., 0] * q[..., 1]).sum(-1) / safe
    # transcendental functions on whole SIMD blocks (core.linalg.on_whole_blocks): a
    # sequence's lines do not round by their place in the batch
    theta = 0.5 * on_whole_blocks(torch.atan2, 2 * cxy, cxx - cyy)  # principal axis, mod π
    half = 0.5 * (cxx - cyy)
    disc = torch.sqrt(half * half + cxy * cxy)
    lam_min = (0.5 * (cxx + cyy) - disc).clamp(min=0)
    d = torch.stack(on_whole_blocks(lambda a: (torch.cos(a), torch.sin(a)), theta), -1)
    # orient by the weighted covariance of position with point index
    idx = torch.arange(p.shape[-2], dtype=p.dtype, device=p.device)
    ibar = (w * idx).sum(-1) / safe
    trend = (w.unsqueeze(-1) * (idx - ibar.unsqueeze(-1)).unsqueeze(-1) * q).sum(-2)  # (..., 2)
    flip = (trend * d).sum(-1) < 0
    d = torch.where(flip.unsqueeze(-1), -d, d)
    alpha = on_whole_blocks(torch.atan2, d[..., 1], d[..., 0])
    rho = m[..., 0] * d[..., 1] - m[..., 1] * d[..., 0]
    rms = torch.sqrt(lam_min)
    # degenerate: < 2 weighted points, all coincident, or no trend to orient by
    spread = cxx + cyy
    bad = ((w > 0).sum(-1) < 2) | (spread <= 1e-12) | (disc <= 1e-12 * spread.clamp(min=1))
    nan = torch.full_like(alpha, math.nan)
    return (torch.where(bad, nan, alpha), torch.where(bad, nan, rho), torch.where(bad, nan, rms))


def line_from_points(u0: Tensor, u1: Tensor) -> tuple[Tensor, Tensor]:
    """The directed line u0 → u1 as (alpha, rho); u0, u1 (..., 2). Exactly the model's form."""
    d = u1 - u0
    ell = d.norm(dim=-1).clamp(min=1e-12)
    return (on_whole_blocks(torch.atan2, d[..., 1], d[..., 0]),
            (u0[..., 0] * u1[..., 1] - u1[..., 0] * u0[..., 1]) / ell)


# ------------------------------------------------------------------ per-image NumPy helpers
def _tls_np(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Weighted TLS of (K, 2) points: (centroid, unit direction (unoriented), rms)."""
    sw = w.sum()
    m = w @ p / sw
    q = p - m
    wq = w[:, None] * q
    cxx, cxy, cyy = (wq[:, 0] @ q[:, 0]) / sw, (wq[:, 0] @ q[:, 1]) / sw, (wq[:, 1] @ q[:, 1]) / sw
    th = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # closed-form 2 x 2 principal axis
    lam = 0.5 * (cxx + cyy) - np.hypot(0.5 * (cxx - cyy), cxy)
    return m, np.array([np.cos(th), np.sin(th)]), float(np.sqrt(max(lam, 0.0)))


def robust_line_np(p: np.ndarray, scale: float = 1.5, iters: int = 6,
                   guess: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray] | None:
    """TLS line through (K, 2) points with Cauchy reweighting (outliers of a few px fade out).

    ``guess``: a rough unit direction; the first weights then come from the offsets across it
    (about their median), so a minority of off-line points cannot tilt the start.
    Returns (centroid, unit direction (unoriented), weighted rms, weights) or None if < 3 points.
    """
    if len(p) < 3:
        return None
    w = np.ones(len(p))
    if guess is not None:
        off = p @ np.array([-guess[1], guess[0]])
        w = 1.0 / (1.0 + ((off - np.median(off)) / scale) ** 2)
    for _ in range(iters):
        m, d, _ = _tls_np(p, w)
        r = (p - m) @ np.array([-d[1], d[0]])
        w = 1.0 / (1.0 + (r / scale) ** 2)
    m, d, rms = _tls_np(p, w)
    return m, d, rms, w
