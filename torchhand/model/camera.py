"""Cameras: weak perspective (scale from the quaternion norm) and orthographic (fixed scale).

Convention:
    ``q = (q0, q1, q2, q3) = (w, x, y, z)``, unnormalised. ``R(q) = |q|² R(q/|q|)`` (digest
    eq. 6 note), so ``|q|²`` is the weak-perspective scale and ``q ≡ -q``. Image coordinates:
    pixels, x to the right, y down; the camera looks along +z of the rotated frame, so
    "depth" is the third coordinate of ``R(q) p``. The palm facing the camera with fingers up
    is ``q = sqrt(s) (0, 1, 0, 0)`` (half a turn about x).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Camera", "rotate", "rotate_jacobian_q", "quat_rotation_matrix"]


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


@dataclass(frozen=True)
class Camera:
    """How palm-frame points reach the image.

    Attributes:
        kind: ``"weak_perspective"`` (scale ``|q|²``) or ``"orthographic"`` (scale fixed to
            ``scale``, ``q`` only rotates).
        scale: pixels per model pixel for the orthographic camera.
    """

    kind: str = "weak_perspective"
    scale: float = 1.0

    def __post_init__(self):
        if self.kind not in ("weak_perspective", "orthographic"):
            raise ValueError(f"camera.kind: expected 'weak_perspective' or 'orthographic', "
                             f"got {self.kind!r}")
        if not self.scale > 0:
            raise ValueError(f"camera.scale: expected a positive number, got {self.scale!r}")

    def image_scale(self, q: Tensor) -> Tensor:
        """Image px per model px: q (B, 4) -> (B,): ``|q|²``, or ``scale`` if orthographic."""
        if self.kind == "orthographic":
            return q.new_full(q.shape[:1], self.scale)
        return (q * q).sum(-1)

    def to_camera(self, q: Tensor, p: Tensor) -> Tensor:
        """Camera-frame points (x, y image; z depth): q (B, 4), p (B, P, 3) -> (B, P, 3)."""
        c = rotate(q, p)
        if self.kind == "orthographic":
            c = c * (self.scale / (q * q).sum(-1))[:, None, None]
        return c

    def project(self, t: Tensor, q: Tensor, p: Tensor) -> Tensor:
        """Image points: t (B, 2), q (B, 4), p (B, P, 3) -> (B, P, 2)."""
        return self.to_camera(q, p)[..., :2] + t.unsqueeze(1)

    def project_jacobian(self, t: Tensor, q: Tensor, p: Tensor, dp_dx: Tensor,
                         t_sl: slice, q_sl: slice) -> tuple[Tensor, Tensor]:
        """Image points and their Jacobian w.r.t. the state.

        Args:
            t: (B, 2); q: (B, 4); p: (B, P, 3); dp_dx: (B, P, 3, n) from the kinematics.
            t_sl, q_sl: where t and q sit in the state.

        Returns:
            ``(u (B, P, 2), du_dx (B, P, 2, n))``.
        """
        Rm = quat_rotation_matrix(q)  # (B, 3, 3)
        c = p @ Rm.mT  # (B, P, 3)
        du = torch.einsum("bij,bpjn->bpin", Rm[:, :2], dp_dx)  # (B, P, 2, n)
        dq = rotate_jacobian_q(q, p)[..., :2, :]  # (B, P, 2, 4)
        if self.kind == "orthographic":
            qq = (q * q).sum(-1)[:, None, None, None]  # (B, 1, 1, 1)
            dq = self.scale * (dq / qq - c[..., :2, None] * (2 * q)[:, None, None, :] / qq**2)
            du = du * (self.scale / qq)
            c = c * (self.scale / qq[..., 0])
        du = du.clone()
        du[..., q_sl] += dq
        du[..., 0, t_sl.start] += 1.0
        du[..., 1, t_sl.start + 1] += 1.0
        return c[..., :2] + t.unsqueeze(1), du
