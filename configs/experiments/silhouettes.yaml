# Tracking from rendered silhouettes (torchhand.experiments.silhouettes.SilhouetteExperiment),
# written out with its defaults: loading this file gives SilhouetteExperiment().
# Units: px, degrees, frames.

# sequences per model and user.
seeds: 100

# frames per sequence.
frames: 55

# models tracked, one after the other (built-in names or model files).
models: [two_finger, five_finger]

# px, height of the rendered masks.
height: 240

# px, width of the rendered masks.
width: 320

# degrees the palm is turned about the finger direction (three-quarter view).
yaw_deg: 45.0

# weak-perspective scale |q|² of the synthetic hand.
scale: 0.8

# the image and the hand scaled together by this: masks height*R x width*R, the hand's image
# scale, wrist and drift x R (hands of other sizes in pixels).
image_scale: 1.0

# frames per sequence in which one finger is hidden.
hidden_frames: 3

# each flexion joint sweeps from straight over this fraction of its range (0-30° of 0-90°): the
# fingers stay visible, except in the hidden_frames where one is hidden. 1 sweeps limit to
# limit, which curls the fingers onto the palm half the time.
flexion_fraction: 0.3333333333333333

# base seed of motion, occlusions and rendering.
seed: 0

# the silhouette pipeline's settings.
pipeline:
  # the pipeline's own filter settings (defaults differ from the keypoint filter's: wider
  # initial pose, 4 hypotheses).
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
    accel_std_deg: 2.5
    # the fraction of each joint velocity kept from one frame to the next (1: constant
    # velocity).
    velocity_keep: 0.5
    # Gauss-Newton iterations of the update (1 = the EKF; more = iterated EKF, which
    # relinearises at the corrected mean and keeps the covariance honest when the prior is
    # wide).
    iterations: 2
    # Cut the predicted density by the model's constraints (false: the plain EKF).
    truncate: true
    # Skip a constraint whose normalised distance c_k exceeds this (paper's skip rule).
    skip_above: 1.0
    # report each frame's estimate truncated by the constraints, as the next prediction will be
    # (the update can carry the mean past a bound); false: the paper's posterior.
    report_truncated: true
    # Lines whose predicted segment is shorter than this are not used (no direction).
    min_line_px: 10.0
    # Capacity H of the multi-hypothesis tracker: mirror-depth branches kept per sequence.
    hypotheses: 4
    # Eq. 28 threshold: a link whose image barely moves with its root joint, ‖∂(image of its
    # end)/∂θ‖ / |link| < ambiguity_below (the sine of its angle to the depth turning point, for
    # an axis in the image plane), spawns its mirror branch.
    ambiguity_below: 0.3
    # A hypothesis is dropped when, after its update, some constraint's normalised distance c_k
    # is below -reject_below (a violation of more than that many σ).
    reject_below: 4.0
    # Hypotheses closer than this Mahalanobis distance are merged (the lighter is absorbed).
    merge_distance: 1.0
    # Also branch on finger identity: two neighbouring fingers whose ends are closer than this
    # in the image (px) exchange their distal joints in a new hypothesis (0: off; a silhouette
    # cannot tell overlapping fingers apart, only their motion can).
    swap_within_px: 0.0
    # A hypothesis whose weight falls below this fraction of the best one's is dropped.
    prune_weight: 0.0001
    # px, initial std of the wrist.
    init_translation_std: 4.0
    # initial std of each quaternion component.
    init_quat_std: 0.05
    # degrees, initial std of each joint angle.
    init_angle_std_deg: 12.0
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
  # coarse search: candidates per frame, kept hypotheses, the energy.
  coarse:
    # candidates per sequence and tracked frame, in prior order.
    candidates: 64
    # candidates per sequence for the first frame (no prediction yet).
    init_candidates: 4096
    # candidates the search keeps per sequence: the refinement's starts (the tracker keeps
    # kept_candidates of the refined and their starts).
    keep: 16
    # the prior-ordered search evaluates its candidates in this many chunks.
    stages: 3
    # a sequence stops searching once its best energy is below this.
    good_energy: 0.12
    # coarse raster pixels per image pixel (240×320 -> 60×80).
    grid_scale: 0.25
    # of the soft mask, per grid pixel.
    sharpness: 5.0
    # grid pixels where the distance terms of the energy saturate.
    truncation: 3.0
    # energy -> log-likelihood: -E / temperature.
    temperature: 0.02
    # the prediction's std is widened by this for the search.
    spread: 1.5
    # px, the search's std of the wrist position is at least this.
    min_translation_std: 3.0
    # degrees, the search's std of each joint angle is at least this.
    min_angle_std_deg: 10.0
    # the search's std of each quaternion component is at least this.
    min_quat_std: 0.02
    # the first frame's gradient steps on the kept candidates (0: none; tracked frames have
    # track_refine_steps). Once per sequence: 32 instead of 6 took the first frame's candidate
    # recall 0.15 -> 0.41, and 96 instead of 32 took it 0.44 -> 0.66 (40 seeds per user).
    refine_steps: 96
    # refinement step sizes: px of wrist position, degrees of joint angle, quaternion units
    # (refine_lr_deg, refine_lr_quat).
    refine_lr_px: 1.0
    refine_lr_deg: 2.0
    refine_lr_quat: 0.01
    # each refined candidate ends at the best iterate it visited, not the last (Adam's constant
    # steps jitter about a minimum by up to a step; 32 seeds of r13 = 40: recall 0.955 -> 0.961,
    # r13 error 1.58 -> 0.90 px, in no more wall time).
    refine_best_iterate: true
    # degrees: kept candidates differ by at least this on some joint angle (0: no such rule);
    # a near copy of a better one gives its place to the next best. The silhouette energy is
    # flat along some joints, so fits spread along that valley say more than copies of one.
    distinct_deg: 5.0
    # rank candidates with the fused torch.compile kernel (~2.3x the eager rate at 64x64;
    # compiling costs seconds once per process and needs a C++ compiler; it falls back to
    # eager, with a warning, where compiling fails).
    compiled: false
  # noise and gates of the observations taken from silhouette features.
  observation:
    # px, std of a fingertip seen in the silhouette.
    tip_std: 2.5
    # the silhouette's end is only roughly the model's wrist (the palm box has thickness).
    wrist_std: 15.0
    # degrees, std of a finger segment's angle α (at least).
    axis_angle_std_deg: 3.0
    # px: a fitted segment's sideways error; its angle std is at least this over half its
    # length, and its ρ std adds this angle std times the segment's distance from the origin (ρ
    # is measured there, so an angle error moves it by that lever).
    axis_lateral_std: 1.5
    # px, std of a finger segment's distance ρ (at least).
    axis_rho_std: 2.0
    # degrees and px: std of a palm side's α and ρ (palm_rho_std).
    palm_angle_std_deg: 4.0
    palm_rho_std: 6.0
    # the silhouette's palm sides are the box's outline, which the model's mid-plane palm edges
    # match only in a frontal view: off by default.
    use_palm_lines: false
    # a finger matches a protrusion only when their tips are this close (at scale 1).
    match_gate_px: 30.0
    # centreline samples a segment needs for its axis to be observed.
    min_segment_points: 3
    # centreline samples this close to a joint are left out of both segments.
    joint_margin_px: 3.0
    # the tip is observed only if no other point of the finger lies this much farther out.
    curl_margin_px: 4.0
    # px added to a protrusion's measured width for its ratio to the model finger's (the width
    # is measured between the boundary pixels' centres, each about half a pixel inside).
    width_offset_px: 1.0
  # silhouette feature extraction (lengths in px).
  features:
    # P, the slots per image (the most confident fingers are kept).
    max_protrusions: 8
    # L, samples of each finger's centreline (evenly spaced, base → tip).
    centreline_points: 24
    # std of the Gaussian that smooths the mask's edges before thresholding at 0.5 (removes ±1
    # px raggedness; shrinks a convex tip of radius R by ~σ²/2R); the outline is located to sub-
    # pixel precision on that smoothed mask.
    smooth_sigma: 1.0
    # a silhouette smaller than this (after cleanup) is "nothing seen".
    min_area: 200
    # the palm is the mask opened by a disk of this times the palm's inscribed radius; anything
    # thinner than twice that disk's radius is a protrusion.
    palm_open_ratio: 0.6
    # protrusions below this confidence are dropped.
    min_confidence: 0.3
    # a second tip in one protrusion must rise this times the palm radius above the valley
    # between them (splits fingers that touch near their bases).
    peak_prominence: 0.15
    # floating dtype of the result.
    dtype: float32
    # worker processes that extract the features, ahead of their use (1: none, all in the
    # calling process; 0: one per CPU, at most 8). More than one needs the calling script's
    # `if __name__ == "__main__":` guard (spawned workers import it). Results do not depend on
    # it.
    workers: 1
  # first frame: joint draws per finger and start in the coordinate search.
  init_block_draws: 48
  # first frame: best global candidates the coordinate search refines.
  init_starts: 4
  # first frame: palm poses drawn around its best candidate, each with its fingers re-fitted
  # to the protrusions, join its refinement's pool, as track_palm_turns does on the tracked
  # frames (0: none). Once per sequence; 32: recall 1-3 points higher (with the checked
  # outline update, contour_backtracks).
  init_palm_turns: 32
  # first frame: rounds of the coordinate search (palm pose, then each finger).
  init_rounds: 2
  # first frame: px, std of the palm-pose block's wrist draws.
  init_shift_std_px: 4.0
  # first frame: std of the palm-pose block's quaternion draws, relative to |q| (~9° of turn).
  init_quat_rel_std: 0.08
  # tracked frames: joint draws per finger, half around the best candidate and half anywhere
  # inside the limits (0: none).
  track_block_draws: 32
  # joint configurations per finger in the table that protrusion-guided proposals are picked
  # from (0: none): every model finger is tried on every seen protrusion in the coordinate
  # search.
  proposal_configs: 1024
  # configurations proposed per (finger, protrusion).
  proposals_per_protrusion: 2
  # px: the silhouette boundary as an observation (model outline samples against the mask's
  # signed distance); 0 switches it off.
  contour_std: 1.5
  # the outline samples' variance the covariance assumes, as a multiple of contour_std's (>= 1):
  # neighbouring samples' errors are correlated, so the data hold less than the gain's
  # independent samples claim; the mean is pulled as before.
  contour_cov_factor: 1.0
  # px: std of an error of each outline sample that repeats in every frame (the model's parts
  # are not the hand's outline), for the reported uncertainty alone: the reported covariance
  # adds the part of the estimate's error it causes through the filter's own gains, so the
  # shape's sigma stops shrinking as if such errors averaged out (0: the filter's own). The
  # estimate is the same either way.
  persistent_outline_px: 1.5
  # px: persistent_outline_px for the palm's outline samples: a palm is not a box (it narrows
  # toward the wrist, its corners and edges are rounded), so a box fitted to it is off the
  # same way every frame, more than a capsule fitted to a finger. Reported sigma alone.
  persistent_palm_px: 3.0
  # the std of how far the hand's finger thickness may be from the model file's (as a
  # multiple of it), for the reported sigma alone: the known thickness is what fixes the
  # hand's absolute size under weak perspective, so a wrong one scales the whole shape. The
  # reported covariance follows that error through the outline update's gains (0: the file's
  # thickness taken as exact). The estimate is the same either way.
  finger_thickness_std: 0.1
  # the std of how far each fingertip reaches past its last joint, in tip radii (the
  # capsule's half sphere: 1), for the reported sigma alone: a silhouette shows where the
  # fingertip ends, not where its bone does, so a pointed fingertip has its distal links
  # fitted short. The reported covariance follows that error through the outline update's
  # gains (0: the capsule's tip taken as exact). The estimate is the same either way.
  tip_overhang_std: 0.5
  # the reported covariance covers the kept coarse candidates' spread about the estimate
  # as well as the filter's own (each candidate weighted by exp(-energy / coarse
  # temperature); t, q and joint angles): where a silhouette fits several poses about
  # equally well. The estimate is the same either way.
  candidate_spread: true
  # px: outline samples farther than this from the boundary are not used (a part the mask does
  # not show: occluded, or another model's hand).
  contour_saturation: 15.0
  # Gauss-Newton iterations of the contour update (>= 1).
  contour_iterations: 2
  # halvings of a contour update step that raises its robust cost before the step is refused;
  # the most probable hypothesis is iterated from its prediction and from the coarse match,
  # and keeps the end with the lower cost (0: every step taken, from the coarse match alone).
  contour_backtracks: 3
  # tracked frames: the best coarse candidate becomes a new hypothesis when it is far from every
  # hypothesis and its silhouette energy is lower than all of theirs by this (0: off; 0.02
  # rescued some sequences from the true start and lost others, on balance no gain).
  inject_below_energy: 0.0
  # Mahalanobis distance (pose) beyond which a coarse candidate counts as far.
  inject_distance: 4.0
  # tracked frames: where the best coarse energy stays above this (the tracked pose no longer
  # explains the silhouette: the track is lost), the first frame's global search runs again
  # for that sequence, with its current shape (0: never).
  redetect_energy: 0.24
  # a sequence is searched again at most once in this many frames (bounds the cost where a
  # view keeps every match poor).
  redetect_every: 4
  # global candidates per lost sequence (the first frame has coarse.init_candidates); the
  # search after them is a quick one: half the starts, one round, no gradient refinement.
  redetect_candidates: 512
  # the global search's best replaces the coarse match, and joins the hypotheses, when its
  # energy is lower than the tracked one's by this.
  redetect_margin: 0.03
  # tracked frames: Adam steps of the coarse energy on the kept candidates after the search
  # (0: none): random draws seldom land within a few degrees on every joint at once. 16
  # steps: candidate recall 0.46 -> 0.73 at 1.9x the time (coarse.compiled: ~1.5x cheaper);
  # 24 instead of 16, with 32 kept: 0.953 -> 0.970 at 1.15x the time (16 seeds per user).
  track_refine_steps: 24
  # successive halvings of those steps: at each third the worse half (by the lowest energy
  # reached) of the candidates still stepping stop at their best iterate (0: none). 0.58 of
  # the steps; recall 0.965 / 0.961 -> 0.958 / 0.963 (100 seeds per user).
  track_refine_halvings: 2
  # the refinement descends the posterior the search scores its draws by (the energy's
  # log-likelihood plus the search prior around the prediction) instead of the energy alone:
  # a better shape (r13 error 2.27 / 1.48 -> 1.51 / 1.51 px) but a track found wrong at the
  # first frame stays wrong (joint RMSE 6.4 -> 8.4 deg), so off.
  track_refine_prior: false
  # tracked frames: the previous frame's kept candidates, moved as the most probable
  # hypothesis' prediction moved, join the search's draws (random draws seldom land as near).
  track_carry: true
  # tracked frames: palm poses drawn around the best coarse candidate, each with its fingers
  # re-fitted to the protrusions, refined with the kept candidates; the best distinct stay
  # (0: none). A palm turned a little is made up for by bent joints, a minimum the gradient
  # does not leave. 32 instead of 16: recall ~0.5 point higher on the model's primitives,
  # ~2 points on a tapered hand, at 1.4-1.5x the time (16 where speed matters more).
  track_palm_turns: 32
  # std of the turns' palm draws: px, and relative to |q| (0.08: ~9 degrees of turn).
  track_turn_shift_px: 2.0
  track_turn_quat_rel: 0.08
  # candidates per sequence and frame kept after the refinement (the best distinct of the
  # refined and their starts): the frame's coarse hypotheses, carried into the next frame's
  # search. The search itself keeps coarse.keep; the first frame refines as many as this.
  kept_candidates: 32
  # where the features see a forearm, clear it beyond the wrist before the coarse match and
  # the outline update (the model ends at the wrist).
  cut_forearm: true
  # tracked frames: each live hypothesis' prediction takes one of the last kept candidates'
  # places where neither a kept one nor a more probable hypothesis' prediction is within
  # coarse.distinct_deg of it (a silhouette that shows a part poorly, e.g. a finger hidden
  # behind the palm, is fitted better by poses that hide it; where the mirror-depth branches
  # disagree, the truth is often a less probable one).
  track_keep_predictions: true
  # with track_keep_predictions: the most probable hypothesis' prediction in the other
  # labelling of the same silhouette (fingers and their shape swapped, the pose reflected in
  # depth) is kept too, after the others' (nothing for a model without that symmetry). On the
  # same 100 sequences per user: recall 0.945 / 0.936 -> 0.948 / 0.943; on the experiment's
  # own, 0.948 / 0.947 -> 0.951 / 0.951.
  track_keep_mirror: true
  # a mirror-symmetric hand under weak perspective (two labellings of its fingers, one
  # silhouette): each frame is reported in the labelling nearest the frame before it, so a
  # finger stays the same finger, with its link lengths, where the filter passes to the mirror
  # hypothesis (results: relabelled). Only the report changes.
  continuous_labelling: true
  # each sequence's model fingers take the thickness its silhouettes show (the median width
  # of the matched protrusions against the model finger's), for a hand whose fingers are
  # thinner or thicker than the model file's. Off by default: under weak perspective a known
  # finger thickness is what fixes the hand's absolute size, and on the model's own masks the
  # measured ratio takes on the tracked scale's error (median r13 error 1.5 -> 5 px).
  adapt_finger_thickness: false
  # a sequence whose fingers' measured width ratio (finger_width_ratio, with the file's
  # thickness) is below this once adapt_thin_after_frames frames are seen adapts its finger
  # thickness as adapt_finger_thickness does, from then on (0: never). Thin fingers make the
  # hand come out larger than its length ranges allow, and the ratio then reads low (fingers
  # 0.7x the model's: median r13 error 10.7 / 9.4 -> 6.0 / 4.7 px at 0.85); thicker ones do
  # not show. Opt-in: on the tapered hand, as thick as the file's on average, r13 within
  # +-2 sigma fell 0.96 / 0.96 -> 0.96 / 0.78.
  adapt_thin_fingers_below: 0.0
  # frames of widths before adapt_thin_fingers_below may act (>= 1).
  adapt_thin_after_frames: 5
  # the hand size (px, the square root of the silhouette's area) the pixel settings are tuned
  # for: the silhouette experiment's median on its first frame (240x320 masks; its sequences
  # span 54.7-92.3 px).
  working_size_px: 70.0
  # a sequence whose first frame's hand size is more than this many times working_size_px
  # is resampled down by a quarter-octave factor to about that size, its estimates mapped
  # back to the input's pixels; <= 1: never.
  resample_beyond: 1.5
  # a sequence whose hand size is less than working_size_px over this keeps its masks, and
  # its coarse stage takes a finer grid (blocks of about as many of the hand's pixels as at
  # the tuned size); <= 1: never.
  finer_grid_beyond: 1.5
  # (initial, lowest, highest): the palm's four corners cut by a fraction rc of its width and
  # height (an octagonal prism), a shape parameter estimated from the outline within
  # [lowest, highest] (std tracker.init_corner_std); the state gains rc after rd. null: the
  # model file's palm as it is.
  palm_corner: [0.1, 0.0, 0.4]
  # the most probable hypothesis' iterated update starts at the best coarse match (the prior is
  # still the prediction): a far-off prediction is outside the outline's pull.
  start_at_coarse: true
  # of the coarse stage and the filter: float32, or float64 for reference runs.
  dtype: float32
  # seed of the coarse stage's random draws.
  seed: 0
  # fit offline: a forward pass, then a backward pass from its last belief; each frame's pose
  # from the pass whose best coarse candidate fits better, the kept candidates the best of
  # both, the shape the forward pass's after the last frame. The first frames, which a forward
  # pass must find from nothing, are reached from a settled track: candidate recall
  # 0.921 / 0.932 -> 0.966 / 0.961 on hands drawn as ellipsoids (25 seeds per user). Twice the
  # time.
  # off: the experiment measures the online track (track_silhouettes.py --offline: on).
  offline: false
