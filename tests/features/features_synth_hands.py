"""Synthetic hand silhouettes with known geometry for the feature tests.

A hand is a palm box plus fingers made of capsules (one per link), drawn in a hand frame
(X across the palm, Y from the wrist toward the fingers) placed in the image at ``wrist`` and
turned by ``angle_deg`` (0 = fingers up the image, positive = clockwise on screen). Shapes are
sampled at pixel centres (exact geometry, like a renderer); ``draw_cv2`` draws the same hand
with OpenCV primitives (which fill about half a pixel wider).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass
class Finger:
    base_x: float  # hand-frame X of the base on the palm's top edge (Y = palm height)
    lengths: tuple[float, ...]
    thickness: float
    bends_deg: tuple[float, ...]  # direction of each link, relative to the previous (first:
    # relative to +Y); positive turns toward +X
    base_y: float | None = None  # default: the palm's top edge


@dataclass
class Hand:
    fingers: list[Finger]
    palm_w: float = 64.0
    palm_h: float = 72.0
    wrist: tuple[float, float] = (160.0, 220.0)
    angle_deg: float = 0.0
    forearm_w: float = 0.0  # > 0: a forearm of this width from the wrist to far off-image
    forearm_len: float = 1000.0  # ... or ending this far below the wrist (an arm cut short)
    forearm_round: bool = False  # the arm's end a half disc (a stub's rounded end), not square
    shape: tuple[int, int] = (240, 320)
    truth: dict = field(default_factory=dict)

    # hand frame -> image
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = math.radians(self.angle_deg)
        u = np.array([math.sin(a), -math.cos(a)])  # fingers direction on screen
        ex = np.array([-u[1], u[0]])  # hand-frame +X
        return np.array(self.wrist, float), ex, u

    def to_img(self, X: float, Y: float) -> np.ndarray:
        w, ex, u = self.frame()
        return w + X * ex + Y * u

    def joints(self, f: Finger) -> tuple[np.ndarray, list[np.ndarray]]:
        """Image points base, joint..., end of the last link; and link unit directions."""
        _, ex, u = self.frame()
        p = self.to_img(f.base_x, self.palm_h if f.base_y is None else f.base_y)
        pts, dirs = [p], []
        ang = 0.0
        for L, b in zip(f.lengths, f.bends_deg):
            ang += math.radians(b)
            d = math.cos(ang) * u + math.sin(ang) * ex
            p = p + L * d
            pts.append(p)
            dirs.append(d)
        return np.array(pts), dirs

    def tip(self, f: Finger) -> np.ndarray:
        pts, dirs = self.joints(f)
        return pts[-1] + 0.5 * f.thickness * dirs[-1]

    def palm_corners(self) -> np.ndarray:
        hw = 0.5 * self.palm_w
        return np.array([self.to_img(-hw, 0), self.to_img(hw, 0), self.to_img(hw, self.palm_h),
                         self.to_img(-hw, self.palm_h)])


def _seg_dist(px, py, a, b):
    d = b - a
    t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / max(d @ d, 1e-12), 0, 1)
    return np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))


def _inside_convex(px, py, poly):
    inside = np.ones(px.shape, bool)
    n = len(poly)
    area = 0.5 * sum(poly[i][0] * poly[(i + 1) % n][1] - poly[(i + 1) % n][0] * poly[i][1]
                     for i in range(n))
    s = 1.0 if area > 0 else -1.0
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        cross = (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
        inside &= s * cross >= 0
    return inside


def draw(hand: Hand) -> np.ndarray:
    """(H, W) bool, pixel-centre sampling of the exact shapes."""
    H, W = hand.shape
    py, px = np.mgrid[0:H, 0:W].astype(np.float64)
    m = _inside_convex(px, py, hand.palm_corners())
    for f in hand.fingers:
        pts, _ = hand.joints(f)
        for a, b in zip(pts[:-1], pts[1:]):
            m |= _seg_dist(px, py, a, b) <= 0.5 * f.thickness
    if hand.forearm_w > 0:
        hw = 0.5 * hand.forearm_w
        far = hand.forearm_len
        quad = [hand.to_img(-hw, 1.0), hand.to_img(hw, 1.0), hand.to_img(hw, -far),
                hand.to_img(-hw, -far)]
        m |= _inside_convex(px, py, quad)
        if hand.forearm_round:
            c = hand.to_img(0.0, -far)
            m |= (px - c[0]) ** 2 + (py - c[1]) ** 2 <= hw * hw
    return m


def draw_cv2(hand: Hand) -> np.ndarray:
    """(H, W) uint8 0/1, the same hand from OpenCV primitives (sub-pixel via ``shift``)."""
    S = 4
    k = 1 << S

    def fx(p):
        return tuple(int(round(v * k)) for v in p)

    img = np.zeros(hand.shape, np.uint8)
    cv2.fillPoly(img, [np.round(hand.palm_corners() * k).astype(np.int32)], 1, cv2.LINE_8, S)
    if hand.forearm_w > 0:
        hw = 0.5 * hand.forearm_w
        quad = np.array([hand.to_img(-hw, 1.0), hand.to_img(hw, 1.0),
                         hand.to_img(hw, -hand.forearm_len), hand.to_img(-hw, -hand.forearm_len)])
        cv2.fillConvexPoly(img, np.round(quad * k).astype(np.int32), 1, cv2.LINE_8, S)
        if hand.forearm_round:
            cv2.circle(img, fx(hand.to_img(0.0, -hand.forearm_len)), int(round(hw * k)), 1, -1,
                       cv2.LINE_8, S)
    for f in hand.fingers:
        pts, dirs = hand.joints(f)
        r = 0.5 * f.thickness
        for a, b, d in zip(pts[:-1], pts[1:], dirs):
            n = np.array([-d[1], d[0]]) * r
            quad = np.array([a + n, b + n, b - n, a - n])
            cv2.fillConvexPoly(img, np.round(quad * k).astype(np.int32), 1, cv2.LINE_8, S)
            cv2.circle(img, fx(a), int(round(r * k)), 1, -1, cv2.LINE_8, S)
            cv2.circle(img, fx(b), int(round(r * k)), 1, -1, cv2.LINE_8, S)
    return img


def centred_wrist(angle_deg: float, reach: float, centre=(160.0, 120.0)) -> tuple[float, float]:
    """The wrist that puts a hand reaching ``reach`` px along its axis mid-image."""
    a = math.radians(angle_deg)
    return centre[0] - 0.5 * reach * math.sin(a), centre[1] + 0.5 * reach * math.cos(a)


def two_finger(angle_deg=0.0, spread=(-8.0, 8.0), bends=((0, 0, 0), (0, 0, 0)), **kw) -> Hand:
    """The two-finger model's palm and widths, shorter links so it fits a 240 x 320 image."""
    fingers = [Finger(-16.0, (50, 34, 28), 16.0, (spread[0] + bends[0][0],) + bends[0][1:]),
               Finger(16.0, (48, 33, 27), 16.0, (spread[1] + bends[1][0],) + bends[1][1:])]
    kw.setdefault("wrist", centred_wrist(angle_deg, 190.0))
    return Hand(fingers, angle_deg=angle_deg, **kw)


