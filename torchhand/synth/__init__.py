"""Seeded synthetic sequences with ground truth."""

from .rotation import axis_angle_to_quat, quat_mul
from .ambiguity import AmbiguityScenario, ambiguity_sequences
from .sequences import Motion, SyntheticBatch, observe, synthesize, synthesize_motion
from .silhouettes import pick_occlusions, render_masks
from .tapered import TaperedHand, render_tapered_masks
from .ellipsoids import EllipsoidHand, render_ellipsoid_masks
from .organic import OrganicHand, render_organic_masks

__all__ = ["Motion", "SyntheticBatch", "synthesize", "synthesize_motion", "observe",
           "quat_mul", "axis_angle_to_quat", "AmbiguityScenario", "ambiguity_sequences",
           "render_masks", "pick_occlusions", "TaperedHand", "render_tapered_masks",
           "EllipsoidHand", "render_ellipsoid_masks", "OrganicHand", "render_organic_masks"]
