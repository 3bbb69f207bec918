"""The mirror-depth ambiguity of a rigid part (digest §5, eq. 28).

A finger link turning about the joint at its root traces a circle. Seen by a weak-perspective
camera, two angles on that circle project alike: the one the link has and its reflection about
the angle where the link is parallel to the image plane (the depth turning point). There the
projection is stationary in the angle, which eq. 28 detects: ``‖∂h_i/∂θ_i‖ ≈ 0``.

For a link vector ``v`` (camera frame, from its root joint) turning about the unit axis ``a``,
write ``v = (a·v) a + v⊥`` and ``w = a × v⊥``. Turning by ``φ`` gives
``v(φ) = (a·v) a + cos φ v⊥ + sin φ w``. When ``a`` lies in the image plane the image of
``v(φ)`` moves only along ``b = ẑ × a / |ẑ × a|``, as ``cos φ (v⊥·b) + sin φ (w·b)
= A cos(φ - φ*)`` with ``φ* = atan2(w·b, v⊥·b)``, so ``φ = 2φ*`` reproduces the projection
exactly. For a tilted axis the same ``φ`` is the best reflection along ``b`` and only
approximate; the caller's update sorts out the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..core.angles import wrap_angle
from ..core.linalg import on_whole_blocks
from .camera import rotate

__all__ = ["MirrorParts", "MirrorAnalysis"]


@dataclass
class MirrorAnalysis:
    """Per part (finger link) at a batch of states."""

    ambiguity: Tensor  # (B, S) ‖∂(image of the link's end)/∂θ‖ / |link|: eq. 28, in [0, 1]
    delta: Tensor  # (B, S) radians: θ_sym = θ + delta reproduces the link's projection
    valid: Tensor  # (B, S) bool: the root axis is far enough from the viewing direction
    image_points: Tensor  # (B, P, 2) every model point in the image, at these states


class MirrorParts:
    """The rigid parts of a hand whose root joint can mirror them in depth.

    A part is a finger link; its root joint is the joint that carries it (``theta{f}{j}`` for
    link ``r{f}{j}``), its start the previous keypoint and its end the link's keypoint.

    Attributes:
        theta: (S,) index of each part's root joint within the state's ``theta`` block.
        names: the parts' link names, e.g. ``("r11", ...)``.
    """

    def __init__(self, model, min_axis_in_image: float = 0.5):
        lk = model.links
        self.model = model
        self.names = lk.names
        self.theta = lk.joint - model.layout.theta.start
        self._start, self._end = lk.start, lk.end
        self.min_axis_in_image = min_axis_in_image

    @property
    def S(self) -> int:
        return len(self.names)

    def analyse(self, x: Tensor) -> MirrorAnalysis:
        """Eq. 28 and the mirror angle of every part at states ``x`` (B, n)."""
        model = self.model
        dev = x.device
        th, end = self.theta.to(dev), self._end.to(dev)
        p, origin, axis = model.kinematics.points_and_joint_axes(x)  # (B, P|J, 3)
        q = x[:, model.layout.q]
        v = rotate(q, p[:, end] - origin[:, th])  # (B, S, 3) camera frame, image px
        a = rotate(q, axis[:, th])
        a = a / a.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        w = torch.linalg.cross(a, v, dim=-1)  # ∂v/∂θ: equals a × v⊥
        vn = v.norm(dim=-1).clamp(min=1e-12)
        ambiguity = w[..., :2].norm(dim=-1) / vn
        v_perp = v - (a * v).sum(-1, keepdim=True) * a
        a_xy = a[..., :2].norm(dim=-1)
        b = torch.stack([-a[..., 1], a[..., 0]], -1) / a_xy.clamp(min=1e-12).unsqueeze(-1)
        # (on whole SIMD blocks: a few parts per state would round by their place in the batch)
        phi = on_whole_blocks(torch.atan2, (w[..., :2] * b).sum(-1), (v_perp[..., :2] * b).sum(-1))
        delta = -wrap_angle(-2 * phi)  # 2φ to (-π, π], by whole turns
        valid = (a_xy >= self.min_axis_in_image) & (vn > 1e-9)
        u = model.camera.project(x[:, model.layout.t], q, p)
        return MirrorAnalysis(ambiguity, delta, valid, u)

    def mirror(self, x: Tensor, part: int) -> Tensor:
        """States with part ``part``'s root joint mirrored (its velocity reversed): (B, n)."""
        an = self.analyse(x)
        L = self.model.layout
        k = int(self.theta[part])
        out = x.clone()
        out[:, L.theta.start + k] += an.delta[:, part]
        out[:, L.dtheta.start + k] = -x[:, L.dtheta.start + k]
        return out
