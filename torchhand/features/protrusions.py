"""Finger-like protrusions of one silhouette (NumPy, per image).

The outline leaves the palm blob in *runs*; each run is split into fingers at the valleys
between its tips (peaks of the distance to the palm). A finger's two sides are paired by
mutual nearest neighbours: on parallel sides that pairs each point with the one straight
across, and it skips the round tip cap and any flare where the side turns into the palm. The
pairs' midpoints are the centreline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .palm import PalmRegion, ramp

__all__ = ["Protrusion", "find_protrusions", "palm_runs"]


@dataclass
class Protrusion:
    """One protrusion (image px). ``centreline`` (L, 2) evenly spaced base → tip."""

    tip: np.ndarray
    base: np.ndarray
    length: float
    width: float
    taper: float  # the straight part's width change base -> tip over its length, / width
    centreline: np.ndarray
    confidence: float
    truncated: bool  # part of it lies on the image border: its tip is not seen
    index: np.ndarray  # contour indices of its outline
    root_dir: np.ndarray  # unit direction of its centreline at the base


def palm_runs(in_palm: np.ndarray) -> list[np.ndarray]:
    """(K,) bool, contour points on the palm -> index arrays of the off-palm runs (cyclic)."""
    K = len(in_palm)
    if in_palm.all() or not in_palm.any():
        return []
    start = int(np.flatnonzero(in_palm)[0])
    order = (np.arange(K) + start) % K  # begins on the palm: no run wraps around
    off = ~in_palm[order]
    edges = np.diff(np.concatenate([[0], off.astype(np.int8), [0]]))
    return [order[a:b] for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]


def _smooth(h: np.ndarray, k: int = 5) -> np.ndarray:
    pad = np.concatenate([np.full(k // 2, h[0]), h, np.full(k // 2, h[-1])])
    return np.convolve(pad, np.ones(k) / k, mode="valid")


def _peaks(h: np.ndarray, prominence: float, min_height: float) -> list[int]:
    """Indices of the peaks of h standing ``prominence`` above the valleys to either side."""
    n = len(h)
    if n < 3:
        return []
    hp = np.concatenate([[-np.inf], h, [-np.inf]])
    cand = np.flatnonzero((hp[1:-1] >= hp[:-2]) & (hp[1:-1] > hp[2:]) & (h >= min_height))
    out = []
    for i in cand:
        hi = np.flatnonzero(h[:i] > h[i])
        left = h[hi[-1] + 1:i + 1].min() if len(hi) else h[:i + 1].min()
        hi = np.flatnonzero(h[i + 1:] > h[i])
        right = h[i:i + 1 + hi[0] + 1].min() if len(hi) else h[i:].min()
        if h[i] - max(left, right) >= prominence:
            out.append(int(i))
    return out


def _unit(d: np.ndarray) -> np.ndarray:
    return d / max(math.hypot(d[0], d[1]), 1e-12)


def _direction(pts: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Principal direction of (k, 2) points, signed along ``toward``."""
    if len(pts) < 2:
        return _unit(toward)
    q = pts - pts.mean(0)
    d = np.linalg.eigh(q.T @ q)[1][:, 1]
    return d if d @ toward >= 0 else -d


def _arc(pts: np.ndarray) -> np.ndarray:
    d = np.diff(pts, axis=0)
    return np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])


def _resample(pts: np.ndarray, L: int) -> tuple[np.ndarray, float]:
    s = _arc(pts)
    t = np.linspace(0.0, s[-1], L)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], 1), float(s[-1])


def _cap_extreme(rel: np.ndarray, d: np.ndarray, w: float) -> np.ndarray:
    """The extreme along d of a tip cap's outline points rel (k, 2) (relative to a centreline
    point): the vertex of a parabola fit to the cap's top, which a one-pixel bump cannot
    drag sideways the way the single extreme point would."""
    n = np.array([-d[1], d[0]])
    ax, lat = rel @ d, rel @ n
    top = ax >= ax.max() - 0.35 * w
    if top.sum() >= 5:
        x = lat[top]
        c2, c1, c0 = np.linalg.lstsq(np.stack([x * x, x, np.ones_like(x)], 1), ax[top],
                                     rcond=None)[0]
        if c2 < 0:
            lv = float(np.clip(-c1 / (2 * c2), lat[top].min(), lat[top].max()))
            return (c0 + c1 * lv + c2 * lv * lv) * d + lv * n
    best = ax >= ax.max() - 0.5
    return ax.max() * d + lat[best].mean() * n


