"""``HandModel``: one object tying a model file to its layout, constraints, kinematics and h."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import Tensor

from .camera import Camera
from .constraints import ConstraintSet, compile_constraints
from .kinematics import Kinematics
from .layout import ParameterLayout
from .observation import HandObservation
from .spec import ModelSpec, load_spec

__all__ = ["HandModel", "load_model"]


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
        self.layout = ParameterLayout.build(list(self.joint_names), list(self.link_names))
        rules = [(f"{j.name} limits", f"{j.name} in [{j.limits[0]}, {j.limits[1]}]")
                 for j in joints]
        rules += [(f"{j.link.name} range", f"{j.link.name} in [{j.link.range[0]}, {j.link.range[1]}]")
                  for j in joints if j.link is not None and j.link.range is not None]
        rules += [(f"{k} range", f"{k} in [{lo}, {hi}]") for k, (lo, hi) in spec.palm.ranges.items()]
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

    def joint_limits(self) -> tuple[Tensor, Tensor]:
        """(J,), (J,) joint limits in radians."""
        lim = torch.tensor([j.limits for f in self.spec.fingers for j in f.joints],
                           dtype=torch.float64) * (math.pi / 180)
        return lim[:, 0], lim[:, 1]

    def rough_shape(self) -> Tensor:
        """(S + 3,) the model file's default link lengths and palm size, float64."""
        lengths = [j.link.length for f in self.spec.fingers for j in f.joints if j.link]
        p = self.spec.palm
        return torch.tensor(lengths + [p.width, p.height, p.thickness], dtype=torch.float64)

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
