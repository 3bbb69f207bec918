"""Silhouettes of a hand drawn as skin would be, not as the tracker's primitives.

A third, independent renderer: it shares only the skeleton with the model (the FK points and
the palm box from :func:`~torchhand.synth.silhouettes.camera_geometry`) and puts its own body
on it, so that the tracker can be tested on masks from a hand model it was not built around.

Construction (all in the weak-perspective camera frame, where a sphere of radius r model units
is a disc of radius ``r * px_per_model`` px wherever it is):

* **Fingers** are variable-radius swept spheres along each finger's bone polyline, so their
  silhouette is the union of discs centred on the projected bone. Discs are drawn about one px
  apart (the scallop between two discs of radius r is then under d²/8r ≈ 0.03 px); a finger
  bent toward the camera foreshortens by itself, its discs overlapping. The radius is half the
  link's thickness, continuous across joints (the mean of the two links' radii there), with a
  Gaussian knuckle bulge at every joint past the base, the distal link narrowing by ``taper``
  and, over its last ``tip_length``, a fingertip that shrinks quadratically to ``tip_radius``
  of its radius and ends in a small disc: longer and more pointed than a capsule's half disc.
* **Webbing** joins neighbouring fingers whose bases lie on the palm's top edge: a polygon from
  the two bases up to ``web`` of the proximal links, its free edge a quadratic curve between the
  fingers' facing edges that sags by ``web_sag`` toward the palm, so the gap between two fingers
  opens above the palm's top edge, as on a hand.
* **Palm**: a trapezoid widening toward the fingers (the wrist end ``palm_wrist`` of the
  width), its sides bowed out by ``palm_bulge``, its corners filleted with radius
  ``palm_corner`` of the width. The outline is placed on the palm's mid plane and, inset by
  ``palm_bevel`` of the half thickness, on its front and back faces (a slab with rounded-off
  edges); the palm is convex, so its silhouette is the convex hull of those projected points,
  and a palm seen edge-on shows its thickness.
* **Wrist stub**: an elliptic cylinder (``wrist_width`` of the palm's width, the palm's
  thickness) from inside the palm down ``wrist_length`` palm heights, again a convex hull.
* **Edges**: everything is filled at ``supersample``× resolution with OpenCV's fixed-point
  sub-pixel drawing, area-averaged down, and thresholded at 0.5 plus a smooth random field
  (std ``edge_noise``, correlation length ``noise_scale`` px) clipped to [0.05, 0.95], so the
  edge pixels wander while the inside and outside never flip.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields

import cv2
import numpy as np

from .silhouettes import camera_geometry, check_hide, check_render_inputs

__all__ = ["OrganicHand", "render_organic_masks"]

_SHIFT = 4              # fixed-point fraction bits for OpenCV's sub-pixel drawing
_DISC_STEP = 1.0        # px (output resolution) between disc centres along a projected bone
_TIP_SAMPLES = 12       # extra discs over the fingertip, where the radius changes fast
_ARC = 8                # points per rounded palm corner
_SIDE = 16              # points per palm side
_WEB_CURVE = 9          # points on a web's free edge
_RING = 24              # points per end ring of the wrist stub
_WRIST_OVERLAP = 0.2    # palm heights the wrist stub reaches up into the palm
_TOP_EDGE = 0.75        # fingers with a base this high on the palm (palm heights) get webbing
_THRESHOLD_CLIP = (0.05, 0.95)


# (low, high, low included, high included) per field
_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "knuckle": (0.0, 0.5, True, True),
    "knuckle_width": (0.0, 3.0, False, True),
    "taper": (0.0, 1.0, False, True),
    "tip_length": (0.0, 1.0, True, False),
    "tip_radius": (0.0, 1.0, False, True),
    "web": (0.0, 1.0, True, False),
    "web_sag": (0.0, 1.0, True, True),
    "palm_wrist": (0.0, 1.5, False, True),
    "palm_bulge": (0.0, 0.25, True, True),
    "palm_corner": (0.0, 0.5, True, True),
    "palm_bevel": (0.0, 1.0, True, True),
    "wrist_length": (0.0, 3.0, True, True),
    "wrist_width": (0.0, 2.0, False, True),
    "edge_noise": (0.0, 0.45, True, True),
    "noise_scale": (0.0, math.inf, False, False),
}


@dataclass(frozen=True)
class OrganicHand:
    """The look of :func:`render_organic_masks`; every feature one field.

    Attributes:
        knuckle: bulge of the finger's radius at each joint past its base (0.08: +8 %).
        knuckle_width: the bulge's Gaussian σ along the bone, in units of the radius there.
        taper: the distal link's radius at its end over that at its start.
        tip_length: the fingertip's share of the distal link, over which the radius shrinks
            quadratically to ``tip_radius`` of itself (0: a plain round end).
        tip_radius: the fingertip's end radius over the radius the taper gives there.
        web: how far webbing reaches up the proximal links, a fraction of their length (0: none).
        web_sag: how far the web's free edge sags at its middle toward the finger bases.
        palm_wrist: the palm's width at the wrist end over its width at the finger end.
        palm_bulge: the outward bow of each palm side at mid-height, a fraction of the width.
        palm_corner: the palm corners' fillet radius, a fraction of the width.
        palm_bevel: how far the palm's front and back faces are inset from its outline, a
            fraction of half its thickness (rounded-off palm edges).
        wrist_length: the forearm stub's length below the palm, in palm heights (0: none).
        wrist_width: the stub's width over the palm's width.
        edge_noise: std of the smooth field added to the 0.5 coverage threshold.
        noise_scale: that field's correlation length, px.
    """

    knuckle: float = 0.08
    knuckle_width: float = 0.6
    taper: float = 0.8
    tip_length: float = 0.15
    tip_radius: float = 0.4
    web: float = 0.3
    web_sag: float = 0.5
    palm_wrist: float = 0.85
    palm_bulge: float = 0.03
    palm_corner: float = 0.15
    palm_bevel: float = 0.4
    wrist_length: float = 0.4
    wrist_width: float = 0.75
    edge_noise: float = 0.08
    noise_scale: float = 40.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            lo, hi, lo_in, hi_in = _RANGES[f.name]
            want = (f"a number in {'[' if lo_in else '('}{lo:g}, "
                    f"{'inf' if math.isinf(hi) else f'{hi:g}'}{']' if hi_in else ')'}")
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"OrganicHand.{f.name}: expected {want}, got {v!r} "
                                 f"({type(v).__name__})")
            v = float(v)
            ok = (math.isfinite(v) and (v >= lo if lo_in else v > lo)
                  and (v <= hi if hi_in else v < hi))
            if not ok:
                raise ValueError(f"OrganicHand.{f.name}: expected {want}, got {v!r}")


# --------------------------------------------------------------------------- fingers

def _knot_radii(look: OrganicHand, rho: np.ndarray) -> np.ndarray:
    """(n + 1,) radii at the base, the joints and the tip of a finger with link radii rho (n,),
    before knuckles and fingertip: continuous across joints, the last link tapering."""
    n = len(rho)
    knots = np.empty(n + 1)
    knots[0] = rho[0]
    knots[1:n] = 0.5 * (rho[:-1] + rho[1:])
    knots[n] = look.taper * knots[n - 1]
    return knots


def _finger_radius(look: OrganicHand, rho: np.ndarray, link: np.ndarray, u: np.ndarray,
                   length: np.ndarray) -> np.ndarray:
    """The swept sphere's radius, model units.

    Args:
        rho: (n,) half thicknesses of the finger's links.
        link: (N,) int, the link of each sample; u: (N,) its position along it in [0, 1].
        length: (M, n) the links' lengths per state, model units.

    Returns:
        (M, N) radii.
    """
    n = len(rho)
    knots = _knot_radii(look, rho)
    r = knots[link] * (1.0 - u) + knots[link + 1] * u                      # (N,)
    cum = np.concatenate([np.zeros((length.shape[0], 1)), np.cumsum(length, 1)], 1)
    s = cum[:, link] + u * length[:, link]                                 # (M, N) arc
    bump = np.ones_like(s)
    if look.knuckle > 0:
        for j in range(1, n):
            d = (s - cum[:, j:j + 1]) / (look.knuckle_width * knots[j])
            bump += look.knuckle * np.exp(-0.5 * d * d)
    tip = np.ones_like(u)
    if look.tip_length > 0:
        v = np.clip((u - (1.0 - look.tip_length)) / look.tip_length, 0.0, 1.0) * (link == n - 1)
        tip = 1.0 - (1.0 - look.tip_radius) * v * v
    return r * tip * bump


def _finger_samples(look: OrganicHand, n_per_link: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(link (N,), u (N,)) sample positions along a finger: ``n_per_link[k]`` intervals on
    link k, plus extra samples over the fingertip."""
    links, us = [], []
    n = len(n_per_link)
    for k, m in enumerate(n_per_link):
        u = np.linspace(0.0, 1.0, m + 1)
        if k == n - 1 and look.tip_length > 0:
            u = np.union1d(u, np.linspace(1.0 - look.tip_length, 1.0, _TIP_SAMPLES))
        if k > 0:
            u = u[1:]                     # the joint is the previous link's last sample
        links.append(np.full(len(u), k))
        us.append(u)
    return np.concatenate(links), np.concatenate(us)


