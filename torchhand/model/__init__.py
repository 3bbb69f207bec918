"""Articulated hand models: model files, parameter layout, constraints, FK, camera and h."""

from .camera import Camera, quat_rotation_matrix
from .constraints import ConstraintSet, compile_constraints
from .hand import HandModel, LinkTable, load_model
from .kinematics import Kinematics
from .layout import ParameterLayout
from .mirror import MirrorAnalysis, MirrorParts
from .observation import HandObservation
from .spec import ModelSpec, load_spec

__all__ = ["HandModel", "load_model", "ParameterLayout", "ConstraintSet", "compile_constraints",
           "Kinematics", "Camera", "quat_rotation_matrix", "HandObservation", "ModelSpec",
           "load_spec", "MirrorParts", "MirrorAnalysis", "LinkTable"]
