# torchhand fit, keypoint input: the default settings written out for the five_finger model.
# Loading this file gives FitConfig(model="five_finger"); every other value is the default.
# A file may be partial (left-out fields keep their defaults); any field can also be set on the
# command line with a dotted override such as keypoints.hypotheses=4.
# Units: px, degrees, frames.

# built-in model name (two_finger, five_finger) or the path of a model file.
model: five_finger

# sequences fitted together in one batched filter call (>= 1); results do not depend on it,
# memory and speed do.
batch: 64

# floating dtype of the filter, "float32" or "float64".
dtype: float64

# torch threads per worker (0: leave torch's default).
threads: 0

# also write each frame's full covariance cov (T, n, n) into the result files.
save_cov: false
# the camera's focal length (px of the input): a pinhole camera, nearer parts of the hand
# looking larger (0: weak perspective, the paper's camera, for a hand far from the camera
# against its size).
focal_px: 0.0
# with focal_px: the pinhole's principal point [x, y] px; null: each mask sequence's image
# centre ((W - 1) / 2, (H - 1) / 2). Keypoint input needs it given.
principal_point: null
# keypoint input from an unknown camera: each sequence is fitted with each of these focal
# lengths (px; 0: weak perspective), e.g. [0, 500, 350, 250, 180], and keeps the fit whose
# keypoints lie nearest its own (RMS from frame 10 on); focal_px is then not used. Needs
# principal_point. Mask input refuses it: its silhouette energies do not tell the focal
# lengths apart.
focal_candidates_px: []
# which input of a sequence to fit: "auto" (keypoints where a file has them, else its masks),
# "keypoints" or "masks" (a file without it fails).
use: auto

# the filter for keypoint input (noise levels, thresholds, hypothesis capacity; 1: one EKF per
# sequence).
keypoints:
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
  iterations: 2
  # Cut the predicted density by the model's constraints (false: the plain EKF).
  truncate: true
  # Skip a constraint whose normalised distance c_k exceeds this (paper's skip rule).
  skip_above: 1.0
  # report each frame's estimate truncated by the constraints, as the next prediction will be
  # (the update can carry the mean past a bound); false: the paper's posterior.
  report_truncated: false
  # Lines whose predicted segment is shorter than this are not used (no direction).
  min_line_px: 20.0
  # Capacity H of the multi-hypothesis tracker: mirror-depth branches kept per sequence.
  hypotheses: 1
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
  init_translation_std: 5.0
  # initial std of each quaternion component.
  init_quat_std: 0.05
  # degrees, initial std of each joint angle.
  init_angle_std_deg: 30.0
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