# --------------------------------------------------------------------------- palm

def _palm_outline(look: OrganicHand, W: float, H: float, delta: float) -> np.ndarray:
    """(2 (2 + 2 _ARC + _SIDE), 2) the palm's outline in model units (x across, y from the
    wrist), inset by ``delta``: a trapezoid with bowed sides and filleted corners."""
    a, b = look.palm_wrist, look.palm_bulge
    delta = min(delta, 0.25 * min(W, H))

    def hw(Y):
        e = Y / H
        return 0.5 * W * (a + (1.0 - a) * e) + 4.0 * b * W * e * (1.0 - e) - delta

    def slope(Y):
        return (0.5 * W * (1.0 - a) + 4.0 * b * W * (1.0 - 2.0 * Y / H)) / H

    y0, y1 = delta, H - delta
    rho = max(look.palm_corner * W - delta, 0.0)
    rho = min(rho, 0.4 * min(2.0 * hw(y0), 2.0 * hw(y1), y1 - y0))

    def fillet(corner, e1, e2):
        """_ARC points of the arc of radius rho tangent to the rays corner + t e1, corner + t e2
        (unit vectors), from the e1 side to the e2 side."""
        half = 0.5 * math.acos(float(np.clip(e1 @ e2, -1.0, 1.0)))
        bis = (e1 + e2) / np.linalg.norm(e1 + e2)
        centre = corner + rho / math.sin(half) * bis
        t = rho / math.tan(half)
        p1, p2 = corner + t * e1 - centre, corner + t * e2 - centre
        ang = np.linspace(math.atan2(p1[1], p1[0]), math.atan2(p2[1], p2[0]), _ARC)
        return centre + rho * np.stack([np.cos(ang), np.sin(ang)], 1)

    def unit(v):
        v = np.asarray(v, dtype=np.float64)
        return v / np.linalg.norm(v)

    br = fillet(np.array([hw(y0), y0]), np.array([-1.0, 0.0]), unit([slope(y0), 1.0]))
    tr = fillet(np.array([hw(y1), y1]), -unit([slope(y1), 1.0]), np.array([-1.0, 0.0]))
    ys = np.linspace(br[-1, 1], tr[0, 1], _SIDE)
    side = np.stack([hw(ys), ys], 1)
    right = np.concatenate([[[0.0, y0]], br, side, tr, [[0.0, y1]]])
    left = right[::-1] * np.array([-1.0, 1.0])
    return np.concatenate([right, left])


