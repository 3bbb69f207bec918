"""A float64 NumPy reference of the hand model: palm-frame points, ``h(x)`` and ``∂h/∂x``.

Written from the equations alone (only the model-file parser is shared with the torch code), so
tests can use it as an oracle for :mod:`torchhand.model`, and a filterpy-based peer can use it as
its measurement model. One state at a time; the joint chains of all fingers are walked together
(padded to the longest finger) so the per-call Python overhead is a loop over joint depth only.

Conventions (see ``torchhand/model/spec.py``, ``camera.py``, ``observation.py``):

* State ``x`` (n,): ``tx, ty, q0..q3, theta.. (rad), dtheta.., r.. (px), rw, rh, rd``.
* Points (P, 3), palm frame: the wrist (origin); per finger its base ``C (rw, rh, rd) + c`` then
  the distal end of each link; then start and end of every palm outline edge.
* Finger chain: ``G = rpy(rotation)`` (URDF: ``Rz(yaw) Ry(pitch) Rx(roll)``), position at the
  base; per joint ``G <- G Rot(axis, theta)``; a link adds ``G (0, r, 0)``.
* Camera, ``q = (w, x, y, z)`` unnormalised, ``R(q) = |q|² × rotation``: weak perspective
  ``u = (R(q) p)[:2] + t``; orthographic ``u = scale (R(q) p)[:2] / |q|² + t``.
* ``h`` (m,): every keypoint (wrist, bases, link ends) as (u_x, u_y); then per link, then per
  outline edge, the segment's line (α, ρ): ``α = atan2(d_y, d_x)``,
  ``ρ = (x₀ y₁ - x₁ y₀) / |d|``, ``d = u₁ - u₀``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..model.spec import PALM_DIMS, ModelSpec, load_spec

__all__ = ["NumpyHand", "numpy_hand", "rpy_matrix", "quat_matrix",
           "quat_matrix_grad"]

_MIN_LINE = 1e-6  # px; keeps a degenerate line finite (same floor as the torch side)


def _skew(a: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices ``[a]×``."""
    z = np.zeros(a.shape[:-1])
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    return np.stack([np.stack([z, -az, ay], -1),
                     np.stack([az, z, -ax], -1),
                     np.stack([-ay, ax, z], -1)], -2)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) x (N, 3) -> (N, 3); plain slicing, cheaper than np.cross for small N."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], -1)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis roll (x), pitch (y), yaw (z), radians -> ``Rz Ry Rx`` (3, 3)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]], dtype=float)
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=float)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]], dtype=float)
    return Rz @ Ry @ Rx


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """(4,) unnormalised ``(w, x, y, z)`` -> (3, 3) ``|q|² R(q/|q|)``."""
    w, x, y, z = q
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])


def quat_matrix_grad(q: np.ndarray) -> np.ndarray:
    """(4,) -> (4, 3, 3): ``∂R(q)/∂q_k``, entry by entry from :func:`quat_matrix`."""
    w, x, y, z = q
    return 2.0 * np.array([
        [[w, -z, y], [z, w, -x], [-y, x, w]],     # ∂/∂w
        [[x, y, z], [y, -x, -w], [z, w, -x]],     # ∂/∂x
        [[-y, x, w], [x, y, z], [-w, z, -y]],     # ∂/∂y
        [[-z, -w, x], [w, -z, y], [x, y, z]]])    # ∂/∂z


def _point_matrix(point) -> tuple[np.ndarray, np.ndarray]:
    """A palm point ``(Linear, Linear, Linear)`` -> ``(C (3, 3) over rw, rh, rd; c (3,))``."""
    C, c = np.zeros((3, 3)), np.zeros(3)
    for axis, (coefs, const) in enumerate(point):
        c[axis] = const
        for name, v in coefs:
            C[axis, PALM_DIMS.index(name)] += v
    return C, c


