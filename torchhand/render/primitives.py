"""The model's parts as 2-D primitives in the image: finger capsules and the projected palm box.

Each finger link is a capsule: the segment between consecutive finger keypoints, widened by half
the link's ``thickness`` times the camera's image scale. The palm is the box
``x ∈ [-rw/2, rw/2], y ∈ [0, rh], z ∈ [-rd/2, rd/2]`` of the palm frame; a box projects to the
2-D zonotope ``c + Σ_i λ_i g_i`` (``λ_i ∈ [-1/2, 1/2]``), ``g_i`` the three projected edge
vectors, i.e. the hexagon that is the convex hull of the 8 projected corners.

Convention:
    Image pixels, x right and y down, as ``model.camera``. A *grid* is a raster whose pixel
    ``(i, j)`` has its centre at image point ``origin + ((j, i) + 1/2) / scale - 1/2`` (the
    convention of ``cv2.resize``), so ``scale = 1, origin = 0`` puts pixel centres on integer
    image coordinates, like OpenCV's drawing functions.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from ..core import check_float, check_shape
from ..model.hand import HandModel

__all__ = ["Primitives", "project_primitives"]


@dataclass(frozen=True)
class Primitives:
    """Capsules and palm zonotopes of M hands.

    Attributes:
        a, b: (M, S, 2) capsule segment ends (px).
        radius: (M, S) capsule radii (px).
        centre: (M, 2) palm box centre (px).
        gen: (M, G, 2) projected palm box edge vectors (width, height, thickness), px, G = 3;
            G = 5 where the model cuts the palm's corners (:mod:`torchhand.model.palm`).
        finger: (S,) long, the finger index of every capsule.
    """

    a: Tensor
    b: Tensor
    radius: Tensor
    centre: Tensor
    gen: Tensor
    finger: Tensor

    @property
    def M(self) -> int:
        return self.a.shape[0]

    @property
    def S(self) -> int:
        return self.a.shape[1]

    def to_grid(self, scale: float = 1.0, origin: Tensor | None = None) -> Primitives:
        """The same primitives in grid pixels (see the module convention).

        Args:
            scale: grid pixels per image pixel.
            origin: (M, 2) image point of the grid's corner per hand, or None for 0.
        """
        shift = 0.5 * scale - 0.5
        a, b, c = self.a, self.b, self.centre
        if origin is not None:
            a, b, c = a - origin[:, None], b - origin[:, None], c - origin
        return Primitives(a * scale + shift, b * scale + shift, self.radius * scale,
                          c * scale + shift, self.gen * scale, self.finger)

    def with_radius_scale(self, scale: Tensor) -> Primitives:
        """The same primitives, the capsule radii times ``scale``: (M,) one factor per hand,
        or (M, S) one per capsule (a tapered finger)."""
        scale = scale.to(self.radius)
        return Primitives(self.a, self.b, self.radius * (scale[:, None] if scale.dim() == 1
                                                         else scale),
                          self.centre, self.gen, self.finger)

    def select(self, rows: slice) -> Primitives:
        """Hands ``rows`` (a slice over M)."""
        return Primitives(self.a[rows], self.b[rows], self.radius[rows], self.centre[rows],
                          self.gen[rows], self.finger)


def project_primitives(model: HandModel, x: Tensor) -> Primitives:
    """The image primitives of states ``x``: (M, n) -> :class:`Primitives` of M hands.

    Differentiable w.r.t. pose (t, q, theta) and shape (link lengths, rw, rh, rd).
    """
    check_shape(x, "M n", name="x", dims={"n": model.n},
                hint=f"states of the {model.name!r} model (n = {model.n}); flatten leading dims")
    check_float(x, name="x")
    L = model.layout
    t, q = x[:, L.t], x[:, L.q]
    lk = model.links
    p = model.kinematics.points(x)  # (M, P, 3) palm frame
    cam = model.camera
    st, en = lk.start.to(x.device), lk.end.to(x.device)
    img, g = cam.project_magnified(t, q, p)  # (M, P, 2), (M, P)
    a, b = img[:, st], img[:, en]  # (M, S, 2)
    s = cam.image_scale(q)[:, None]  # (M, 1)
    if cam.is_perspective:  # one radius per capsule: its ends' mean magnification
        s = s * 0.5 * (g[:, st] + g[:, en])
    radius = 0.5 * lk.thickness.to(x) * s  # (M, S)
    centre, gen = model.palm_zonotope(x)
    return Primitives(a, b, radius, centre, gen, lk.finger.to(x.device))
