"""Hand silhouettes that are not made of the model's primitives: a check against tuning to them.

The same joint positions as :func:`~torchhand.synth.render_masks` (the truth stays the model's
state), drawn as a different hand would look:

- each finger **tapers** from its base to its tip (radius ``1 + taper/2`` of the model's at the
  base, ``1 - taper/2`` at the tip, linear in the link's rank along the finger): trapezoids,
  with a disc at every joint and a rounder, thinner tip; ``thickness`` scales every finger's
  radius (a hand with thinner or thicker fingers than the model's);
- the **palm** is the box's outline with its corners rounded off (radius ``palm_round`` of
  its projected width), not a sharp hexagon;
- an optional **forearm** leaves the palm at a narrower wrist and runs ``forearm`` palm
  heights on, out of the image where it is long enough;
- optionally a **pinhole camera** (focal length ``focal_px``, principal point at the image's
  centre) instead of the model's weak perspective: nearer parts look larger, finger radii
  included, and a hand off the optical axis is seen obliquely;
- the same ±1 px ragged edges and hidden fingers as the primary renderer.

All of it is OpenCV filling at 4× and an area average, per image, as the primary renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from torch import Tensor

from ..model.hand import HandModel
from .silhouettes import (SHIFT, _ragged, area_threshold, camera_geometry, check_hide,
                          check_render_inputs, fixed_point, projected_geometry)

__all__ = ["TaperedHand", "render_tapered_masks"]


@dataclass(frozen=True)
class TaperedHand:
    """The look of the tapered hand (see the module docstring)."""

    taper: float = 0.4
    """relative change of finger radius from base to tip (0: none; 0.4: +-20 %)."""
    palm_round: float = 0.2
    """corner radius of the palm, as a fraction of its projected width (4 area / perimeter)."""
    forearm: float = 0.0
    """forearm length in palm heights (0: none)."""
    wrist_width: float = 0.8
    """the forearm's width at the wrist, as a fraction of the palm's."""
    thickness: float = 1.0
    """every finger's radius as a multiple of the model's (before the taper)."""
    focal_px: float = 0.0
    """a pinhole camera of this focal length (px), its principal point at the image's centre
    (0: the model's weak perspective). The state places the hand as the weak-perspective
    camera would at the depth of its origin (the wrist): a point at depth z (px) behind the
    origin is seen along the ray from the camera's centre, ``f`` in front of the origin's
    depth, and magnified by ``f / (f + z)``. A webcam's 60-75° across 320 px is 210-280 px;
    the experiment's hand then stands about 4 palm heights from it."""

    def __post_init__(self):
        for name, lo, hi in (("taper", 0, 1.5), ("palm_round", 0, 0.5), ("forearm", 0, 100.0),
                             ("wrist_width", 0, 2.0), ("thickness", 0.25, 3.0),
                             ("focal_px", 0, 1e9)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ValueError(f"TaperedHand.{name}: expected a number in [{lo}, {hi}], "
                                 f"got {v!r}")
        if 0 < self.focal_px < 20:
            raise ValueError(f"TaperedHand.focal_px: expected 0 (weak perspective) or at least"
                             f" 20 px, got {self.focal_px!r}")


def _radii(model: HandModel, taper: float) -> tuple[np.ndarray, np.ndarray]:
    """(S,) factors of each link's model radius at its start and its end."""
    finger = model.links.finger.numpy()  # stored finger by finger, base to tip
    rank = np.arange(len(finger)) - np.searchsorted(finger, finger)  # along the finger
    count = np.bincount(finger)[finger]
    frac_a, frac_b = rank / count, (rank + 1) / count
    return 1 + taper * (0.5 - frac_a), 1 + taper * (0.5 - frac_b)


def _inner_offset(poly: np.ndarray, d: float) -> np.ndarray:
    """The points of a convex polygon (V, 2) at least d inside each of its edges: the polygon
    clipped by each edge's half-plane moved in by d (short edges vanish, unlike moving each
    vertex along its bisector)."""
    e = np.roll(poly, -1, 0) - poly
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    n = np.stack([-e[:, 1], e[:, 0]], -1) * np.sign(area2)  # inward normals
    n /= np.maximum(np.hypot(n[:, 0], n[:, 1]), 1e-12)[:, None]
    out = poly
    for ni, pi in zip(n, poly):  # Sutherland-Hodgman, one half-plane n·(p - pi) >= d at a time
        if len(out) == 0:
            break
        h = (out - pi) @ ni - d  # (V,) >= 0 inside
        nxt, hn = np.roll(out, -1, 0), np.roll(h, -1)
        keep = []
        for p, q, hp, hq in zip(out, nxt, h, hn):
            if hp >= 0:
                keep.append(p)
            if (hp >= 0) != (hq >= 0):
                keep.append(p + (q - p) * (hp / (hp - hq)))
        out = np.array(keep).reshape(-1, 2)
    return out


def _rounded_palm(corners: np.ndarray, fraction: float):
    """The palm box's projected hull (8, 2) with corners of radius ρ: the hull shrunk by ρ,
    grown back by a disc (a morphological opening, drawn exactly). ρ is ``fraction`` of
    4 area / perimeter (a square's side), at most area / perimeter (about the inradius).

    Returns a list of ``(convex polygon (V, 2), disc centres (D, 2), radius)`` to fill.
    """
    hull = cv2.convexHull(corners.astype(np.float32))[:, 0].astype(np.float64)
    e = np.roll(hull, -1, 0) - hull
    perim = np.hypot(e[:, 0], e[:, 1]).sum()
    area = 0.5 * abs(np.sum(hull[:, 0] * np.roll(hull[:, 1], -1)
                            - np.roll(hull[:, 0], -1) * hull[:, 1]))
    rho = min(fraction * 4 * area, area) / max(perim, 1e-9)
    if rho < 0.25 or len(hull) < 3:
        return [(hull, np.zeros((0, 2)), 0.0)]
    core = _inner_offset(hull, rho)
    if len(core) < 3:
        return [(hull, np.zeros((0, 2)), 0.0)]
    d = np.roll(core, -1, 0) - core
    n = np.stack([d[:, 1], -d[:, 0]], -1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    # outward for either orientation: away from the centroid
    n *= np.sign(np.sum(n * (core - core.mean(0)), -1, keepdims=True) + 1e-12)
    bands = [np.stack([a, b, b + rho * m, a + rho * m]) for a, b, m in
             zip(core, np.roll(core, -1, 0), n)]
    return [(core, core, rho)] + [(q, np.zeros((0, 2)), 0.0) for q in bands]


def _pinhole(model: HandModel, x: Tensor, arm: np.ndarray, focal_px: float,
             centre: tuple[float, float]):
    """:func:`~torchhand.synth.silhouettes.projected_geometry` (with the forearm's points)
    through a pinhole camera of focal length ``focal_px`` and principal point ``centre`` (x, y),
    and each FK point's magnification (M, P) (1 everywhere under weak perspective, focal 0)."""
    if focal_px == 0:
        img, corners, ppm, arm_px = projected_geometry(model, x, arm)
        return img, corners, ppm, arm_px, np.ones(img.shape[:2])
    pts, box, t, ppm = camera_geometry(model, x, arm)
    c = np.asarray(centre, np.float64)
    # a point behind the camera cannot be drawn: keep it just in front
    k = lambda p: focal_px / np.maximum(focal_px + p[..., 2], 1e-3 * focal_px)  # noqa: E731
    see = lambda p: c + (t[:, None] - c + p[..., :2]) * k(p)[..., None]  # noqa: E731
    img, proj = see(pts), see(box)
    return img, proj[:, :8], ppm, proj[:, 8:], k(pts)


def render_tapered_masks(model: HandModel, x: Tensor, height: int = 240, width: int = 320, *,
                         seed: int, look: TaperedHand | None = None, ragged: bool = True,
                         hide: np.ndarray | None = None, supersample: int = 4) -> np.ndarray:
    """Hard masks of B sequences × T frames of the tapered hand.

    Args:
        x: (B, T, n) states of ``model`` (its joint positions place the hand).
        height, width: mask size (px).
        seed: seeds the ragged edges.
        look: the hand's look (default :class:`TaperedHand`).
        ragged: roughen the boundary by ±1 px.
        hide: (B, T) int, the finger left out of each frame (-1: none).
        supersample: fill this many times finer and keep pixels over half covered.

    Returns:
        (B, T, height, width) uint8 in {0, 1}.
    """
    look = TaperedHand() if look is None else look
    if not isinstance(look, TaperedHand):
        raise TypeError(f"look: expected a TaperedHand, got {type(look).__name__}")
    check_render_inputs(model, x, supersample)
    B, T, _ = x.shape
    hide = check_hide(hide, B, T, len(model.spec.fingers))
    w = 0.5 * look.wrist_width
    arm = np.array([[-w, 0.1, 0.0], [w, 0.1, 0.0],
                    [1.1 * w, -look.forearm, 0.0], [-1.1 * w, -look.forearm, 0.0]])
    img, corners, ppm, arm_px, mag = _pinhole(model, x.reshape(B * T, -1), arm, look.focal_px,
                                              ((width - 1) / 2, (height - 1) / 2))
    lk = model.links
    fa, fb = _radii(model, look.taper)
    r = 0.5 * look.thickness * lk.thickness.numpy() * ppm[:, None]  # (M, S) radius, px
    s_idx, e_idx = lk.start.numpy(), lk.end.numpy()
    a, b = img[:, s_idx], img[:, e_idx]  # (M, S, 2)
    ra, rb = r * fa * mag[:, s_idx], r * fb * mag[:, e_idx]
    d = b - a
    n = np.stack([-d[..., 1], d[..., 0]], -1) / np.maximum(
        np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
    quads = np.stack([a + ra[..., None] * n, b + rb[..., None] * n,
                      b - rb[..., None] * n, a - ra[..., None] * n], -2)  # (M, S, 4, 2)
    keep = lk.finger.numpy()[None] != hide.reshape(-1, 1)  # (M, S)
    f = supersample
    fill = lambda canvas, poly: cv2.fillConvexPoly(  # noqa: E731
        canvas, fixed_point(poly, f), 1, cv2.LINE_8, SHIFT)
    disc = lambda canvas, c, rad: cv2.circle(  # noqa: E731
        canvas, tuple(int(v) for v in fixed_point(c, f)), int(round(rad * f * (1 << SHIFT))),
        1, -1, cv2.LINE_8, SHIFT)
    rng = np.random.default_rng(seed)
    out = np.empty((B * T, height, width), np.uint8)
    for i in range(B * T):  # per image, as any OpenCV reference
        canvas = np.zeros((height * f, width * f), np.uint8)
        for poly, centres, rad in _rounded_palm(corners[i], look.palm_round):
            fill(canvas, poly)
            for c in centres:
                disc(canvas, c, rad)
        if look.forearm > 0:
            fill(canvas, arm_px[i])
        for s in np.flatnonzero(keep[i]):
            fill(canvas, quads[i, s])
            disc(canvas, a[i, s], ra[i, s])
            disc(canvas, b[i, s], rb[i, s])
        m = area_threshold(canvas, height, width, f)
        out[i] = _ragged(m, rng) if ragged else m
    return out.reshape(B, T, height, width)