def five_finger(angle_deg=0.0, drop=(), **kw) -> Hand:
    """Thumb on the left (-X) from low on the palm, four spread fingers on top."""
    fingers = [
        Finger(-30.0, (40, 30, 26), 18.0, (-55, 12, 8), base_y=16.0),  # thumb
        Finger(-24.0, (42, 26, 22), 15.0, (-16, 0, 0)),
        Finger(-8.0, (46, 29, 24), 15.0, (-5, 0, 0)),
        Finger(8.0, (44, 27, 22), 14.0, (6, 0, 0)),
        Finger(24.0, (34, 21, 18), 13.0, (18, 0, 0)),
    ]
    fingers = [f for i, f in enumerate(fingers) if i not in drop]
    kw.setdefault("wrist", centred_wrist(angle_deg, 175.0))
    kw.setdefault("palm_h", 70.0)
    return Hand(fingers, angle_deg=angle_deg, **kw)


def ragged(mask: np.ndarray, seed: int, p: float = 0.5) -> np.ndarray:
    """Flip a random share ``p`` of the pixels along the outline (±1 px raggedness)."""
    rng = np.random.default_rng(seed)
    m = mask.astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    edge = (cv2.dilate(m, k) - cv2.erode(m, k)) > 0
    flip = edge & (rng.random(m.shape) < p)
    out = m.copy()
    out[flip] ^= 1
    return out.astype(bool)


def line_of(p0: np.ndarray, p1: np.ndarray) -> tuple[float, float]:
    """(α, ρ) of the directed line p0 → p1, as in the observation model."""
    d = p1 - p0
    return math.atan2(d[1], d[0]), (p0[0] * p1[1] - p1[0] * p0[1]) / float(np.linalg.norm(d))


def angle_diff_deg(a: float, b: float) -> float:
    return abs(math.degrees(math.atan2(math.sin(a - b), math.cos(a - b))))


def dist_to_polyline(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(M, 2) points -> (M,) distance to the polyline (K, 2)."""
    best = np.full(len(p), np.inf)
    for a, b in zip(poly[:-1], poly[1:]):
        best = np.minimum(best, _seg_dist(p[:, 0], p[:, 1], a, b))
    return best
