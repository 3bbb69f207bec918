"""Tracker settings: noise levels, truncation, initial uncertainty. Degrees and pixels."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the constrained EKF tracker.

    Observation noise (the filter's assumed std, ``V`` of eq. 4):
    """

    point_std: float = 1.0
    """px, std of an observed keypoint coordinate."""
    angle_std_deg: float = 1.0
    """degrees, std of a line's angle α."""
    rho_std: float = 1.0
    """px, std of a line's distance ρ."""
    translation_std: float = 2.0
    """px per frame, random-walk std of the wrist translation."""
    rotation_std_deg: float = 3.0
    """degrees per frame, random-walk std of the palm rotation (about each axis)."""
    scale_std: float = 0.002
    """per frame, random-walk std of the relative weak-perspective scale |q|²."""
    accel_std_deg: float = 2.0
    """degrees per frame², white angular acceleration (digest: the type-2 knowledge)."""
    velocity_keep: float = 1.0
    """the fraction of each joint velocity kept from one frame to the next (1: constant
    velocity). A joint that nothing observes for a while (a finger hidden among the others in
    a silhouette) otherwise goes on at its last velocity until a constraint stops it; kept at
    ρ < 1 per frame it comes to rest instead. The silhouette pipeline's default is 0.5
    (``PipelineConfig.tracker``): silhouette experiment, five_finger, two sets of 20 seeds per
    user, joint RMSE 12.24 / 9.90 -> 10.53 / 9.73° and 13.44 / 9.22 -> 12.80 / 8.37°,
    candidate recall +0.004 to +0.017, joints within ±2σ 0.01-0.03 lower; two_finger (25 per
    user) within its runs' noise: 4.42 / 5.81 -> 4.95 / 5.52°, recall 0.965 / 0.924 ->
    0.965 / 0.932, and on the tapered hand 5.59 / 6.79 -> 6.04 / 6.40°, 0.925 / 0.868 ->
    0.917 / 0.879. Keypoints observe every joint, and keep 1."""
    iterations: int = 2
    """Gauss-Newton iterations of the update (1 = the EKF; more = iterated EKF, which
    relinearises at the corrected mean and keeps the covariance honest when the prior is
    wide)."""
    truncate: bool = True
    """Cut the predicted density by the model's constraints (False: the plain EKF)."""
    skip_above: float = 1.0
    """Skip a constraint whose normalised distance c_k exceeds this (paper's skip rule)."""
    report_truncated: bool = False
    """Report each frame's estimate (mean, std, covariance) truncated by the constraints, as
    the next prediction will be, instead of the update's: the update may carry the mean past
    a bound where the data disagree with it, and a reported hand should be a possible one.
    The filter's own belief is the same either way (False: the paper's posterior)."""
    min_line_px: float = 20.0
    """Lines whose predicted segment is shorter than this are not used (no direction)."""
    hypotheses: int = 8
    """Capacity H of the multi-hypothesis tracker: mirror-depth branches kept per sequence."""
    ambiguity_below: float = 0.3
    """Eq. 28 threshold: a link whose image barely moves with its root joint,
    ``‖∂(image of its end)/∂θ‖ / |link| < ambiguity_below`` (the sine of its angle to the depth
    turning point, for an axis in the image plane), spawns its mirror branch."""
    reject_below: float = 3.0
    """A hypothesis is dropped when, after its update, some constraint's normalised distance
    ``c_k`` is below ``-reject_below`` (a violation of more than that many σ)."""
    merge_distance: float = 1.0
    """Hypotheses closer than this Mahalanobis distance are merged (the lighter is absorbed)."""
    swap_within_px: float = 0.0
    """Also branch on finger identity: two neighbouring fingers whose ends are closer than
    this in the image (px) exchange their distal joints in a new hypothesis (0: off; a
    silhouette cannot tell overlapping fingers apart, only their motion can)."""
    prune_weight: float = 1e-4
    """A hypothesis whose weight falls below this fraction of the best one's is dropped."""
    init_translation_std: float = 3.0
    """px, initial std of the wrist."""
    init_quat_std: float = 0.01
    """initial std of each quaternion component."""
    init_angle_std_deg: float = 10.0
    """degrees, initial std of each joint angle."""
    init_velocity_std_deg: float = 3.0
    """degrees per frame, initial std of each joint velocity."""
    init_length_std: float = 3.0
    """px, initial std of each link length (the rough shape's uncertainty)."""
    init_palm_std: float = 3.0
    """px, initial std of each palm dimension."""
    init_corner_std: float = 0.1
    """initial std of the palm's corner cut ``rc`` (a fraction of its width and height),
    where the model file estimates it."""
    init_size_std: float = 0.08
    """relative std of a common size factor shared by all lengths and palm dimensions
    (people differ first in overall size: a large hand has long fingers *and* a wide palm).
    It adds ``(σ_size r̄)(σ_size r̄)ᵀ`` to the initial shape covariance."""
    shape_drift_std: float = 0.0
    """px per frame, a random walk on every link length and palm dimension. The shape does
    not change, but errors of the observation model that repeat from frame to frame (the
    model's primitives are not the hand's outline) are counted again in every frame as if
    new, and the shape's variance shrinks without bound on long input; a small drift keeps
    it from falling below what those errors allow (0: the paper's constant shape)."""

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("float", float) and not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"TrackerConfig.{f.name}: expected a number >= 0, got {v!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"TrackerConfig.iterations: expected an int >= 1, got "
                             f"{self.iterations!r}")
        if not (isinstance(self.hypotheses, int) and self.hypotheses >= 1):
            raise ValueError(f"TrackerConfig.hypotheses: expected an int >= 1, got "
                             f"{self.hypotheses!r}")
        if not self.velocity_keep <= 1:
            raise ValueError(f"TrackerConfig.velocity_keep: expected a number in [0, 1], got "
                             f"{self.velocity_keep!r}")
        if not self.skip_above > 0:
            raise ValueError(f"TrackerConfig.skip_above: expected > 0, got {self.skip_above!r}")

    @property
    def angle_std(self) -> float:
        return math.radians(self.angle_std_deg)
