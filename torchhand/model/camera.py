"""Cameras: weak perspective (scale from the quaternion norm), orthographic (fixed scale) and
perspective (a pinhole of known focal length, on top of the weak-perspective state).

Convention:
    ``q = (q0, q1, q2, q3) = (w, x, y, z)``, unnormalised. ``R(q) = |q|² R(q/|q|)`` (digest
    eq. 6 note), so ``|q|²`` is the weak-perspective scale and ``q ≡ -q``. Image coordinates:
    pixels, x to the right, y down; the camera looks along +z of the rotated frame, so
    "depth" is the third coordinate of ``R(q) p``. The palm facing the camera with fingers up
    is ``q = sqrt(s) (0, 1, 0, 0)`` (half a turn about x).

    The perspective camera keeps the state's meaning: ``t`` is where the model's origin (the
    wrist) is seen and ``|q|²`` the image scale at the origin's depth. A point at camera-frame
    offset ``c = R(q) p`` (px) lies ``c_z`` behind the origin, is magnified by
    ``g = 1 / (1 + c_z / f)`` and seen at ``pp + (t - pp + c_xy) g``: the exact pinhole of focal
    length ``f`` (px) and principal point ``pp``. As ``f`` grows it becomes weak perspective.
    A point within a tenth of ``f`` of the camera's plane, or behind it (where a search's draw
    can put a fingertip, not a hand), is seen as if a tenth of ``f`` in front of it: finite,
    and with no slope toward the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Camera", "camera_for", "rotate", "rotate_jacobian_q", "quat_rotation_matrix"]


def quat_rotation_matrix(q: Tensor) -> Tensor:
    """(..., 4) unnormalised quaternion -> (..., 3, 3) ``|q|² R(q/|q|)``."""
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        torch.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        torch.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], -1),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1),
    ], -2)


def rotate(q: Tensor, p: Tensor) -> Tensor:
    """``R(q) p`` for q (B, 4) and points p (B, P, 3) -> (B, P, 3)."""
    return p @ quat_rotation_matrix(q).mT


def rotate_jacobian_q(q: Tensor, p: Tensor) -> Tensor:
    """∂(R(q) p)/∂q for q (B, 4), p (B, P, 3) -> (B, P, 3, 4).

    With ``R(q)p = (w² - |v|²) p + 2 (v·p) v + 2 w (v × p)`` and ``v = (x, y, z)``:
    ``∂/∂w = 2 w p + 2 v × p`` and ``∂/∂v = 2 (-p vᵀ + (v·p) I + v pᵀ - w [p]×)``.
    """
    w = q[:, None, 0:1]  # (B, 1, 1)
    v = q[:, None, 1:4].expand_as(p)  # (B, P, 3)
    dw = 2 * w * p + 2 * torch.linalg.cross(v, p, dim=-1)  # (B, P, 3)
    vp = (v * p).sum(-1)[..., None, None]  # (B, P, 1, 1)
    eye = torch.eye(3, dtype=p.dtype, device=p.device)
    px, py, pz = p.unbind(-1)
    zero = torch.zeros_like(px)
    skew = torch.stack([torch.stack([zero, -pz, py], -1), torch.stack([pz, zero, -px], -1),
                        torch.stack([-py, px, zero], -1)], -2)  # (B, P, 3, 3) [p]×
    dv = 2 * (-p.unsqueeze(-1) * v.unsqueeze(-2) + vp * eye + v.unsqueeze(-1) * p.unsqueeze(-2)
              - w[..., None] * skew)
    return torch.cat([dw.unsqueeze(-1), dv], -1)  # (B, P, 3, 4)


_NEAREST = 0.1  # the perspective camera's nearest depth, as a fraction of its focal length


@dataclass(frozen=True)
class Camera:
    """How palm-frame points reach the image.

    Attributes:
        kind: ``"weak_perspective"`` (scale ``|q|²``), ``"orthographic"`` (scale fixed to
            ``scale``, ``q`` only rotates) or ``"perspective"`` (weak perspective's state seen
            through a pinhole: see the module docstring).
        scale: pixels per model pixel for the orthographic camera.
        focal_px: the perspective camera's focal length (px of the images tracked).
        principal_point: the perspective camera's principal point ``(x, y)`` (px; the image's
            centre is ``((W - 1) / 2, (H - 1) / 2)``, pixel centres being whole numbers).
    """

    kind: str = "weak_perspective"
    scale: float = 1.0
    focal_px: float = 0.0
    principal_point: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if self.kind not in ("weak_perspective", "orthographic", "perspective"):
            raise ValueError(f"camera.kind: expected 'weak_perspective', 'orthographic' or "
                             f"'perspective', got {self.kind!r}")
        if not self.scale > 0:
            raise ValueError(f"camera.scale: expected a positive number, got {self.scale!r}")
        if self.kind == "perspective":
            f = self.focal_px
            if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f < math.inf:
                raise ValueError(f"camera.focal_px: expected a focal length > 0 (px) for the "
                                 f"perspective camera, got {f!r}")
            pp = self.principal_point
            if (not isinstance(pp, (tuple, list)) or len(pp) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                               and math.isfinite(v) for v in pp)):
                raise ValueError(f"camera.principal_point: expected (x, y) px, got {pp!r}")
            object.__setattr__(self, "principal_point", (float(pp[0]), float(pp[1])))
        elif self.focal_px:
            raise ValueError(f"camera.focal_px: only the perspective camera has one (kind "
                             f"{self.kind!r}), got {self.focal_px!r}")

    @property
    def is_perspective(self) -> bool:
        return self.kind == "perspective"

    def image_scale(self, q: Tensor) -> Tensor:
        """Image px per model px at the origin's depth: q (B, 4) -> (B,): ``|q|²``, or
        ``scale`` if orthographic."""
        if self.kind == "orthographic":
            return q.new_full(q.shape[:1], self.scale)
        return (q * q).sum(-1)

    def image_matrix(self, q: Tensor) -> Tensor:
        """The weak-perspective and orthographic cameras' linear map from model offsets to
        image offsets: q (B, 4) -> M (B, 2, 3), ``project(t, q, p) = p @ M.mT + t``. The
        pinhole has none (a ValueError)."""
        if self.is_perspective:
            raise ValueError("Camera.image_matrix: the perspective camera is not linear")
        M = quat_rotation_matrix(q)[..., :2, :]
        if self.kind == "orthographic":
            M = M * (self.scale / (q * q).sum(-1))[:, None, None]
        return M

    def to_camera(self, q: Tensor, p: Tensor) -> Tensor:
        """Camera-frame offsets from the origin (x, y image; z depth, px): q (B, 4), p (B, P, 3)
        -> (B, P, 3). Weak perspective and orthographic see a point at ``t + c_xy``; see
        :meth:`project` for every camera."""
        c = rotate(q, p)
        if self.kind == "orthographic":
            c = c * (self.scale / (q * q).sum(-1))[:, None, None]
        return c

    def _gain(self, cz: Tensor) -> Tensor:
        """The magnification ``1 / (1 + c_z / f)`` of depths cz (B, P), at most 10 (see the
        module docstring)."""
        return 1.0 / (1.0 + cz / self.focal_px).clamp(min=_NEAREST)

    def _seen(self, t: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Perspective: ``(u (B, P, 2), g (B, P), w (B, P, 2))`` for offsets c (B, P, 3), with
        ``w = t - pp + c_xy`` and the magnification ``g``."""
        pp = c.new_tensor(self.principal_point)
        g = self._gain(c[..., 2])
        w = c[..., :2] + (t - pp).unsqueeze(1)
        return pp + w * g[..., None], g, w

    def project(self, t: Tensor, q: Tensor, p: Tensor) -> Tensor:
        """Image points: t (B, 2), q (B, 4), p (B, P, 3) -> (B, P, 2)."""
        c = self.to_camera(q, p)
        if self.is_perspective:
            return self._seen(t, c)[0]
        return c[..., :2] + t.unsqueeze(1)

    def project_magnified(self, t: Tensor, q: Tensor, p: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`project` and each point's magnification: ``(u (B, P, 2), g (B, P))``, ``g``
        how much larger than at the origin's depth the camera sees a small part there (1 but
        for the perspective camera)."""
        c = self.to_camera(q, p)
        if self.is_perspective:
            u, g, _ = self._seen(t, c)
            return u, g
        return c[..., :2] + t.unsqueeze(1), p.new_ones(p.shape[:2])

    def project_jacobian(self, t: Tensor, q: Tensor, p: Tensor, dp_dx: Tensor,
                         t_sl: slice, q_sl: slice, magnification: bool = False
                         ) -> tuple[Tensor, ...]:
        """Image points and their Jacobian w.r.t. the state.

        Args:
            t: (B, 2); q: (B, 4); p: (B, P, 3); dp_dx: (B, P, 3, n) from the kinematics.
            t_sl, q_sl: where t and q sit in the state.
            magnification: also return each point's magnification (:meth:`project_magnified`)
                and its Jacobian.

        Returns:
            ``(u (B, P, 2), du_dx (B, P, 2, n))``, and ``(g (B, P), dg_dx (B, P, n))`` after
            them where asked for.
        """
        Rm = quat_rotation_matrix(q)  # (B, 3, 3)
        c = p @ Rm.mT  # (B, P, 3)
        rows = 3 if self.is_perspective else 2
        du = torch.einsum("bij,bpjn->bpin", Rm[:, :rows], dp_dx)  # (B, P, rows, n)
        dq = rotate_jacobian_q(q, p)[..., :rows, :]  # (B, P, rows, 4)
        if self.kind == "orthographic":
            qq = (q * q).sum(-1)[:, None, None, None]  # (B, 1, 1, 1)
            dq = self.scale * (dq / qq - c[..., :2, None] * (2 * q)[:, None, None, :] / qq**2)
            du = du * (self.scale / qq)
            c = c * (self.scale / qq[..., 0])
        du = du.clone()
        du[..., q_sl] += dq
        du[..., 0, t_sl.start] += 1.0
        du[..., 1, t_sl.start + 1] += 1.0
        if not self.is_perspective:
            u = c[..., :2] + t.unsqueeze(1)
            if not magnification:
                return u, du
            return u, du, p.new_ones(p.shape[:2]), p.new_zeros(p.shape[:2] + du.shape[-1:])
        # u = pp + w g with w = t - pp + c_xy (du's first rows) and g = 1 / (1 + c_z / f)
        u, g, w = self._seen(t, c)
        slope = torch.where(g < 1 / _NEAREST, -(g * g) / self.focal_px, 0.0)
        dg = du[..., 2, :] * slope[..., None]  # (B, P, n)
        J = du[..., :2, :] * g[..., None, None] + w[..., None] * dg[..., None, :]
        return (u, J, g, dg) if magnification else (u, J)


def camera_for(focal_px: float, principal_point: tuple[float, float]) -> Camera:
    """The weak-perspective camera for ``focal_px`` 0, else the pinhole of that focal length
    and principal point ``(x, y)`` (px)."""
    if not focal_px:
        return Camera()
    return Camera("perspective", focal_px=float(focal_px),
                  principal_point=(float(principal_point[0]), float(principal_point[1])))