def _palm_points(look: OrganicHand, size: np.ndarray) -> tuple[np.ndarray, int]:
    """Palm-box-unit points of the palm and the wrist stub for palm sizes (rw, rh, rd).

    Args:
        size: (M, 3) per state.

    Returns:
        ``(points (M, K, 3), n_palm)``: the first ``n_palm`` points the palm (mid-plane
        outline, then the front and back faces'), the rest the wrist stub's two end rings.
    """
    uniq, inv = np.unique(size, axis=0, return_inverse=True)
    per = []
    for W, H, D in uniq:
        mid = _palm_outline(look, W, H, 0.0)
        face = _palm_outline(look, W, H, look.palm_bevel * 0.5 * D)
        pts = [np.c_[mid / (W, H), np.zeros(len(mid))]]
        for z in (-0.5, 0.5):
            pts.append(np.c_[face / (W, H), np.full(len(face), z)])
        per.append(np.concatenate(pts))
    n_palm = len(per[0])
    palm = np.stack(per)[inv.reshape(-1)]
    if look.wrist_length > 0:
        ang = np.linspace(0.0, 2.0 * math.pi, _RING, endpoint=False)
        ring = np.c_[0.5 * look.wrist_width * np.cos(ang), np.zeros(_RING), 0.5 * np.sin(ang)]
        rings = np.concatenate([ring + (0.0, -look.wrist_length, 0.0),
                                ring + (0.0, _WRIST_OVERLAP, 0.0)])
        palm = np.concatenate([palm, np.broadcast_to(rings, (len(palm),) + rings.shape)], 1)
    return palm, n_palm


