"""``HandModel``: one object tying a model file to its layout, constraints, kinematics and h."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import torch
from torch import Tensor

from .camera import Camera
from .constraints import ConstraintSet, compile_constraints
from .kinematics import Kinematics
from .layout import ParameterLayout
from .observation import HandObservation
from .palm import PalmSolid
from .spec import ModelSpec, load_spec

__all__ = ["HandModel", "LinkTable", "load_model"]


@dataclass(frozen=True)
class LinkTable:
    """Every finger link of a model, in model-file order: the one table renderers, outline
    samples and the mirror test read.

    Attributes:
        start, end: (S,) indices into ``kinematics.points`` of the link's two ends (the wrist
            is point 0, then per finger its base and the end of each link).
        thickness: (S,) float64, the link's diameter in px.
        finger: (S,) the finger index; joint: (S,) the state index of the joint carrying it.
        is_last: (S,) bool, the finger's distal link.
        names: the links' names, e.g. ``("r11", ...)``.
    """

    start: Tensor
    end: Tensor
    thickness: Tensor
    finger: Tensor
    joint: Tensor
    is_last: Tensor
    names: tuple[str, ...]

    @property
    def S(self) -> int:
        return len(self.names)


# the box's 8 corners as ± its 3 edges (rows (σ_w, σ_h, σ_d), σ = ±1)
_CORNER_SIGNS = torch.tensor([[i >> k & 1 for k in range(3)] for i in range(8)],
                             dtype=torch.float64) * 2 - 1


class HandModel:
    """An articulated hand: parameter layout, constraint rows, FK and the observation model.

    Attributes:
        spec: the parsed model file.
        layout: the named state layout (``layout.names``, ``layout.index("r13")``).
        constraints: rows ``lower <= A x <= upper`` in state units.
        kinematics: batched FK through pytorch-kinematics.
        observation: ``h`` with its analytic Jacobian, for ``camera``.
    """

    def __init__(self, spec: ModelSpec, camera: Camera | None = None, min_line_px: float = 4.0):
        self.spec = spec
        joints = [j for f in spec.fingers for j in f.joints]
        self.joint_names = tuple(j.name for j in joints)
        self.link_names = tuple(j.link.name for j in joints if j.link is not None)
        self.layout = ParameterLayout.build(list(self.joint_names), list(self.link_names),
                                            corner=spec.palm.corner_range is not None)
        rules = [(f"{j.name} limits", f"{j.name} in [{j.limits[0]}, {j.limits[1]}]")
                 for j in joints]
        rules += [(f"{j.link.name} range", f"{j.link.name} in [{j.link.range[0]}, {j.link.range[1]}]")
                  for j in joints if j.link is not None and j.link.range is not None]
        rules += [(f"{k} range", f"{k} in [{lo}, {hi}]") for k, (lo, hi) in spec.palm.ranges.items()]
        if spec.palm.corner_range is not None:
            lo, hi = spec.palm.corner_range
            rules.append(("rc range", f"rc in [{lo}, {hi}]"))
        rules += [(c, c) for c in spec.constraints]
        self.constraints: ConstraintSet = compile_constraints(self.layout, rules)
        self.kinematics = Kinematics(spec, self.layout)
        self.camera = camera or Camera()
        self.observation = HandObservation(self.kinematics, self.layout, self.camera, min_line_px)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def n(self) -> int:
        return self.layout.n

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return self.kinematics.keypoint_names

    def with_camera(self, camera: Camera) -> "HandModel":
        return HandModel(self.spec, camera, self.observation.min_line_px)

    def with_palm_corner(self, corner: float, estimate: tuple[float, float] | None = None
                         ) -> "HandModel":
        """The same hand with its palm's corners cut by ``corner`` (the model file's
        ``palm.corner``, a fraction in [0, 0.5); :mod:`torchhand.model.palm`), or with
        ``estimate`` (lo, hi), the cut a state ``rc`` in that range starting from ``corner``."""
        named = [("corner", corner)]
        if estimate is not None:
            named += [("estimate[0]", estimate[0]), ("estimate[1]", estimate[1])]
        for name, v in named:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 0.5:
                raise ValueError(f"{name}: expected a fraction of the palm's width and height "
                                 f"in [0, 0.5), got {v!r}")
        if estimate is not None and not estimate[0] <= corner <= estimate[1]:
            raise ValueError(f"corner: expected a value in estimate = {tuple(estimate)}, got "
                             f"{corner!r}")
        palm = dataclasses.replace(self.spec.palm, corner=float(corner),
                                   corner_range=None if estimate is None else
                                   (float(estimate[0]), float(estimate[1])))
        return HandModel(dataclasses.replace(self.spec, palm=palm), self.camera,
                         self.observation.min_line_px)

    @cached_property
    def palm_solid(self) -> PalmSolid:
        """The palm's prism (:class:`~torchhand.model.palm.PalmSolid`): the box, or the box
        with its corners cut by the model file's ``palm.corner``."""
        return PalmSolid(self.spec.palm.corner, self.estimates_corner)

    @property
    def estimates_corner(self) -> bool:
        """Whether the palm's corner cut is a state (``rc``), not a fixed number."""
        return self.spec.palm.corner_range is not None

    def palm_corner(self, x: Tensor) -> Tensor | None:
        """(B,) the corner cut of states x (B, n) where it is the state ``rc``, else None (the
        fixed :attr:`palm_solid` ``.corner``)."""
        return x[:, self.layout.corner.start] if self.estimates_corner else None

    @cached_property
    def links(self) -> LinkTable:
        """The finger links (:class:`LinkTable`)."""
        start, end, thick, finger, joint, last, names = [], [], [], [], [], [], []
        k = 1  # point 0 is the wrist
        for fi, f in enumerate(self.spec.fingers):
            carried = [jt for jt in f.joints if jt.link is not None]
            for li, jt in enumerate(carried):
                start.append(k)
                end.append(k + 1)
                thick.append(jt.link.thickness)
                finger.append(fi)
                joint.append(self.layout.index(jt.name))
                last.append(li == len(carried) - 1)
                names.append(jt.link.name)
                k += 1
            k += 1  # the next finger's base
        t = torch.tensor
        return LinkTable(t(start), t(end), t(thick, dtype=torch.float64), t(finger), t(joint),
                         t(last, dtype=torch.bool), tuple(names))

    @cached_property
    def taper_profile(self) -> Tensor:
        """(S,) float64: ``0.5 -`` each link's middle as a fraction of its finger's length
        (the model file's lengths), from the base. A finger tapered by ``τ`` has link radii
        ``1 + τ · taper_profile`` times the file's (:meth:`finger_taper`)."""
        lengths = torch.tensor([j.link.length for f in self.spec.fingers for j in f.joints
                                if j.link], dtype=torch.float64)
        finger = self.links.finger
        total = torch.zeros(int(finger.max()) + 1, dtype=torch.float64).index_add_(
            0, finger, lengths)
        ends = lengths.cumsum(0)
        before = ends - lengths - (ends - lengths)[torch.searchsorted(finger, finger)]
        return 0.5 - (before + 0.5 * lengths) / total[finger]

    def finger_taper(self, taper: Tensor) -> Tensor:
        """Link radius factors (B, S) of fingers that narrow by ``taper`` (B,) from base to
        tip, relative to their mean (0: the model file's radii; 0.4: the base 20 % wider and
        the tip 20 % narrower, linear along the finger)."""
        return 1 + taper[:, None] * self.taper_profile.to(taper)

    def palm_zonotope(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """The palm box ``[-rw/2, rw/2] × [0, rh] × [-rd/2, rd/2]`` in the image, as the 2-D
        zonotope ``c + Σ λ_i g_i`` (λ_i ∈ [-½, ½]): ``(centre (B, 2), gen (B, G, 2))`` for
        states x (B, n), the generators being the width, height and thickness edges (G = 3),
        or with the corners cut (:attr:`palm_solid`) those edges mixed into G = 5.
        Differentiable. Exact for the affine cameras; under perspective, the zonotope nearest
        (least squares) the box's 8 corners' images."""
        centre, gen = self._box_zonotope(x)
        solid, k = self.palm_solid, self.palm_corner(x)
        if k is not None:  # (a + k b) g
            a, b = (v.to(gen) for v in solid.mix_terms)
            return centre, a @ gen + k[:, None, None] * (b @ gen)
        if solid.is_box:
            return centre, gen
        return centre, solid.mix.to(gen) @ gen

    def _box_zonotope(self, x: Tensor) -> tuple[Tensor, Tensor]:
        L = self.layout
        rw, rh, rd = x[:, L.palm].unbind(-1)
        z = torch.zeros_like(rw)
        box = torch.stack([torch.stack([z, 0.5 * rh, z], -1), torch.stack([rw, z, z], -1),
                           torch.stack([z, rh, z], -1), torch.stack([z, z, rd], -1)], 1)
        cam, t, q = self.camera, x[:, L.t], x[:, L.q]
        if cam.is_perspective:  # the least-squares affine fit to the 8 corners' images
            sign = _CORNER_SIGNS.to(box)
            u = cam.project(t, q, box[:, :1] + 0.5 * sign @ box[:, 1:])  # (B, 8, 2)
            return u.mean(1), 0.25 * sign.mT @ u
        bc = cam.to_camera(q, box)[..., :2]  # to_camera is linear in p
        return bc[:, 0] + t, bc[:, 1:]

    def joint_limits(self) -> tuple[Tensor, Tensor]:
        """(J,), (J,) joint limits in radians."""
        lim = torch.tensor([j.limits for f in self.spec.fingers for j in f.joints],
                           dtype=torch.float64) * (math.pi / 180)
        return lim[:, 0], lim[:, 1]

    def full_shape(self, shape: Tensor) -> Tensor:
        """Shape vectors (..., S + 3) or (..., S + 4) as this model's (``layout.shape``): where
        the model estimates the palm's corner cut and ``shape`` leaves it out, the box's 0 is
        appended (the paper's users, say, have box palms)."""
        want = self.layout.shape.stop - self.layout.shape.start
        if self.estimates_corner and shape.shape[-1] == want - 1:
            return torch.cat([shape, shape.new_zeros(shape.shape[:-1] + (1,))], -1)
        return shape

    def rough_shape(self) -> Tensor:
        """(S + 3,) the model file's default link lengths and palm size, float64; (S + 4,)
        with the corner cut's initial value where the model estimates it (``rc``)."""
        lengths = [j.link.length for f in self.spec.fingers for j in f.joints if j.link]
        p = self.spec.palm
        rc = [p.corner] if p.corner_range is not None else []
        return torch.tensor(lengths + [p.width, p.height, p.thickness] + rc,
                            dtype=torch.float64)

    def keypoints_3d(self, x: Tensor) -> Tensor:
        """(B, n) -> (B, Kp, 3) palm-frame positions of the wrist, joints and tips."""
        return self.kinematics.points(x)[:, self.kinematics.keypoint_slice]

    def keypoints_2d(self, x: Tensor) -> Tensor:
        """(B, n) -> (B, Kp, 2) image positions of the keypoints."""
        return self.observation.image_points(x)[:, self.kinematics.keypoint_slice]

    def __repr__(self) -> str:
        return (f"HandModel({self.name!r}, n={self.n}, joints={len(self.joint_names)}, "
                f"links={len(self.link_names)}, constraints={self.constraints.K}, "
                f"m={self.observation.m})")


def load_model(name_or_path: str | Path, camera: Camera | None = None) -> HandModel:
    """A built-in model (``"two_finger"``, ``"five_finger"``) or a model file path."""
    return HandModel(load_spec(name_or_path), camera)
