# The paper's synthetic experiment (torchhand.experiments.paper.PaperExperiment), written out with
# its defaults: loading this file gives PaperExperiment(). Units: px, degrees, frames.

# sequences per user.
seeds: 200

# frames per sequence (the paper: 55).
frames: 55

# true noise variance / the filter's assumed variance (the paper: 1/2).
noise_ratio: 0.5

# base seed; user u's data use seed + 1000 u.
seed: 0

# model name or path (the paper: two_finger).
model: two_finger

# the filter's settings (truncate is set per run: truncated, then plain EKF).
tracker:
  # px, std of an observed keypoint coordinate.
  point_std: 1.0
  # degrees, std of a line's angle α.
  angle_std_deg: 1.0
  # px, std of a line's distance ρ.
  rho_std: 1.0
  # px per frame, random-walk std of the wrist translation.
  translation_std: 2.0
  # degrees per frame, random-walk std of the palm rotation (about each axis).
  rotation_std_deg: 3.0
  # per frame, random-walk std of the relative weak-perspective scale |q|².
  scale_std: 0.002
  # degrees per frame², white angular acceleration (digest: the type-2 knowledge).
  accel_std_deg: 2.0
  # the fraction of each joint velocity kept from one frame to the next (1: constant
  # velocity).
  velocity_keep: 1.0
  # Gauss-Newton iterations of the update (1 = the EKF; more = iterated EKF, which relinearises
  # at the corrected mean and keeps the covariance honest when the prior is wide).
  iterations: 3
  # Cut the predicted density by the model's constraints (false: the plain EKF).
  truncate: true
  # Skip a constraint whose normalised distance c_k exceeds this (paper's skip rule).
  skip_above: 1.0
  # report each frame's estimate truncated by the constraints, as the next prediction will be
  # (the update can carry the mean past a bound); false: the paper's posterior.
  report_truncated: false
  # Lines whose predicted segment is shorter than this are not used (no direction).
  min_line_px: 25.0
  # Capacity H of the multi-hypothesis tracker: mirror-depth branches kept per sequence.
  hypotheses: 8
  # Eq. 28 threshold: a link whose image barely moves with its root joint, ‖∂(image of its
  # end)/∂θ‖ / |link| < ambiguity_below (the sine of its angle to the depth turning point, for
  # an axis in the image plane), spawns its mirror branch.
  ambiguity_below: 0.3
  # A hypothesis is dropped when, after its update, some constraint's normalised distance c_k is
  # below -reject_below (a violation of more than that many σ).
  reject_below: 3.0
  # Hypotheses closer than this Mahalanobis distance are merged (the lighter is absorbed).
  merge_distance: 1.0
  # Also branch on finger identity: two neighbouring fingers whose ends are closer than this in
  # the image (px) exchange their distal joints in a new hypothesis (0: off; a silhouette cannot
  # tell overlapping fingers apart, only their motion can).
  swap_within_px: 0.0
  # A hypothesis whose weight falls below this fraction of the best one's is dropped.
  prune_weight: 0.0001
  # px, initial std of the wrist.
  init_translation_std: 3.0
  # initial std of each quaternion component.
  init_quat_std: 0.01
  # degrees, initial std of each joint angle.
  init_angle_std_deg: 10.0
  # degrees per frame, initial std of each joint velocity.
  init_velocity_std_deg: 3.0
  # px, initial std of each link length (the rough shape's uncertainty).
  init_length_std: 3.0
  # px, initial std of each palm dimension.
  init_palm_std: 3.0
  # initial std of the palm's corner cut rc (a fraction of its width and height), where
  # the model file estimates it.
  init_corner_std: 0.1
  # relative std of a common size factor shared by all lengths and palm dimensions (people
  # differ first in overall size: a large hand has long fingers *and* a wide palm). It adds
  # (σ_size r̄)(σ_size r̄)ᵀ to the initial shape covariance.
  init_size_std: 0.08
  # px per frame, a random walk on every link length and palm dimension, for model error that
  # repeats from frame to frame (0: the paper's constant shape).
  shape_drift_std: 0.0

# the synthetic motion.
motion:
  # (lo, hi) number of full joint sweeps over the sequence, drawn per joint.
  cycles: [1.1, 2.0]
  # fraction of each joint range the sweep covers (1 = limit to limit).
  range_fraction: 1.0
  # amplitudes of the palm's wobble about its x, y, z axes.
  rotation_deg: [20.0, 25.0, 15.0]
  # (lo, hi) cycles of the wobble over the sequence.
  rotation_cycles: [0.3, 0.8]
  # base orientation (w, x, y, z), unit.
  base_quat: [0.0, 1.0, 0.0, 0.0]
  # weak-perspective scale |q|².
  scale: 1.0
  # wrist position (px) at the start; wrist_drift_px the drift amplitude.
  wrist: [160.0, 220.0]
  wrist_drift_px: 10.0
  # std (frames) of the Gaussian that smooths the projected angles.
  smoothing_frames: 2.0
  # radians of phase spread between joints tied by a relation.
  coupled_phase_jitter: 0.3

# "float64" or "float32".
dtype: float64
