"""Hard silhouette masks by OpenCV polygon filling: test data independent of torchhand.render.

Only the model's FK points and camera are shared with the soft rasteriser. Each finger link is
filled as a stadium polygon (the capsule's outline: two half circles joined by straight sides,
``cv2.fillConvexPoly``), the palm box as the convex hull of its 8 projected corners
(``cv2.convexHull``; the 16 of its prism where the model cuts the palm's corners). Optional
ragged boundaries dilate or erode the clean mask by one pixel (3×3 cross) where a smooth seeded
noise field is high or low, so the edge wanders by ±1 px along the contour. ``hide`` leaves
one finger out of a frame (occluded behind the palm).

Convention:
    Masks are uint8 {0, 1}. Pixel ``(i, j)`` of a mask rendered at ``scale`` has its centre at
    image point ``((j, i) + 1/2) / scale - 1/2``; at scale 1 pixel centres are integer image
    coordinates (OpenCV's). Polygons are filled with 8 bits of sub-pixel precision.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from ..model.hand import HandModel

__all__ = ["camera_geometry", "fill_mask", "pick_occlusions", "primitive_polygons", "render_masks"]

ARC = 32  # points per half circle of a stadium (radius error < r · 1.3e-3)
SHIFT = 8  # sub-pixel bits of cv2's fixed-point polygon coordinates
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def camera_geometry(model: HandModel, x: Tensor, palm_points: np.ndarray | None = None
                    ) -> tuple[np.ndarray, ...]:
    """The model's FK points and palm box points in the camera frame, before translation.

    Args:
        x: (M, n) states.
        palm_points: optional (K, 3) or per state (M, K, 3) points in units of the palm box
            (x across its width, y from the wrist (0) to the finger bases (1), z through its
            thickness).

    Returns:
        ``(points (M, P, 3), box (M, 8 + K, 3), t (M, 2), px_per_model (M,))`` float64: x, y
        image px about the translation ``t``, z depth in the same px (away from the camera
        positive, as :meth:`~torchhand.model.camera.Camera.to_camera`); the box's 8 corners
        first, then ``palm_points``.
    """
    x = x.detach()
    L = model.layout
    q, t = x[:, L.q].double(), x[:, L.t].double()
    with torch.no_grad():
        pts = model.camera.to_camera(q, model.kinematics.points(x).double()).numpy()
        sx, sy, sz = np.meshgrid([-0.5, 0.5], [0.0, 1.0], [-0.5, 0.5], indexing="ij")
        unit = np.stack([sx, sy, sz], -1).reshape(8, 3)
        if palm_points is not None:
            pp = np.asarray(palm_points, np.float64)
            if pp.ndim == 3:
                unit = np.broadcast_to(unit, (len(pp),) + unit.shape)
            unit = np.concatenate([unit, pp], -2)
        box = torch.tensor(unit) * x[:, L.palm].double()[:, None]  # (M, 8 + K, 3)
        box = model.camera.to_camera(q, box).numpy()
        qq = (q ** 2).sum(-1).numpy()
    px_per_model = (np.full_like(qq, model.camera.scale) if model.camera.kind == "orthographic"
                    else qq)  # weak perspective: |q|²
    return pts, box, t.numpy(), px_per_model


def projected_geometry(model: HandModel, x: Tensor, palm_points: np.ndarray | None = None
                       ) -> tuple[np.ndarray, ...]:
    """The model's FK points, palm box corners and px per model unit in the image.

    Args:
        x: (M, n) states.
        palm_points: optional (K, 3) points in units of the palm box (see
            :func:`camera_geometry`), also projected.

    Returns:
        ``(points (M, P, 2), corners (M, 8, 2), px_per_model (M,))`` float64 image
        coordinates, and ``(M, K, 2)`` palm points last where asked for.
    """
    pts, box, t, px_per_model = camera_geometry(model, x, palm_points)
    img, proj = pts[..., :2] + t[:, None], box[..., :2] + t[:, None]
    if palm_points is None:
        return img, proj, px_per_model
    return img, proj[:, :8], px_per_model, proj[:, 8:]


def primitive_polygons(model: HandModel, x: Tensor, scale: float = 1.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outlines to fill, in mask pixels.

    Args:
        x: (M, n) states.
        scale: mask pixels per image pixel.

    Returns:
        ``(stadiums (M, S, 2 ARC, 2), corners (M, V, 2), finger (S,))`` float64, float64, int:
        the palm's V corners are the box's 8, or its prism's 16 where the model cuts them
        (:attr:`~torchhand.model.hand.HandModel.palm_solid`).
    """
    solid, k = model.palm_solid, model.palm_corner(x)
    if k is not None:  # each state's own cut
        a, b = solid.vertex_terms
        prism = (a[None] + k.detach().double()[:, None, None] * b[None]).numpy()
        img, _, px_per_model, corners = projected_geometry(model, x, prism)
    elif solid.is_box:
        img, corners, px_per_model = projected_geometry(model, x)
    else:
        img, _, px_per_model, corners = projected_geometry(model, x, solid.vertices.numpy())
    lk = model.links
    s_idx, e_idx, thick, finger = (v.numpy() for v in (lk.start, lk.end, lk.thickness,
                                                        lk.finger))
    a, b = img[:, s_idx], img[:, e_idx]  # (M, S, 2)
    r = 0.5 * thick * px_per_model[:, None]  # (M, S)
    phi = np.arctan2(b[..., 1] - a[..., 1], b[..., 0] - a[..., 0])[..., None]  # (M, S, 1)
    half = np.linspace(-0.5 * np.pi, 0.5 * np.pi, ARC)
    ang = np.concatenate([phi + half, phi + np.pi + half], -1)  # b's half circle, then a's
    centre = np.concatenate([np.repeat(b[..., None, :], ARC, -2),
                             np.repeat(a[..., None, :], ARC, -2)], -2)  # (M, S, 2 ARC, 2)
    stad = centre + r[..., None, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    to_mask = lambda p: (p + 0.5) * scale - 0.5
    return to_mask(stad), to_mask(corners), finger


def _shrink_convex(poly: np.ndarray, d: float) -> np.ndarray:
    """Offset a convex polygon (V, 2), either orientation, inwards by d: each vertex moves by
    ``d (n_a + n_b) / (1 + n_a · n_b)`` with n_a, n_b its edges' unit inward normals."""
    step = np.roll(poly, -1, 0) - poly
    keep = np.hypot(step[:, 0], step[:, 1]) > 1e-6  # a repeated corner has no edge
    poly = poly[keep]
    if len(poly) < 3:
        return poly
    e = np.roll(poly, -1, 0) - poly  # edge i: vertex i -> i + 1
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    n = np.stack([-e[:, 1], e[:, 0]], -1) * np.sign(area2)  # inward for either orientation
    n /= np.hypot(n[:, 0], n[:, 1])[:, None]
    na, nb = np.roll(n, 1, 0), n  # the edges before and after each vertex
    return poly + d * (na + nb) / (1.0 + np.sum(na * nb, -1, keepdims=True))


def fill_mask(stadiums: np.ndarray, corners: np.ndarray, height: int, width: int,
              keep: np.ndarray | None = None, supersample: int = 1) -> np.ndarray:
    """One hard mask: stadiums (S, V, 2), corners (C, 2), keep (S,) bool -> (H, W) uint8.

    ``cv2.fillConvexPoly`` also sets the pixels its outline crosses, about half a pixel
    outside the polygon: at ``supersample`` f > 1 the polygons are filled f times finer,
    shrunk by that half (fine) pixel, and a mask pixel is set where over half of it is covered.
    """
    f = supersample
    img = np.zeros((height * f, width * f), np.uint8)
    shrink = 0.5 if f > 1 else 0.0
    for s, poly in enumerate(stadiums):
        if keep is None or keep[s]:
            cv2.fillConvexPoly(img, fixed_point(_shrink_convex(poly, shrink / f), f), 1,
                               cv2.LINE_8, SHIFT)
    hull = cv2.convexHull(corners.astype(np.float32))[:, 0].astype(np.float64)
    cv2.fillConvexPoly(img, fixed_point(_shrink_convex(hull, shrink / f), f), 1, cv2.LINE_8,
                       SHIFT)
    return area_threshold(img, height, width, f)


def fixed_point(p: np.ndarray, f: int = 1) -> np.ndarray:
    """Mask-pixel points (..., 2) as cv2's fixed-point coordinates on a canvas f times finer."""
    return np.round(((p + 0.5) * f - 0.5) * (1 << SHIFT)).astype(np.int32)


def area_threshold(canvas: np.ndarray, height: int, width: int, f: int) -> np.ndarray:
    """A (height f, width f) 0/1 canvas -> (height, width) uint8: pixels over half covered."""
    if f == 1:
        return canvas
    cover = cv2.resize(canvas.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    return (cover > 0.5).astype(np.uint8)


def _ragged(mask: np.ndarray, rng: np.random.Generator, level: float = 0.5,
            sigma: float = 2.0) -> np.ndarray:
    """±1 px edge noise: dilate where a smooth unit-variance field > level, erode where < -."""
    f = cv2.GaussianBlur(rng.standard_normal(mask.shape), (0, 0), sigma)
    f /= f.std() + 1e-12
    grow, shrink = cv2.dilate(mask, _CROSS), cv2.erode(mask, _CROSS)
    return np.where(f > level, grow, np.where(f < -level, shrink, mask))


def render_masks(model: HandModel, x: Tensor, height: int = 240, width: int = 320, *, seed: int,
                 ragged: bool = True, hide: np.ndarray | None = None,
                 scale: float = 1.0, supersample: int = 4) -> np.ndarray:
    """Hard masks of B sequences × T frames.

    Args:
        x: (B, T, n) states.
        height, width: mask size (px).
        seed: seeds the ragged edges.
        ragged: roughen the boundary by ±1 px.
        hide: (B, T) int, the finger left out of each frame (-1: none), e.g. from
            :func:`pick_occlusions`.
        scale: mask pixels per image pixel.
        supersample: fill f times finer and keep pixels over half covered (see
            :func:`fill_mask`); 1 is plain ``cv2.fillConvexPoly``, about half a pixel fat.

    Returns:
        (B, T, height, width) uint8 in {0, 1}.
    """
    check_render_inputs(model, x, supersample)
    B, T, _ = x.shape
    F = len(model.spec.fingers)
    hide = check_hide(hide, B, T, F)
    stad, corners, finger = primitive_polygons(model, x.reshape(B * T, -1), scale)
    keep = finger[None] != hide.reshape(-1, 1)  # (B T, S)
    rng = np.random.default_rng(seed)
    out = np.empty((B * T, height, width), np.uint8)
    for i in range(B * T):  # one cv2 fill per polygon: the reference is per image by nature
        m = fill_mask(stad[i], corners[i], height, width, keep[i], supersample)
        out[i] = _ragged(m, rng) if ragged else m
    return out.reshape(B, T, height, width)


def check_render_inputs(model: HandModel, x: Tensor, supersample: int) -> None:
    """A ValueError naming the argument unless x is (B, T, n) states of ``model`` and
    ``supersample`` a positive int."""
    if not isinstance(x, Tensor) or x.dim() != 3 or x.shape[-1] != model.n:
        raise ValueError(f"x: expected a (B, T, n = {model.n}) tensor of states, got "
                         f"{tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__}")
    if isinstance(supersample, bool) or not isinstance(supersample, int) or supersample < 1:
        raise ValueError(f"supersample: expected a positive int, got {supersample!r}")


def check_hide(hide: np.ndarray | None, B: int, T: int, F: int) -> np.ndarray:
    """A valid (B, T) int ``hide`` array (None: nothing hidden), or a ValueError."""
    if hide is None:
        return np.full((B, T), -1)
    hide = np.asarray(hide)
    if hide.shape != (B, T) or not np.issubdtype(hide.dtype, np.integer):
        raise ValueError(f"hide: expected a (B, T) = ({B}, {T}) int array, got "
                         f"{hide.shape} {hide.dtype}")
    if ((hide < -1) | (hide >= F)).any():
        raise ValueError(f"hide: finger indices must be in [-1, {F - 1}], got "
                         f"{np.unique(hide[(hide < -1) | (hide >= F)]).tolist()}")
    return hide


def pick_occlusions(B: int, T: int, n_fingers: int, *, per_sequence: int = 3,
                    seed: int) -> np.ndarray:
    """A ``hide`` array: ``per_sequence`` random frames of each sequence lose a random finger.

    Returns:
        (B, T) int64, the hidden finger's index or -1.
    """
    if not 0 <= per_sequence <= T:
        raise ValueError(f"per_sequence: expected 0..T = 0..{T}, got {per_sequence}")
    rng = np.random.default_rng(seed)
    frames = np.argsort(rng.random((B, T)), axis=1)[:, :per_sequence]  # distinct, per row
    hide = np.full((B, T), -1, dtype=np.int64)
    np.put_along_axis(hide, frames, rng.integers(0, n_fingers, (B, per_sequence)), axis=1)
    return hide