class NumpyHand:
    """The hand model of one model file and camera, in float64 NumPy, one state at a time.

    Attributes:
        n, m: state and observation sizes.
        names: state names (as ``ParameterLayout.build(...).names``).
        n_points, n_keypoints: rows of :meth:`points`; the first ``n_keypoints`` are observed
            as points (wrist, bases, link ends), the rest are palm outline ends.
        segments: ``(start, end)`` point indices (S,), (S,) of every observed line.
    """

    def __init__(self, spec: ModelSpec, kind: str = "weak_perspective", scale: float = 1.0):
        if kind not in ("weak_perspective", "orthographic"):
            raise ValueError(f"kind: expected 'weak_perspective' or 'orthographic', got {kind!r}")
        if not scale > 0:
            raise ValueError(f"scale: expected a positive number, got {scale!r}")
        self.spec, self.kind, self.scale = spec, kind, float(scale)
        fingers = spec.fingers
        joints = [jt for f in fingers for jt in f.joints]
        jn = [jt.name for jt in joints]
        ln = [jt.link.name for jt in joints if jt.link is not None]
        self.names = tuple(["tx", "ty", "q0", "q1", "q2", "q3"] + jn + [f"d{j}" for j in jn]
                           + ln + list(PALM_DIMS)
                           + (["rc"] if spec.palm.corner_range is not None else []))
        self.n = n = len(self.names)
        col = {name: i for i, name in enumerate(self.names)}
        # rw, rh, rd; an rc after them (the palm's corner cut) moves no observed point
        self._palm = slice(col["rw"], col["rw"] + 3)

        # Padded per-(finger, depth) tables; index n points at an appended 0 in the state, so a
        # padding joint has angle 0 and zero axis (identity) and a link-less joint length 0.
        F, D = len(fingers), max(len(f.joints) for f in fingers)
        self._axis = np.zeros((F, D, 3))
        self._th_idx = np.full((F, D), n)
        self._r_idx = np.full((F, D), n)
        self._R0 = np.stack([rpy_matrix(*np.radians(f.rotation)) for f in fingers])  # (F, 3, 3)
        Cc = [_point_matrix(f.base) for f in fingers]
        self._Cb = np.stack([C for C, _ in Cc])  # (F, 3, 3)
        self._cb = np.stack([c for _, c in Cc])  # (F, 3)

        base_pt, link_pt, link_f, link_d = [], [], [], []
        seg0, seg1 = [], []
        th_rows, r_rows = [], []  # (point, finger, depth of joint, depth of point, state col)
        finger_of_point = {}
        k = 1  # point 0 is the wrist
        for fi, f in enumerate(fingers):
            base_pt.append(k)
            finger_of_point[k] = fi
            prev, k = k, k + 1
            for d, jt in enumerate(f.joints):
                a = np.asarray(jt.axis, dtype=float)
                self._axis[fi, d] = a / np.linalg.norm(a)
                self._th_idx[fi, d] = col[jt.name]
                if jt.link is None:
                    continue
                self._r_idx[fi, d] = col[jt.link.name]
                link_pt.append(k), link_f.append(fi), link_d.append(d)
                finger_of_point[k] = fi
                seg0.append(prev), seg1.append(k)
                # joints and links at depth <= d move this link end
                for dd in range(d + 1):
                    th_rows.append((k, fi, dd, d, col[f.joints[dd].name]))
                    if f.joints[dd].link is not None:
                        r_rows.append((k, fi, dd, col[f.joints[dd].link.name]))
                prev, k = k, k + 1
        self.n_keypoints = K = k
        self._K = _skew(self._axis)  # (F, D, 3, 3)
        self._K2 = self._K @ self._K
        edges = [_point_matrix(p) for e in spec.palm.outline for p in (e.start, e.end)]
        E2 = len(edges)
        self._Ce = np.stack([C for C, _ in edges]) if E2 else np.zeros((0, 3, 3))  # (2E, 3, 3)
        self._ce = np.stack([c for _, c in edges]) if E2 else np.zeros((0, 3))
        self._edge_pt = np.arange(K, K + E2)
        seg0 += list(range(K, K + E2, 2))
        seg1 += list(range(K + 1, K + E2, 2))
        self.n_points = P = K + E2
        self._base_pt = np.array(base_pt)
        self._link_pt, self._link_f, self._link_d = map(np.array, (link_pt, link_f, link_d))
        self.segments = (np.array(seg0), np.array(seg1))
        self._th_rows = tuple(np.array(th_rows, dtype=int).reshape(-1, 5).T)
        self._r_rows = tuple(np.array(r_rows, dtype=int).reshape(-1, 4).T)
        self.m = 2 * K + 2 * len(seg0)

        # dp/d(rw, rh, rd) is constant: every finger point moves with its base, edges with C.
        dP0 = np.zeros((P, 3, n))
        for pt, fi in finger_of_point.items():
            dP0[pt, :, self._palm] = self._Cb[fi]
        dP0[self._edge_pt, :, self._palm] = self._Ce
        self._dP0 = dP0
        ang = np.zeros(self.m, dtype=bool)
        ang[2 * K::2] = True
        self._angle_rows = ang

    # ----------------------------------------------------------------------------- kinematics
    def _chain(self, x: np.ndarray):
        """Walk all fingers' chains together.

        Returns ``(pts (P, 3), omega, origin, end, gy)``, the last four (F, D, 3): each joint's
        world axis and position, the position after its link, and the link's direction G e_y.
        """
        xe = np.append(x, 0.0)
        th, r = xe[self._th_idx], xe[self._r_idx]  # (F, D)
        palm = x[self._palm]
        base = self._Cb @ palm + self._cb  # (F, 3)
        # Rodrigues for every joint at once, with the constant [a]× and [a]×² precomputed
        Rj = (np.eye(3) + np.sin(th)[..., None, None] * self._K
              + (1.0 - np.cos(th))[..., None, None] * self._K2)  # (F, D, 3, 3)
        Gs = np.empty_like(Rj)  # G after each joint
        G = self._R0
        for d in range(Rj.shape[1]):  # proximal to distal, all fingers at once
            G = G @ Rj[:, d]
            Gs[:, d] = G
        gy = Gs[..., :, 1]  # (F, D, 3) link directions G e_y
        steps = r[..., None] * gy
        end = base[:, None] + np.cumsum(steps, axis=1)
        origin = end - steps
        # the world axis of joint d is G_before a = G_after a (a rotation fixes its own axis)
        omega = (Gs @ self._axis[..., None])[..., 0]
        pts = np.zeros((self.n_points, 3))
        pts[self._base_pt] = base
        pts[self._link_pt] = end[self._link_f, self._link_d]
        pts[self._edge_pt] = self._Ce @ palm + self._ce
        return pts, omega, origin, end, gy

    def points(self, x: np.ndarray) -> np.ndarray:
        """(n,) state -> (P, 3) palm-frame points."""
        return self._chain(np.asarray(x, dtype=float))[0]

    def points_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) -> ``(p (P, 3), ∂p/∂x (P, 3, n))``.

        Joint at depth dd of a finger: ``∂p/∂θ = ω × (p - o)`` (ω its world axis, o its position)
        for the link ends at depth >= dd; link length: ``∂p/∂r = G e_y`` of that link.
        """
        x = np.asarray(x, dtype=float)
        pts, omega, origin, end, gy = self._chain(x)
        dP = self._dP0.copy()
        pt, f, dd, dp, c = self._th_rows
        dP[pt, :, c] = _cross(omega[f, dd], end[f, dp] - origin[f, dd])
        pt, f, dd, c = self._r_rows
        dP[pt, :, c] = gy[f, dd]
        return pts, dP

    # ---------------------------------------------------------------------------------- camera
    def _project(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(n,), (P, 3) -> (P, 2) image points."""
        q = x[2:6]
        c = p @ quat_matrix(q)[:2].T
        if self.kind == "orthographic":
            c = c * (self.scale / (q @ q))
        return c + x[0:2]

    def _project_jacobian(self, x: np.ndarray, p: np.ndarray, dP: np.ndarray):
        """(n,), (P, 3), (P, 3, n) -> ``(u (P, 2), ∂u/∂x (P, 2, n))``."""
        q = x[2:6]
        R2 = quat_matrix(q)[:2]  # (2, 3)
        c = p @ R2.T  # (P, 2)
        du = R2 @ dP  # (P, 2, n)
        dq = np.einsum("kij,pj->pik", quat_matrix_grad(q)[:, :2], p)  # (P, 2, 4)
        if self.kind == "orthographic":
            # u = s c / N with N = |q|²: ∂u/∂q = s (∂c/∂q / N - c 2qᵀ / N²)
            N = q @ q
            dq = self.scale * (dq / N - c[:, :, None] * (2.0 * q) / N**2)
            du *= self.scale / N
            c = c * (self.scale / N)
        du[:, :, 2:6] += dq
        du[:, 0, 0] += 1.0
        du[:, 1, 1] += 1.0
        return c + x[0:2], du

    def image_points(self, x: np.ndarray) -> np.ndarray:
        """(n,) -> (P, 2) image positions of every point (keypoints and outline ends)."""
        x = np.asarray(x, dtype=float)
        return self._project(x, self.points(x))

    # ------------------------------------------------------------------------------ observation
    def _lines(self, u: np.ndarray):
        s0, s1 = self.segments
        u0, u1 = u[s0], u[s1]  # (S, 2)
        d = u1 - u0
        ell = np.maximum(np.hypot(d[:, 0], d[:, 1]), _MIN_LINE)
        alpha = np.arctan2(d[:, 1], d[:, 0])
        cr = u0[:, 0] * u1[:, 1] - u1[:, 0] * u0[:, 1]
        return u0, u1, d, ell, alpha, cr

    def _assemble(self, u: np.ndarray, alpha: np.ndarray, rho: np.ndarray) -> np.ndarray:
        return np.concatenate([u[: self.n_keypoints].ravel(),
                               np.stack([alpha, rho], -1).ravel()])

    def h(self, x: np.ndarray) -> np.ndarray:
        """(n,) -> (m,) predicted observation."""
        u = self.image_points(x)
        _, _, _, ell, alpha, cr = self._lines(u)
        return self._assemble(u, alpha, cr / ell)

    def h_and_H(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) -> ``(h (m,), ∂h/∂x (m, n))`` in one pass.

        Lines, ``ℓ = |d|``, ``c = x₀y₁ - x₁y₀``: ``∂α/∂u₁ = (-d_y, d_x)/ℓ² = -∂α/∂u₀``;
        ``∂ρ/∂u = ∂c/∂u / ℓ - c ∂ℓ/∂u / ℓ²`` with ``∂c/∂u₀ = (y₁, -x₁)``,
        ``∂c/∂u₁ = (-y₀, x₀)``, ``∂ℓ/∂u₁ = d/ℓ = -∂ℓ/∂u₀``.
        """
        x = np.asarray(x, dtype=float)
        p, dP = self.points_and_jacobian(x)
        u, du = self._project_jacobian(x, p, dP)
        u0, u1, d, ell, alpha, cr = self._lines(u)
        s0, s1 = self.segments
        J0, J1 = du[s0], du[s1]  # (S, 2, n)
        ell2 = (ell * ell)[:, None]
        da1 = np.stack([-d[:, 1], d[:, 0]], -1) / ell2  # (S, 2)
        dl1 = d / ell[:, None]
        dc0 = np.stack([u1[:, 1], -u1[:, 0]], -1)
        dc1 = np.stack([-u0[:, 1], u0[:, 0]], -1)
        dr0 = dc0 / ell[:, None] + cr[:, None] * dl1 / ell2
        dr1 = dc1 / ell[:, None] - cr[:, None] * dl1 / ell2
        Ja = np.einsum("si,sin->sn", da1, J1 - J0)  # (S, n)
        Jr = np.einsum("si,sin->sn", dr0, J0) + np.einsum("si,sin->sn", dr1, J1)
        K = self.n_keypoints
        H = np.empty((self.m, self.n))
        H[: 2 * K] = du[:K].reshape(2 * K, self.n)
        H[2 * K::2] = Ja
        H[2 * K + 1::2] = Jr
        return self._assemble(u, alpha, cr / ell), H

    def H(self, x: np.ndarray) -> np.ndarray:
        """(n,) -> (m, n) analytic Jacobian ``∂h/∂x``."""
        return self.h_and_H(x)[1]

    def angle_rows(self) -> np.ndarray:
        """(m,) bool, True at every line angle α."""
        return self._angle_rows.copy()

    def residual(self, y: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
        """(m,), (m,) -> (m,) ``y - y_hat`` with the α rows wrapped to (-π, π]."""
        r = np.asarray(y, dtype=float) - np.asarray(y_hat, dtype=float)
        a = self._angle_rows
        w = np.pi - np.mod(np.pi - r[a], 2.0 * np.pi)
        r[a] = np.where(w <= -np.pi, w + 2.0 * np.pi, w)  # mod may round up to 2π
        return r

    def __repr__(self) -> str:
        return (f"NumpyHand({self.spec.name!r}, kind={self.kind!r}, scale={self.scale}, "
                f"n={self.n}, m={self.m})")


def numpy_hand(name_or_path: str | Path, kind: str = "weak_perspective",
               scale: float = 1.0) -> NumpyHand:
    """A :class:`NumpyHand` for a built-in model name or a model file path."""
    return NumpyHand(load_spec(name_or_path), kind, scale)
