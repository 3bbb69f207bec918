"""A second hand the model's primitives do not match: ellipsoids, a blurred lens, specks.

The same joint positions as :func:`~torchhand.synth.render_masks` (the truth stays the model's
state), drawn by another construction than either OpenCV renderer here:

- each finger **link is a spheroid** about its axis (radius half the link's thickness, half
  length ``(1 + overlap) / 2`` of the link's), so a finger pinches at its joints and ends in a
  pointed-round tip instead of a capsule's half disc. Under weak perspective a spheroid's
  image is an exact ellipse (below), filled by ``cv2.ellipse``;
- the **palm is a superellipsoid** ``|x|^p + |y|^p + |z|^p = 1`` (exponent ``palm_power``)
  inscribed in the palm box: no straight sides, no corners; its image is the convex hull of
  its projected surface points;
- the **edges** come from a lens, not from morphology: the 4× area-averaged coverage is
  blurred (Gaussian, ``blur_px``) and thresholded at one half plus a smooth noise field (std
  ``edge_noise``), which rounds corners, closes narrow gaps and wanders the edge by about a
  pixel;
- a few **specks**: ``blobs`` small discs near the hand and ``holes`` small holes in it, as a
  thresholded camera image would show.

A spheroid with unit axis ``u`` (camera frame), half length ``a`` and radius ``r`` is the
quadric ``r² I + (a² − r²) u uᵀ``; dropping depth keeps its 2 × 2 block ``r² I + (a² − r²)
u₂ u₂ᵀ``, an ellipse of semi-axes ``sqrt(r² + (a² − r²) |u₂|²)`` along ``u₂`` and ``r``
across it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from torch import Tensor

from ..model.hand import HandModel
from .silhouettes import SHIFT, camera_geometry, check_hide, check_render_inputs, fixed_point

__all__ = ["EllipsoidHand", "render_ellipsoid_masks"]


@dataclass(frozen=True)
class EllipsoidHand:
    """The look of the ellipsoid hand (see the module docstring)."""

    overlap: float = 0.3
    """how far each link's spheroid reaches past its joints, as a fraction of its half
    length (0: the spheroids touch at the joints)."""
    thickness: float = 1.0
    """every link's spheroid radius as a multiple of half the model's link thickness."""
    palm_power: float = 3.0
    """the palm superellipsoid's exponent (2: an ellipsoid; large: the box)."""
    blur_px: float = 1.2
    """the lens blur's Gaussian std, px (0: none)."""
    edge_noise: float = 0.12
    """std of the smooth field added to the threshold (coverage units)."""
    blobs: int = 3
    """small specks drawn near the hand per image."""
    holes: int = 2
    """small holes punched into the hand per image."""

    def __post_init__(self):
        for name, lo, hi in (("overlap", 0, 1.0), ("thickness", 0.25, 3.0),
                             ("palm_power", 2.0, 20.0), ("blur_px", 0, 5.0),
                             ("edge_noise", 0, 0.4)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ValueError(f"EllipsoidHand.{name}: expected a number in [{lo}, {hi}], "
                                 f"got {v!r}")
        for name in ("blobs", "holes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 50:
                raise ValueError(f"EllipsoidHand.{name}: expected an int in [0, 50], got {v!r}")


def superellipsoid_points(power: float, n: int = 24) -> np.ndarray:
    """(n², 3) points on the surface ``|x|^p + |y|^p + |z|^p = 1`` (a lat-long grid pushed
    out along its rays: each unit direction scaled to meet the surface)."""
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n)
    lon = np.linspace(-np.pi, np.pi, n, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    d = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
    d = d.reshape(-1, 3)
    return d / (np.abs(d) ** power).sum(-1, keepdims=True) ** (1.0 / power)


def spheroid_ellipses(a3: np.ndarray, b3: np.ndarray, radius: np.ndarray, overlap: float):
    """The images of the links' spheroids under weak perspective.

    Args:
        a3, b3: (..., 3) each link's ends in the camera frame (px; z depth).
        radius: (...) spheroid radius, px.
        overlap: the spheroid's half length is ``(1 + overlap) |b3 − a3| / 2``.

    Returns:
        ``(centre (..., 2), semi-axes (..., 2), angle (...))``: the first semi-axis along the
        projected link, ``angle`` its direction in degrees (OpenCV's).
    """
    d = b3 - a3
    length = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(length, 1e-9)[..., None]
    half = 0.5 * (1.0 + overlap) * length
    u2 = np.linalg.norm(u[..., :2], axis=-1)
    along = np.sqrt(radius ** 2 + (half ** 2 - radius ** 2) * u2 ** 2)
    angle = np.degrees(np.arctan2(u[..., 1], u[..., 0]))
    return 0.5 * (a3 + b3)[..., :2], np.stack([along, radius], -1), angle


def render_ellipsoid_masks(model: HandModel, x: Tensor, height: int = 240, width: int = 320, *,
                           seed: int, look: EllipsoidHand | None = None, ragged: bool = True,
                           hide: np.ndarray | None = None, supersample: int = 4) -> np.ndarray:
    """Hard masks of B sequences × T frames of the ellipsoid hand (weak perspective).

    Args:
        x: (B, T, n) states of ``model`` (its joint positions place the hand).
        height, width: mask size (px).
        seed: seeds the edge noise and the specks.
        look: the hand's look (default :class:`EllipsoidHand`).
        ragged: the noisy threshold and the specks (False: blur, then one half).
        hide: (B, T) int, the finger left out of each frame (-1: none).
        supersample: fill this many times finer before the area average.

    Returns:
        (B, T, height, width) uint8 in {0, 1}.
    """
    look = EllipsoidHand() if look is None else look
    if not isinstance(look, EllipsoidHand):
        raise TypeError(f"look: expected an EllipsoidHand, got {type(look).__name__}")
    check_render_inputs(model, x, supersample)
    if model.camera.kind == "perspective":
        raise ValueError("model: expected a weak-perspective or orthographic camera (the "
                         "ellipses are exact only there), got a perspective one")
    B, T, _ = x.shape
    hide = check_hide(hide, B, T, len(model.spec.fingers))
    # the palm superellipsoid in box units: centred on the box, touching its six faces
    palm_unit = 0.5 * superellipsoid_points(look.palm_power) + np.array([0.0, 0.5, 0.0])
    pts, box, t, ppm = camera_geometry(model, x.reshape(B * T, -1), palm_unit)
    lk = model.links
    s_idx, e_idx = lk.start.numpy(), lk.end.numpy()
    radius = 0.5 * look.thickness * lk.thickness.numpy() * ppm[:, None]  # (M, S) px
    centre, axes, angle = spheroid_ellipses(pts[:, s_idx], pts[:, e_idx], radius, look.overlap)
    centre = centre + t[:, None]
    palm = box[:, 8:, :2] + t[:, None]  # (M, K, 2)
    keep = lk.finger.numpy()[None] != hide.reshape(-1, 1)  # (M, S)
    f = supersample
    # cv2's fixed-point centres and semi-axes of every ellipse, at once
    c_fp = fixed_point(centre, f)  # (M, S, 2)
    ax_fp = np.round(axes * (f * (1 << SHIFT))).astype(np.int64)  # (M, S, 2)
    rng = np.random.default_rng(seed)
    out = np.empty((B * T, height, width), np.uint8)
    for i in range(B * T):  # per image, as any OpenCV reference
        canvas = np.zeros((height * f, width * f), np.uint8)
        hull = cv2.convexHull(palm[i].astype(np.float32))[:, 0].astype(np.float64)
        cv2.fillConvexPoly(canvas, fixed_point(hull, f), 1, cv2.LINE_8, SHIFT)
        for s in np.flatnonzero(keep[i]):
            cv2.ellipse(canvas, tuple(c_fp[i, s].tolist()), tuple(ax_fp[i, s].tolist()),
                        float(angle[i, s]), 0.0, 360.0, 1, -1, cv2.LINE_8, SHIFT)
        cover = cv2.resize(canvas.astype(np.float32), (width, height),
                           interpolation=cv2.INTER_AREA)
        if look.blur_px > 0:
            cover = cv2.GaussianBlur(cover, (0, 0), look.blur_px)
        level = np.full_like(cover, 0.5)
        if ragged and look.edge_noise > 0:
            field = cv2.GaussianBlur(rng.standard_normal(cover.shape).astype(np.float32),
                                     (0, 0), 2.0)
            level += look.edge_noise * field / (field.std() + 1e-12)
        m = (cover > level).astype(np.uint8)
        if ragged:
            _specks(m, rng, look.blobs, look.holes)
        out[i] = m
    return out.reshape(B, T, height, width)


def _specks(m: np.ndarray, rng: np.random.Generator, blobs: int, holes: int) -> None:
    """Draws ``blobs`` discs of radius 0.7-1.8 px within 20 px of the hand's bounding box and
    punches ``holes`` such discs at random pixels of the hand, in place."""
    ys, xs = np.nonzero(m)
    if len(ys) == 0:
        return
    H, W = m.shape
    lo = np.array([xs.min() - 20, ys.min() - 20])
    hi = np.array([xs.max() + 20, ys.max() + 20])
    for value, count in ((1, blobs), (0, holes)):
        for _ in range(count):
            if value:
                c = rng.uniform(lo, hi)
            else:
                k = rng.integers(len(ys))
                c = np.array([xs[k], ys[k]], np.float64)
            if not (0 <= c[0] < W and 0 <= c[1] < H):
                continue
            r = rng.uniform(0.7, 1.8)
            cv2.circle(m, tuple(int(v) for v in fixed_point(c)), int(round(r * (1 << SHIFT))),
                       value, -1, cv2.LINE_8, SHIFT)