def _finger(q: np.ndarray, t: int, palm: PalmRegion, L: int
            ) -> tuple[np.ndarray, ...] | None:
    """Centreline, tip, base, length, width, taper and basal direction of the outline piece
    q (n, 2) whose tip is near index t, or None when its sides do not pair up."""
    A, B = q[: t + 1], q[t:][::-1]  # both sides, base → tip
    if len(A) < 3 or len(B) < 3:
        return None
    D = np.hypot(A[:, None, 0] - B[None, :, 0], A[:, None, 1] - B[None, :, 1])
    nn_a, nn_b = D.argmin(1), D.argmin(0)
    i = np.flatnonzero(np.abs(nn_b[nn_a] - np.arange(len(A))) <= 2)
    if len(i) < 3:
        return None
    j = nn_a[i]
    wid = D[i, j]
    w_med = float(np.median(wid))
    ok = (wid >= 0.5 * w_med) & (wid <= 1.5 * w_med)
    i, j, wid = i[ok], j[ok], wid[ok]
    if len(i) < 3 or w_med < 2:
        return None
    order = np.argsort(i + j, kind="stable")
    mids = 0.5 * (A[i[order]] + B[j[order]])
    if len(mids) >= 5:  # pixel staircases jitter by ~½ px; average neighbours
        mids[2:-2] = (mids[:-4] + mids[1:-3] + mids[2:-2] + mids[3:-1] + mids[4:]) / 5
    arc = _arc(mids)
    # the tip: the outline's extreme point along the distal direction
    tip_guess = q[t]
    distal = _direction(mids[arc >= arc[-1] - 2 * w_med], tip_guess - mids[0])
    cap = q[max(0, t - int(2 * w_med)): t + int(2 * w_med) + 1]
    tip = _cap_extreme(cap - mids[-1], distal, w_med) + mids[-1]
    # the base: the lowest cross-section, or where its axis enters the palm if that is far
    basal = _direction(mids[arc <= 2 * w_med], distal)
    steps = np.arange(0.0, max(3.0 * w_med, palm.radius), 0.5)
    ray = mids[0] - steps[:, None] * basal - palm.offset
    ix, iy = np.rint(ray[:, 0]).astype(int), np.rint(ray[:, 1]).astype(int)
    h, w = palm.palm.shape
    ins = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    hit = np.zeros(len(ray), bool)
    hit[ins] = palm.palm[iy[ins], ix[ins]] > 0
    first = np.flatnonzero(hit)
    gap = steps[first[0]] if len(first) else np.inf
    base = mids[0] if gap <= 0.35 * w_med else mids[0] - min(gap, steps[-1]) * basal
    path = np.concatenate([base[None], mids, tip[None]]) if gap > 0.35 * w_med \
        else np.concatenate([mids, tip[None]])
    line, length = _resample(path, L)
    core = np.abs(wid - w_med) <= 0.3 * w_med
    # no cross-section near the median (w_med NaN, or a very uneven protrusion): not seen
    width = float(wid[core].mean()) if core.any() else float("nan")
    return line, tip, base, length, width, _taper(arc, wid[order], core[order], length), basal


def _taper(arc: np.ndarray, wid: np.ndarray, core: np.ndarray, length: float) -> float:
    """How much a protrusion narrows from base to tip: the least-squares slope of its
    straight part's widths ``wid`` along the centreline (``arc`` px), times ``-length`` over
    their mean (0: parallel sides; 0.4: 20 % wider than the mean at the base, 20 % narrower
    at the tip). Relative to its own length, so a finger seen foreshortened reads alike. NaN
    with fewer than 5 cross-sections, or where they span less than a width."""
    a, w = arc[core], wid[core]
    if len(a) < 5 or np.ptp(a) < w.mean():
        return float("nan")
    a = a - a.mean()
    return float(-(a @ (w - w.mean())) / (a @ a) * length / w.mean())


def find_protrusions(contour: np.ndarray, points: np.ndarray, palm: PalmRegion,
                     shape: tuple[int, int], L: int, prominence: float) -> list[Protrusion]:
    """Every protrusion off the palm, fingers or not, of the outline: ``contour`` (K, 2) int
    pixels (they label what is palm or border), ``points`` (K, 2) the same, sub-pixel."""
    H, W = shape
    c = contour.astype(np.int64) - palm.offset.astype(np.int64)  # crop pixels
    in_palm = palm.palm[c[:, 1], c[:, 0]] > 0
    height = palm.to_palm[c[:, 1], c[:, 0]]
    border = (contour[:, 0] == 0) | (contour[:, 1] == 0) | (contour[:, 0] == W - 1) | \
        (contour[:, 1] == H - 1)
    r = palm.radius
    out = []
    for run in palm_runs(in_palm):
        h = _smooth(height[run])
        if len(run) < 8 or h.max() < 0.2 * r:
            continue
        peaks = _peaks(h, max(3.0, prominence * r), 0.2 * r)
        cuts = [0] + [p0 + int(np.argmin(h[p0:p1])) for p0, p1 in zip(peaks[:-1], peaks[1:])] \
            + [len(run) - 1]
        for k, p in enumerate(peaks):
            idx = run[cuts[k]: cuts[k + 1] + 1]
            got = _finger(points[idx], p - cuts[k], palm, L)
            if got is None:
                continue
            line, tip, base, length, width, taper, root = got
            conf = (ramp(length / width, 1.2, 2.2)
                    * ramp(width / r, 0.12, 0.25) * (1.0 - ramp(width / r, 0.85, 1.2))
                    * ramp(length / r, 0.3, 0.6))
            out.append(Protrusion(tip, base, length, width, taper, line, conf,
                                  bool(border[idx].any()), idx, root))
    return out
