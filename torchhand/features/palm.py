"""The palm region, the wrist and the palm's side lines of one silhouette (NumPy, per image).

The palm is the blob that survives an opening by a disk of ``palm_open_ratio`` times the largest
inscribed radius: fingers (thinner than the disk) vanish, the palm (and a wide forearm) stays.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.distance import exact_distance
from .lines import robust_line_np

__all__ = ["PalmRegion", "find_palm", "find_wrist", "fit_palm_sides", "ramp"]


def ramp(x: float, lo: float, hi: float) -> float:
    """0 below ``lo``, 1 above ``hi``, linear between."""
    return min(1.0, max(0.0, (float(x) - lo) / (hi - lo)))


@dataclass
class PalmRegion:
    """Palm of one silhouette, in a cropped frame padded with background.

    ``offset`` (x, y) maps crop pixels to image pixels; ``palm`` the opened palm blob (crop);
    ``to_palm`` each crop pixel's distance to it; ``center`` (image px) the centroid of the
    inscribed-circle maxima near the best one; ``radius`` that circle's radius.
    """

    offset: np.ndarray
    palm: np.ndarray
    to_palm: np.ndarray
    center: np.ndarray
    radius: float


def find_palm(mask: np.ndarray, contour: np.ndarray, open_ratio: float) -> PalmRegion | None:
    """(H, W) uint8 clean mask and its (K, 2) outer contour -> the palm, or None."""
    x, y, w, h = cv2.boundingRect(contour.reshape(-1, 1, 2))
    g = 2  # background margin: the image border counts as outline for the distance transform
    crop = np.zeros((h + 2 * g, w + 2 * g), np.uint8)
    crop[g:g + h, g:g + w] = mask[y:y + h, x:x + w]
    offset = np.array([x - g, y - g], np.float64)
    dt = exact_distance(crop)
    _, r, _, (mx, my) = cv2.minMaxLoc(dt)
    if r < 2.0:
        return None
    # a box's maxima form a ridge: take its centroid (near the best one) as the centre
    ys, xs = np.nonzero(dt >= r - 0.75)
    near = (xs - mx) ** 2 + (ys - my) ** 2 <= r * r
    cx, cy = xs[near].mean(), ys[near].mean()
    rad = open_ratio * r
    core = (dt > rad).astype(np.uint8)
    grown = exact_distance(1 - core)
    opened = ((grown <= rad) & (crop > 0)).astype(np.uint8)
    _, lab = cv2.connectedComponents(opened, connectivity=8)
    label = lab[int(round(cy)), int(round(cx))] or lab[my, mx]
    palm = (lab == label).astype(np.uint8)
    to_palm = cv2.distanceTransform(1 - palm, cv2.DIST_L2, cv2.DIST_MASK_5)  # heights only
    return PalmRegion(offset, palm, to_palm, np.array([cx, cy]) + offset, float(r))


def _sample(mask: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-pixel values of (..., 2) image points: (inside the mask, inside the image)."""
    H, W = mask.shape
    ix = np.rint(pts[..., 0]).astype(np.int64)
    iy = np.rint(pts[..., 1]).astype(np.int64)
    inside = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
    val = np.zeros(ix.shape, bool)
    val[inside] = mask[iy[inside], ix[inside]] > 0
    return val, inside


