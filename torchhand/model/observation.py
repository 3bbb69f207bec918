"""The observation model ``h(x)`` of a hand (digest eqs. 6-11), batched, with its Jacobian.

Components, in this order (``names[i]`` labels component i; each has 2 rows):

* ``point:<keypoint>`` — the image position (x, y) of the wrist, every finger base, joint and
  tip (eq. 6);
* ``axis:<link>`` — the central axis of each finger segment, from its proximal to its distal
  point, as the line (α, ρ) (eqs. 8-10): α = atan2(dy, dx) of the oriented segment,
  ρ = (x₀y₁ - x₁y₀)/|d| its signed distance from the image origin;
* ``palm:<edge>`` — each palm contour edge as (α, ρ), oriented as in the model file.

A component can be hidden per frame and batch element (a ``(B, C)`` visibility); hidden rows drop
out of that element's update only. A line whose predicted segment is shorter than
``min_line_px`` has no usable direction and is hidden too (see :meth:`usable`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..core.angles import wrap_angle
from ..core.linalg import on_whole_blocks
from .camera import Camera
from .kinematics import Kinematics
from .layout import ParameterLayout

__all__ = ["HandObservation"]


def _wrap(a: Tensor) -> Tensor:
    """Angles to (-π, π], by whole turns: basic arithmetic rounds the same in the vectorised
    and the scalar paths of an elementwise kernel (sin, cos and atan2 do not), so an element's
    result does not depend on where it falls in its tensor, i.e. on its batch."""
    return -wrap_angle(-a)


class HandObservation:
    """``h`` and ``∂h/∂x`` for one hand model and camera."""

    def __init__(self, kin: Kinematics, layout: ParameterLayout, camera: Camera,
                 min_line_px: float = 4.0):
        self.kin, self.layout, self.camera = kin, layout, camera
        self.min_line_px = min_line_px
        spec = kin.spec
        kp = list(kin.keypoint_names)
        seg_from, seg_to, names = [], [], [f"point:{k}" for k in kp]
        k = 1
        for f in spec.fingers:
            prev = k
            k += 1
            for jt in f.joints:
                if jt.link is not None:
                    seg_from.append(prev)
                    seg_to.append(k)
                    names.append(f"axis:{jt.link.name}")
                    prev = k
                    k += 1
        for i, e in enumerate(spec.palm.outline):
            seg_from.append(kin.n_keypoints + 2 * i)
            seg_to.append(kin.n_keypoints + 2 * i + 1)
            names.append(f"palm:{e.name}")
        self.names = tuple(names)
        self.n_points = len(kp)
        self.n_lines = len(seg_from)
        self._seg = (seg_from, seg_to)
        C = len(names)
        self.m = 2 * C
        self.row_component = torch.arange(C).repeat_interleave(2)  # (m,)
        ang = torch.zeros(self.m, dtype=torch.bool)
        ang[2 * self.n_points::2] = True  # α rows of every line
        self.angle_rows = ang

    @property
    def n_components(self) -> int:
        return len(self.names)

    def component(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown observation component {name!r}; known: "
                           f"{', '.join(self.names[:4])}, ... (see .names)") from None

    def rows(self, visible: Tensor) -> Tensor:
        """(B, C) component visibility -> (B, m) row mask."""
        return visible[:, self.row_component.to(visible.device)]

    def residual(self, y: Tensor, y_hat: Tensor, rows: Tensor | None = None) -> Tensor:
        """``y - y_hat`` with the line angles wrapped to (-π, π]; both (B, m), or (B, m') for
        the observation rows ``rows`` (m',) only."""
        r = y - y_hat
        ang = self.angle_rows if rows is None else self.angle_rows[rows]
        return torch.where(ang.to(r.device), _wrap(r), r)

    # -------------------------------------------------------------------------------- forward
    def image_points(self, x: Tensor) -> Tensor:
        """(B, n) -> (B, P, 2) image positions of every model point (keypoints, palm corners)."""
        L = self.layout
        return self.camera.project(x[:, L.t], x[:, L.q], self.kin.points(x))

    def _lines(self, u: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        i0, i1 = self._seg
        u0, u1 = u[:, i0], u[:, i1]  # (B, S, 2)
        d = u1 - u0
        ell = d.norm(dim=-1).clamp(min=1e-6)  # (B, S)
        alpha = on_whole_blocks(torch.atan2, d[..., 1], d[..., 0])
        rho = (u0[..., 0] * u1[..., 1] - u1[..., 0] * u0[..., 1]) / ell
        return alpha, rho, ell

    def _assemble(self, u: Tensor, alpha: Tensor, rho: Tensor) -> Tensor:
        B = u.shape[0]
        pts = u[:, : self.n_points].reshape(B, -1)
        lines = torch.stack([alpha, rho], -1).reshape(B, -1)
        return torch.cat([pts, lines], -1)  # (B, m)

    def __call__(self, x: Tensor) -> Tensor:
        """h(x): (B, n) -> (B, m)."""
        u = self.image_points(x)
        alpha, rho, _ = self._lines(u)
        return self._assemble(u, alpha, rho)

    def segment_lengths(self, x: Tensor) -> Tensor:
        """(B, n) -> (B, S) projected length of every line's segment, px."""
        return self._lines(self.image_points(x))[2]

    def usable(self, x: Tensor) -> Tensor:
        """(B, C) bool: False for lines too short at ``x`` to have a direction."""
        return self.usable_from_lengths(self.segment_lengths(x))

    def usable_from_lengths(self, ell: Tensor, min_line_px: float | None = None) -> Tensor:
        """(B, S) segment lengths -> (B, C) bool: points always, lines from ``min_line_px``
        (default: this observation's ``min_line_px``)."""
        thr = self.min_line_px if min_line_px is None else min_line_px
        ok_pts = torch.ones(ell.shape[0], self.n_points, dtype=torch.bool, device=ell.device)
        return torch.cat([ok_pts, ell >= thr], -1)

    def row_std(self, point_std: float, angle_std: float, rho_std: float,
                dtype=torch.float64, device=None) -> Tensor:
        """(m,) noise std of every row: ``point_std`` (px) on point coordinates, ``angle_std``
        (radians) on line angles α, ``rho_std`` (px) on line distances ρ."""
        std = torch.full((self.m,), point_std, dtype=dtype, device=device)
        lines = torch.arange(self.m, device=device) >= 2 * self.n_points
        ang = self.angle_rows.to(std.device)
        std[ang] = angle_std
        std[lines & ~ang] = rho_std
        return std

    # ------------------------------------------------------------------------------- jacobian
    def value_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(h (B, m), ∂h/∂x (B, m, n), segment lengths (B, S))``, analytic.

        Lines: with ``d = u₁ - u₀``, ``ℓ = |d|``, ``c = x₀y₁ - x₁y₀``:
        ``∂α/∂u₁ = (-d_y, d_x)/ℓ² = -∂α/∂u₀``; ``∂ρ/∂u = ∂c/∂u / ℓ - c ∂ℓ/∂u / ℓ²`` with
        ``∂c/∂u₀ = (y₁, -x₁)``, ``∂c/∂u₁ = (-y₀, x₀)``, ``∂ℓ/∂u₁ = d/ℓ = -∂ℓ/∂u₀``.
        """
        L = self.layout
        p, dp = self.kin.points_and_jacobian(x)
        u, du = self.camera.project_jacobian(x[:, L.t], x[:, L.q], p, dp, L.t, L.q)
        alpha, rho, ell = self._lines(u)
        i0, i1 = self._seg
        u0, u1 = u[:, i0], u[:, i1]  # (B, S, 2)
        J0, J1 = du[:, i0], du[:, i1]  # (B, S, 2, n)
        d = u1 - u0
        ell2 = (ell * ell).unsqueeze(-1)
        da1 = torch.stack([-d[..., 1], d[..., 0]], -1) / ell2  # (B, S, 2)
        c = (u0[..., 0] * u1[..., 1] - u1[..., 0] * u0[..., 1]).unsqueeze(-1)
        el = ell.unsqueeze(-1)
        dl1 = d / el
        dc0 = torch.stack([u1[..., 1], -u1[..., 0]], -1)
        dc1 = torch.stack([-u0[..., 1], u0[..., 0]], -1)
        dr0 = dc0 / el + c * dl1 / ell2
        dr1 = dc1 / el - c * dl1 / ell2
        Ja = torch.einsum("bsi,bsin->bsn", da1, J1 - J0)  # (B, S, n)
        Jr = torch.einsum("bsi,bsin->bsn", dr0, J0) + torch.einsum("bsi,bsin->bsn", dr1, J1)
        B, n = x.shape
        Jp = du[:, : self.n_points].reshape(B, -1, n)
        Jl = torch.stack([Ja, Jr], 2).reshape(B, -1, n)
        return self._assemble(u, alpha, rho), torch.cat([Jp, Jl], 1), ell

    def jacobian(self, x: Tensor) -> Tensor:
        """∂h/∂x: (B, n) -> (B, m, n)."""
        return self.value_and_jacobian(x)[1]
