"""Seeded synthetic sequences with ground truth."""

from .rotation import axis_angle_to_quat, quat_mul
from .sequences import Motion, SyntheticBatch, observe, synthesize, synthesize_motion

__all__ = ["Motion", "SyntheticBatch", "synthesize", "synthesize_motion", "observe",
           "quat_mul", "axis_angle_to_quat"]