def _run_extent(on: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of a (S, T) bool array: the contiguous run through column c -> (first, last) col
    (last < first where the centre itself is off)."""
    T = on.shape[1]
    off = ~on
    right = off[:, c:]
    hi = np.where(right.any(1), right.argmax(1), T - c) + c - 1  # last on-column right of c
    left = off[:, :c + 1][:, ::-1]
    lo = c - np.where(left.any(1), left.argmax(1), c + 1) + 1
    return lo, hi


NECK_NARROWING = 0.2
"""a neck is this much narrower than the palm's inscribed circle (a fraction of its
diameter)."""
NECK_RUN = 0.5
"""and its width holds (within a few px) from there for this many palm radii, and 10 px at
least (a palm's rounded end narrows on instead)."""
BORDER_PX = 3
"""a chord ending this near the image border may be cut short by it."""


def find_wrist(mask: np.ndarray, center: np.ndarray, radius: float, u: np.ndarray
               ) -> tuple[np.ndarray, float, bool]:
    """Wrist point, confidence and whether an arm goes on past it.

    Walks from the palm centre against ``u`` (the wrist → fingers direction), measuring the
    silhouette's cross-section across u. A neck, a cross-section more than ``NECK_NARROWING``
    under the diameter of the palm's inscribed circle from which the width holds (within a few
    px) for ``NECK_RUN`` palm radii and 10 px, is a wrist joining an arm, whether the arm runs
    on, out of the image or ends in it (a sleeve, a crop, a wrist stub): its first such chord
    is the wrist. Else a cross-section that narrows less and widens again (or runs to the
    border) is: its narrowest place (nearest the palm). Otherwise the silhouette's end
    opposite the fingers is. The last ``0.3`` palm radii before the silhouette ends (a rounded
    end: a box's corners, a fist, a stub's end) never hold the wrist.

    Returns:
        ``(wrist (2,), confidence, arm)``: ``arm`` is True where the silhouette reaches the
        image border past the wrist or goes on past a neck (the pixels beyond the wrist are
        then an arm's, :func:`~torchhand.features.cut_forearm`).
    """
    v = np.array([u[1], -u[0]])
    T = int(2.5 * radius) + 3
    s = np.arange(0.0, 4.0 * radius + 8.0)
    t = np.arange(-T, T + 1, dtype=np.float64)
    pts = center - s[:, None, None] * u + t[None, :, None] * v  # (S, 2T+1, 2)
    on, in_img = _sample(mask, pts)
    centre_on = on[:, T]
    stop = np.flatnonzero(~centre_on)
    n = int(stop[0]) if len(stop) else len(s)  # first step off the silhouette
    if n < 2:
        return center.copy(), 0.0, False
    at_border = bool(n < len(s) and not in_img[n, T])  # left the image, still on the mask
    lo, hi = _run_extent(on[:n], T)
    width = (hi - lo + 1).astype(np.float64)
    mid = center - s[:n, None] * u + (0.5 * (lo + hi) - T)[:, None] * v  # chord midpoints
    rows = np.arange(n)
    # a chord the image border cuts short says nothing about the silhouette's width; the
    # cleaned mask may stop a pixel or two short of the border it runs into
    clipped = ~in_img[rows, np.clip(lo - BORDER_PX, 0, 2 * T)] | \
        ~in_img[rows, np.clip(hi + BORDER_PX, 0, 2 * T)]
    reaches_border = at_border or bool(clipped[-max(1, int(0.3 * radius)):].any())
    open_end = reaches_border or n == len(s)  # runs on: an arm, not the palm's end
    w_palm = width[: max(1, int(0.5 * radius))].max()
    # an end in the background is rounded (a box's corners, a fist, an arm cut short that
    # ends at the border): keep clear of it
    a, b = int(0.5 * radius), n - max(2, int(0.3 * radius))
    cand = np.flatnonzero(~clipped[a:b]) + a
    tol = max(2.5, 0.05 * w_palm)  # widths this close are one width
    if len(cand):
        # a neck: narrower than the palm's inscribed circle and as narrow for a while, an arm
        # (one cut short too: a sleeve, a crop, a wrist stub, ending in the image or at its
        # border). The palm's own end (a trapezoid, rounded corners) narrows on toward its end
        # instead, and the palm below a thumb is narrower than the chord across the thumb's
        # base but not than the circle that fits in the palm. The neck is the first such
        # chord, nearest the palm, from which the width holds (within tol) that long: the
        # narrowest chord may lie in the stub's rounded end
        narrow = cand[width[cand] < (1.0 - NECK_NARROWING) * 2.0 * radius]
        if len(narrow):
            i = np.arange(b)
            off = (np.abs(width[None, :b] - width[narrow, None]) > tol) & (i >= narrow[:, None])
            run = np.where(off.any(1), off.argmax(1), b) - narrow  # (len(narrow),)
            # and 10 px at least: an edge-on palm's small radius would let its slowly
            # narrowing end pass
            held = np.flatnonzero(run >= max(10.0, NECK_RUN * radius))
            if len(held):
                j = int(narrow[held[0]])
                neck = 1.0 - width[j] / (2.0 * radius)
                return mid[j], ramp(neck, NECK_NARROWING, 0.35), True
        wc = width[cand]
        # else an arm that narrows less: nearest the palm among the narrowest (a forearm
        # widens away from the wrist)
        k = int(cand[np.flatnonzero(wc <= wc.min() + tol)[0]])
        narrowing = (w_palm - width[k]) / w_palm
        later = cand[cand > k]
        widens = len(later) > 0 and width[later].max() > width[k] * 1.08
        if narrowing > 0.08 and (widens or open_end):
            return mid[k], ramp(narrowing, 0.05, 0.2), reaches_border
    if open_end:
        ok = np.flatnonzero(~clipped)
        return mid[ok[-1] if len(ok) else n - 1], 0.3, reaches_border
    # the palm's end: from a chord midpoint a little inside, step to the outline along -u
    k = max(0, n - 4)
    steps = np.arange(0.0, 12.0, 0.25)
    ray = mid[k] - steps[:, None] * u
    inside, _ = _sample(mask, ray)
    out = np.flatnonzero(~inside)
    end = ray[out[0]] if len(out) else ray[-1]
    return end, 1.0, False


def fit_palm_sides(contour: np.ndarray, keep: np.ndarray, center: np.ndarray, radius: float,
                   u: np.ndarray, wrist: np.ndarray | None, top: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The palm's left and right side lines from the palm's share of the outline.

    Args:
        contour: (K, 2) outer contour (image px, sub-pixel), ordered.
        keep: (K,) bool, the points that belong to the palm (not a finger, not the border).
        u: unit wrist → fingers direction; "left" is toward (u_y, -u_x).
        wrist: the wrist point (sides start there) or None; top: the highest finger base,
            as a distance along u from the centre (sides end there).

    Returns:
        lines (2, 2) (α, ρ) directed along u, NaN if unseen; confidence (2,).
    """
    lines = np.full((2, 2), np.nan)
    conf = np.zeros(2)
    K = len(contour)
    if K < 16:
        return lines, conf
    p = contour.astype(np.float64)
    k = 3
    tang = np.roll(p, -k, 0) - np.roll(p, k, 0)
    tn = np.linalg.norm(tang, axis=1) + 1e-9
    along = np.abs(tang @ u) / tn >= np.cos(np.deg2rad(30))  # edge runs roughly along u
    v = np.array([u[1], -u[0]])
    a = (p - center) @ u
    b = (p - center) @ v
    lo = ((wrist - center) @ u) - 1.0 if wrist is not None else -np.inf
    band = keep & along & (a >= lo) & (a <= top + 2.0)
    for side, sel in enumerate((band & (b > 0.35 * radius), band & (b < -0.35 * radius))):
        q = p[sel]
        if len(q) < max(6, int(0.25 * radius)):
            continue
        fit = robust_line_np(q, guess=u)
        if fit is None:
            continue
        m, d, rms, w = fit
        if d @ u < 0:
            d = -d
        t = (q - m) @ d
        extent = float(np.ptp(t[w > 0.5])) if (w > 0.5).sum() > 1 else 0.0
        lines[side] = np.arctan2(d[1], d[0]), m[0] * d[1] - m[1] * d[0]
        conf[side] = ramp(extent / radius, 0.25, 0.8) * (1.0 - ramp(rms, 1.5, 4.0))
    lines[conf <= 0] = np.nan
    return lines, conf