def _palm_units(box: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(M, Q, 3) palm-box coordinates of camera-frame points p (M, Q, 3), from the box's
    corners (M, 8, 3) (ordered x, then y, then z, each -/+)."""
    c = box[:, :8].reshape(-1, 2, 2, 2, 3)
    ex = c[:, 1].mean((1, 2)) - c[:, 0].mean((1, 2))
    ey = c[:, :, 1].mean((1, 2)) - c[:, :, 0].mean((1, 2))
    ez = c[:, :, :, 1].mean((1, 2)) - c[:, :, :, 0].mean((1, 2))
    origin = c.mean((1, 2, 3)) - 0.5 * ey
    A = np.stack([ex, ey, ez], -1)                                         # (M, 3, 3)
    return np.linalg.solve(A[:, None], (p - origin[:, None])[..., None])[..., 0]


# --------------------------------------------------------------------------- render

def render_organic_masks(model, x, height: int = 240, width: int = 320, *, seed: int,
                         look: OrganicHand | None = None, hide=None,
                         supersample: int = 4) -> np.ndarray:
    """Binary silhouettes of an organic-looking hand on the model's skeleton.

    Args:
        model: the :class:`~torchhand.model.hand.HandModel` whose states ``x`` are.
        x: (B, T, n) torch states.
        height, width: the masks' size, px.
        seed: seeds the edge noise (``numpy.random.default_rng``); the rest is deterministic.
        look: the :class:`OrganicHand` (None: its defaults).
        hide: (B, T) int, the finger (index into ``model.spec.fingers``) left out of each
            frame, -1 for none; None: nothing hidden. A hidden finger loses its webbing too.
        supersample: drawing resolution over the output's, per axis.

    Returns:
        (B, T, height, width) uint8 masks in {0, 1}.
    """
    check_render_inputs(model, x, supersample)
    for name, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: expected a positive int, got {v!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed: expected an int, got {seed!r}")
    look = OrganicHand() if look is None else look
    if not isinstance(look, OrganicHand):
        raise ValueError(f"look: expected an OrganicHand or None, got {type(look).__name__}")
    B, T, n = x.shape
    F = len(model.spec.fingers)
    hide = check_hide(hide, B, T, F)
    H, W, S = int(height), int(width), int(supersample)
    M = B * T

    xs = x.reshape(M, n).detach().to("cpu")
    size = xs[:, model.layout.palm].numpy().astype(np.float64)[:, :3]      # rw, rh, rd
    palm_pts, n_palm = _palm_points(look, size)
    pts, box, t, s = camera_geometry(model, xs, palm_pts)

    def img(p):
        """Image px of camera-frame points p (M, ..., 3)."""
        return p[..., :2] + t.reshape((M,) + (1,) * (p.ndim - 2) + (2,))

    # --- fingers: chains of FK points and disc samples
    links = model.links
    start, end = links.start.numpy(), links.end.numpy()
    thick, finger = links.thickness.numpy().astype(np.float64), links.finger.numpy()
    chains, rhos = [], []
    for f in range(F):
        ks = np.flatnonzero(finger == f)
        chains.append(np.r_[start[ks[0]], end[ks]])
        rhos.append(0.5 * thick[ks])
    discs = []                               # per finger: centres (M, N, 2) px, radii (M, N) px
    for chain, rho in zip(chains, rhos):
        C = pts[:, chain]                                                  # (M, n + 1, 3)
        d = np.diff(C, axis=1)
        length = np.linalg.norm(d, axis=-1) / s[:, None]                   # model units
        proj = np.linalg.norm(d[..., :2], axis=-1).max(0)                  # px, worst frame
        link, u = _finger_samples(look, [max(2, math.ceil(p / _DISC_STEP)) for p in proj])
        centres = img(C[:, link] + u[None, :, None] * d[:, link])
        radii = _finger_radius(look, rho, link, u, length) * s[:, None]
        discs.append((centres, radii))

    # --- webbing between neighbouring fingers on the palm's top edge
    base_units = _palm_units(box, pts[:, [c[0] for c in chains]])[0]      # (F, 3)
    top = [f for f in np.argsort(base_units[:, 0]) if base_units[f, 1] >= _TOP_EDGE]
    webs = []                                # (fa, fb, polygon (M, K, 2) px)
    if look.web > 0:
        tc = np.linspace(0.0, 1.0, _WEB_CURVE)[:, None]
        for fa, fb in itertools.pairwise(top):
            ends = []
            for f in (fa, fb):
                C = pts[:, chains[f][:2]]
                full = np.linalg.norm(np.diff(pts[:, chains[f]], axis=1), axis=-1)
                r = _finger_radius(look, rhos[f], np.array([0]), np.array([look.web]),
                                   full / s[:, None])[:, 0] * s
                ends.append((img(C[:, 0]), img(C[:, 0] + look.web * (C[:, 1] - C[:, 0])), r))
            (ba, pa, ra), (bb, pb, rb) = ends
            e = pb - pa
            e = e / np.maximum(np.linalg.norm(e, axis=-1, keepdims=True), 1e-9)
            na, nb = pa + ra[:, None] * e, pb - rb[:, None] * e
            top_mid, base_mid = 0.5 * (na + nb), 0.5 * (ba + bb)
            ctrl = 2.0 * (top_mid + look.web_sag * (base_mid - top_mid)) - top_mid
            curve = ((1 - tc) ** 2 * na[:, None] + 2 * tc * (1 - tc) * ctrl[:, None]
                     + tc ** 2 * nb[:, None])
            webs.append((fa, fb, np.concatenate(
                [ba[:, None], pa[:, None], curve, pb[:, None], bb[:, None]], 1)))

    palm2 = img(box[:, 8:8 + n_palm])
    wrist2 = img(box[:, 8 + n_palm:]) if look.wrist_length > 0 else None

    # --- per-frame region of interest (px, output resolution), then fixed-point coordinates
    lo = palm2.min(1)
    hi = palm2.max(1)
    if wrist2 is not None:
        lo, hi = np.minimum(lo, wrist2.min(1)), np.maximum(hi, wrist2.max(1))
    for c, r in discs:
        lo = np.minimum(lo, (c - r[..., None]).min(1))
        hi = np.maximum(hi, (c + r[..., None]).max(1))
    lim = np.array([W, H])
    x0 = np.clip(np.floor(lo) - 1, 0, lim).astype(np.int64)               # (M, 2)
    x1 = np.clip(np.ceil(hi) + 2, 0, lim).astype(np.int64)
    one = float(1 << _SHIFT)

    def fixed(p):
        q = ((p - x0.reshape((M,) + (1,) * (p.ndim - 2) + (2,))) * S + 0.5 * (S - 1)) * one
        return np.rint(q).astype(np.int32)

    palm_fp = fixed(palm2)
    wrist_fp = None if wrist2 is None else fixed(wrist2)
    webs_fp = [(fa, fb, fixed(poly)) for fa, fb, poly in webs]
    discs_fp = [(fixed(c), np.rint(r * S * one).astype(np.int32)) for c, r in discs]

    # --- edge noise: one smooth field per frame
    rng = np.random.default_rng(seed)
    gh, gw = math.ceil(H / look.noise_scale) + 1, math.ceil(W / look.noise_scale) + 1
    grids = rng.standard_normal((M, gh, gw)).astype(np.float32)
    lo_thr, hi_thr = _THRESHOLD_CLIP

    out = np.zeros((M, H, W), np.uint8)
    hide_flat = hide.reshape(M)
    for i in range(M):
        (cx0, cy0), (cx1, cy1) = x0[i], x1[i]
        if cx1 <= cx0 or cy1 <= cy0:
            continue
        canvas = np.zeros(((cy1 - cy0) * S, (cx1 - cx0) * S), np.uint8)
        cv2.fillConvexPoly(canvas, cv2.convexHull(palm_fp[i]), 255, cv2.LINE_8, _SHIFT)
        if wrist_fp is not None:
            cv2.fillConvexPoly(canvas, cv2.convexHull(wrist_fp[i]), 255, cv2.LINE_8, _SHIFT)
        h = hide_flat[i]
        for fa, fb, poly in webs_fp:
            if fa != h and fb != h:
                cv2.fillPoly(canvas, [poly[i]], 255, cv2.LINE_8, _SHIFT)
        for f, (c, r) in enumerate(discs_fp):
            if f == h:
                continue
            for ci, ri in zip(c[i].tolist(), r[i].tolist()):
                cv2.circle(canvas, ci, ri, 255, -1, cv2.LINE_8, _SHIFT)
        cov = (cv2.resize(canvas, (cx1 - cx0, cy1 - cy0), interpolation=cv2.INTER_AREA)
               if S > 1 else canvas)
        if look.edge_noise > 0:
            field = cv2.resize(grids[i], (W, H), interpolation=cv2.INTER_CUBIC)
            field *= look.edge_noise / max(float(field.std()), 1e-6)
            thr = np.clip(0.5 + field[cy0:cy1, cx0:cx1], lo_thr, hi_thr) * 255.0
        else:
            thr = 127.5
        out[i, cy0:cy1, cx0:cx1] = cov > thr
    return out.reshape(B, T, H, W)
