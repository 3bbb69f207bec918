"""From silhouette video to pose and shape: the whole pipeline, batched over sequences.

Data flow per frame, for B sequences at once::

    masks (B, H, W) ──► features (protrusions, tips, centrelines, palm lines, wrist)
          │                                   │
          └─► coarse grid ─► coarse matching ─┴─► correspondence ─► y, R (B, m)
                 ▲              (candidates around the                      │
                 │               prediction, prior order)                   ▼
       hypotheses' prediction ◄──────────────── multi-hypothesis constrained EKF

The first frame has no prediction: the coarse stage starts from the rough model alone (the
hand's image direction, position and size from the features; orientation and joint angles
searched), and its best candidates become the initial hypotheses.

Offline (``PipelineConfig.offline``) the same per-frame loop runs twice: forward over the
frames, then backward from the forward pass's last belief, the two combined per frame
(:mod:`torchhand.offline`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from .coarse.candidates import (SearchPrior, initial_candidates, pose_index,
                                project_to_constraints)
from .coarse.correspondence import (FingerTable, ObservationConfig, SilhouetteObservations,
                                    scale_of_median)
from .coarse.proposals import FingerProposals
from .coarse.spread import candidate_spread, cover
from .coarse.search import (CoarseConfig, CoarseMatcher, CoarseResult, block_search,
                            joint_distance, merge, palm_turns, subset_target)
from .core import check_shape
from .features import FeatureConfig, FeatureWorkers, HandFeatures, cut_forearm, extract_features
from .features.cleanup import as_mask_batch
from .features.distance import SignedDistance
from .labelling import labelling_changes, relabel
from .filter.consider import persistent_cov, update_bias_gain
from .model.hand import HandModel
from .model.outline import OutlineSamples
from .model.symmetry import mirror_symmetry
from .offline import (combine_passes, reverse_belief, reverse_track, reversed_frames,
                      where_sequences)
from .render import hard_silhouettes, project_primitives
from .resample import StateScaling, hand_sizes, resample_factors, resample_masks
from .tracker import TrackerConfig, initial_belief
from .tracker.hypotheses import HypothesisSet, MultiHypothesisEKF
from .tracker.outline_update import outline_update

__all__ = ["SilhouetteTracker", "SilhouetteTrack", "PipelineConfig"]

_WIDTH_WINDOW = 64  # frames whose protrusion widths set a sequence's finger thickness


def _default_tracker() -> TrackerConfig:
    return TrackerConfig(hypotheses=4, min_line_px=10.0, init_angle_std_deg=12.0,
                         accel_std_deg=2.5, init_quat_std=0.05, init_translation_std=4.0,
                         reject_below=4.0, report_truncated=True, velocity_keep=0.5)


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of every stage."""

    tracker: TrackerConfig = field(default_factory=_default_tracker)
    coarse: CoarseConfig = CoarseConfig()
    observation: ObservationConfig = ObservationConfig()
    features: FeatureConfig = FeatureConfig()
    init_block_draws: int = 48
    """first frame: joint draws per finger and start in the coordinate search."""
    init_starts: int = 4
    """first frame: best global candidates the coordinate search refines."""
    init_palm_turns: int = 32
    """the first frame: palm poses drawn around its best candidate, fingers re-fitted, join
    the refinement's pool, as ``track_palm_turns`` on the tracked frames (0: none). Once per
    sequence, ~0.3 s at 1 thread. Silhouette experiment, 50 seeds per user, the same
    sequences, with the checked outline update (``contour_backtracks``): candidate recall
    0.956 / 0.942 -> 0.966 / 0.951, joint RMSE 5.31 / 5.52 -> 5.38 / 5.12°; on the tapered
    hand 0.870 / 0.903 -> 0.899 / 0.934 and 7.17 / 6.18 -> 6.42 / 5.55°. Before that update
    checked its steps the turns were off: on the tapered hand they gained nothing, and in a
    test scene of another hand with a forearm a different first frame let one sequence's palm
    grow 2× in one update."""
    init_rounds: int = 2
    """first frame: rounds of the coordinate search (palm pose, then each finger)."""
    init_shift_std_px: float = 4.0
    init_quat_rel_std: float = 0.08
    """first frame: std of the palm-pose block's draws (px; relative to |q|, ~9° of turn)."""
    track_block_draws: int = 32
    """tracked frames: joint draws per finger, half around the best candidate and half
    anywhere inside the limits (0: none)."""
    proposal_configs: int = 1024
    """joint configurations per finger in the table that protrusion-guided proposals are
    picked from (0: no proposals): every model finger is tried on every seen protrusion in
    the coordinate search."""
    proposals_per_protrusion: int = 2
    """configurations proposed per (finger, protrusion)."""
    contour_std: float = 1.5
    """px: the silhouette boundary as an observation (model outline samples against the
    mask's signed distance); 0 switches it off. Per sample, as if samples were independent,
    which they are not: 3 px gives more honest shape intervals (r13 within ±2σ 0.48 / 0.57 ->
    0.81 / 0.68 in the silhouette experiment) at a worse joint RMSE (7.3 / 7.7° -> 8.9 /
    8.1°)."""
    contour_cov_factor: float = 1.0
    """the outline samples' variance the posterior covariance assumes, as a multiple of the
    ``contour_std`` variance that sets the gain (>= 1; 1: the same). Neighbouring samples' errors
    are correlated, so the data hold less than the gain's independent samples claim: with a
    factor the mean is pulled as before and its covariance is that gain's true one for the
    noisier data (Joseph form). It does not pay as it is: the larger covariance raises the
    next frames' gains, and the shape wanders (silhouette experiment, 50 seeds per user: r13
    within ±2σ 0.50 -> 0.75 / 0.92 at 4 / 9, but its median error 2.0 / 1.8 -> 5.1 / 3.6 and
    5.3 / 1.8 px, joint RMSE 5.6 -> 6.4 / 9.1°)."""
    persistent_outline_px: float = 1.5
    """px: the std of an error of each finger outline sample that repeats in every frame
    (the palm's: ``persistent_palm_px``; the model's parts are not the hand's outline, and a
    pose that fits the silhouette wrongly stays wrong in the same way), for the reported
    uncertainty alone (0: none). The filter
    counts every frame's outline as new evidence, so the shape's variance shrinks as if such
    errors averaged out, and they do not: in the silhouette experiment the shape's error stays
    as large from frame 10 on while its σ halves. The reported covariance adds the part of the
    estimate's error that the repeating errors cause, followed through the filter's own gains
    (:mod:`torchhand.filter.consider`); the estimate is the same either way, bit for bit
    (``SilhouetteTrack.filter_std`` is the filter's own). Silhouette experiment, 50 seeds per
    user, last frame, within ±2σ: r13 0.44 / 0.56 -> 0.88 / 0.92 and all shape entries 0.58
    -> 0.95 (0.90 at 1 px), steady from frame 20 on where the filter's own falls from 0.75;
    joint angles 0.86 -> 0.91. On the tapered hand (not the model's primitives): r13 0.44 /
    0.42 -> 0.88 / 0.90, shape 0.40 -> 0.86. (Those are of the untruncated σ; the experiment's
    own r13 figure, 100 seeds per user: 0.52 / 0.55 -> 0.97 / 0.97, tapered 0.54 / 0.59 ->
    0.93 / 0.94.)"""
    persistent_palm_px: float = 3.0
    """px: ``persistent_outline_px`` for the palm's outline samples. A palm is not a box: it
    narrows toward the wrist, its corners and edges are rounded, and a box fitted to it is off
    in the same way every frame, more than a capsule fitted to a finger. For the reported
    uncertainty alone; the estimate is the same either way, bit for bit. On the organic hand
    (a trapezoid palm, filleted and bevelled, 10 seeds per user) its width within ±2σ 0.70 ->
    0.90 and its thickness 0.55 -> 0.95 against 1.5 px; on the model's own masks (a box) the
    palm's σ grows (width 4.5 -> 5.3 px, thickness 2.4 -> 3.7 px, median), all within ±2σ
    either way."""
    finger_thickness_std: float = 0.1
    """the fingers' thickness as a multiple of the model file's: the std of how far a hand's
    may be from it, for the reported uncertainty alone (0: none). Under weak perspective a
    silhouette shows image scale × size, and the fingers' known thickness is what fixes the
    absolute size; a hand whose fingers are thinner or thicker than the file's comes out
    smaller or larger. The reported covariance follows that error through the outline
    update's gains as one more repeating error (:mod:`torchhand.filter.consider`, with the
    outline samples' derivative with respect to the thickness); the estimate is the same
    either way, bit for bit. 0.1 by default (until 3a616bb, 0): no hand is drawn from the
    model file, and on the organic hand (skin-like knuckles and webbing, 10 seeds per user)
    it takes the shape entries within ±2σ from 0.30-0.95 to 0.55-0.95 (r12 0.75 -> 0.90, the
    palm's width 0.30 -> 0.70), with :attr:`tip_overhang_std` r13 0.45 -> 0.85. It does not
    make the σ honest on fingers 30 % off: drawn 0.7× / 1.35× the model's (tapered hand, 20
    seeds per user) r13 within ±2σ is 0.05 / 0.05 and 0.45 / 0.10 at 0.1 (0.05 / 0.00 and
    0.45 / 0.10 without, untruncated). The estimate's sensitivity to the thickness is -31 to
    -35 px of r13 per unit, what the thin hand's error shows (+10.7 / +9.4 px at -0.3); on a
    hand whose thickness is off, the length ranges' truncation holds the shape and shrinks
    both its covariance and that sensitivity (-20 / -6 px per unit at 0.7×), and the
    truncation of the reported belief takes part of the added spread back (own masks: r13 σ
    3.05 px untruncated without it, 4.41 with, 3.22 reported)."""
    tip_overhang_std: float = 0.5
    """how far each fingertip reaches past its last joint, in units of the tip's radius: the
    std of how far a hand's may be from the capsule's 1 (its half sphere), for the reported
    uncertainty alone (0: none). A silhouette shows where the fingertip ends, not where its
    bone does: a hand whose flesh ends nearer the bone than the model's half sphere (a
    pointed fingertip) has its distal links fitted short by the difference, and every frame
    repeats it. The reported covariance follows that error through the outline update's gains
    as one more repeating error (:mod:`torchhand.filter.consider`, with the tip caps'
    derivative with respect to their stretch along the bone, foreshortened as seen); the
    estimate is the same either way, bit for bit. 0.5 by default: its ±2σ spans a tip that
    ends at the bone (0) to one twice the capsule's (2); the organic hand's tips, narrowing to
    a small disc, end 0.4 of their radius past its skeleton. On the organic hand (10 seeds
    per user, with ``finger_thickness_std`` 0.1) r13 within ±2σ 0.70 -> 0.85 and r23 0.85 ->
    0.95; on the model's own masks the distal links' σ grows 3.0 -> 3.6 px, where all were
    within ±2σ already."""
    candidate_spread: bool = True
    """the reported covariance covers the kept coarse candidates' spread about the estimate
    as well as the filter's own, ``P + [S - P]₊`` (:mod:`torchhand.coarse.spread`: each
    candidate weighted by the coarse stage's own likelihood ``exp(-E / coarse.temperature)``,
    on t, q and the joint angles): where a silhouette fits several poses about equally well,
    the filter's local covariance does not see the others. The estimate is the same either
    way, bit for bit (``filter_std`` stays the filter's own; shape σ is unchanged). Silhouette
    experiment, 25 seeds per user, joint angles within ±2σ over frames 20-55: 0.930 -> 0.985
    in its three-quarter view, 0.834 -> 0.954 with the palm facing the camera, 0.904 ->
    0.978 on the tapered hand; five_finger (8 seeds) 0.869 -> 0.943."""
    contour_saturation: float = 15.0
    """px: outline samples farther than this from the boundary are not used (a part the mask
    does not show: occluded, or another model's hand)."""
    contour_iterations: int = 2
    """Gauss–Newton iterations of the contour update (>= 1)."""
    contour_backtracks: int = 3
    """halvings of a contour update step that raises its robust cost before the step is
    refused; the most probable hypothesis is iterated from its prediction and from the coarse
    match, and keeps the end with the lower cost (0: every step taken, from the coarse match
    alone). Unchecked, a start far from the prediction once took the palm from 64 × 80 to
    129 × 151 px in one frame (~16σ), along the palm's size against the image scale, which
    the silhouette hardly sees."""
    inject_below_energy: float = 0.0
    """tracked frames: the best coarse candidate becomes a new hypothesis when it is far from
    every hypothesis and its silhouette energy is lower than all of theirs by this (0: off;
    0.02 rescued some sequences from the true start and lost others, on balance no gain)."""
    inject_distance: float = 4.0
    """Mahalanobis distance (pose) beyond which a coarse candidate counts as far."""
    redetect_energy: float = 0.24
    """tracked frames: where the best coarse energy stays above this (the tracked pose no
    longer explains the silhouette: the track is lost), the first frame's global search runs
    again for that sequence, with its current shape (0: never)."""
    redetect_every: int = 4
    """a sequence is searched again at most once in this many frames (bounds the cost where
    a view keeps every match poor)."""
    redetect_candidates: int = 512
    """global candidates per lost sequence (the first frame has ``coarse.init_candidates``);
    the search after them is quick: half the starts, one round, no gradient refinement."""
    redetect_margin: float = 0.03
    """the global search's best replaces the coarse match, and joins the hypotheses, when
    its energy is lower than the tracked one's by this."""
    cut_forearm: bool = True
    """where the features see a forearm (the silhouette runs on past a narrowing and out of
    the image, or past a neck narrower than the palm and ends: an arm cut short), its pixels
    beyond the wrist are cleared before the coarse match and the outline update
    (:func:`~torchhand.features.cut_forearm`): the model ends at the wrist."""
    track_refine_steps: int = 24
    """tracked frames: Adam steps of the coarse energy on the kept candidates after the
    search (0: none; the first frame has ``coarse.refine_steps``). Random draws seldom land
    within a few degrees on every joint at once; the gradient takes them there. In the
    silhouette experiment (16 seeds per user) 0 / 6 / 12 / 16 / 24 / 48 steps of the energy
    alone give candidate recall 0.46 / 0.60 / 0.71 / 0.73 / 0.78 / 0.82 at 1.0 / 1.3 / 1.5 /
    1.9 / 2.2 / 3.2× the time; with 32 candidates kept, the palm turns and the prediction
    kept, 16 / 24 steps gave 0.953 / 0.970 at 302 / 348 s (``scripts/bench_track.py``,
    B = 256: 11.3 / 7.8 frames/s, 1.45×, before the analytic backward). A step's gradient is
    the hand-written backward of :mod:`torchhand.render.analytic`; for 2,048 hands at 1 thread
    (one run, two others beside it) a step took 808 ms through autograd, 426 ms with it, and
    271 ms with ``coarse.compiled``."""
    track_refine_halvings: int = 2
    """tracked frames: the refinement's successive halvings (0: none): at equal shares of the
    ``track_refine_steps`` the worse half of each sequence's candidates still stepping (by the
    lowest energy each has reached) stop and keep their best iterate, so the later steps go to
    the candidates likeliest to be kept (``CoarseMatcher.refine``'s ``halvings``). Two: of 48
    candidates, 48 take the first 8 steps, 24 the next 8, 12 the last 8 (0.58 of the steps).
    Silhouette experiment, 100 seeds per user, against none (bb46e49): candidate recall
    0.965 / 0.961 -> 0.958 / 0.963, joint RMSE 5.27 / 5.04 -> 5.79 / 4.86°, median r13 error
    1.46 / 1.20 -> 1.46 / 1.07 px; on another 50 per user (``seed`` 7) recall 0.960 / 0.950
    -> 0.946 / 0.950; tapered hand (50): recall 0.898 / 0.918 -> 0.898 / 0.909.
    ``scripts/bench_track.py``, B = 256: 1.22-1.60× the frames per second (four runs, median
    1.42×); three halvings took the larger user's recall to 0.940 (16 seeds per user)."""
    track_refine_prior: bool = False
    """the tracked frames' refinement descends the posterior the prior-ordered search scores
    its draws by (the energy's log-likelihood plus the log prior of the
    :class:`~torchhand.coarse.candidates.SearchPrior`) instead of the energy alone. Off by
    default: in the silhouette experiment (100 seeds per user, 16 steps, 6 first-frame steps)
    it left candidate recall where it was (0.718 against 0.718) and improved the shape
    (median r13 error 2.27 / 1.48 -> 1.51 / 1.51 px, r13 within ±2σ 0.47 -> 0.58), but a
    track whose first frame was found wrong stayed there (12 of 200 sequences above 15° RMS,
    against 3): joint RMSE 6.43 -> 8.39°. A heavy-tailed prior (a 4 % outlier share beside
    the Gaussian) came between: recall 0.734, 6.84°, r13 1.71 / 1.62 px."""
    track_carry: bool = True
    """tracked frames: the previous frame's kept candidates, moved as the most probable
    hypothesis' prediction moved, join the prior-ordered draws: a candidate that followed the
    hand last frame is usually a few degrees off now, where random draws seldom land. Alone
    it fills the kept set with copies of one fit; with ``coarse.distinct_deg`` (silhouette
    experiment, 100 seeds per user) candidate recall 0.726 / 0.736 -> 0.773 / 0.797 and
    joint RMSE 6.12 / 6.28 -> 6.07 / 5.98° (50 seeds: 0.710 -> 0.717 alone, 0.733 with)."""
    track_palm_turns: int = 32
    """tracked frames: palm poses drawn around the best coarse candidate, each with its fingers
    re-fitted to the protrusions (:func:`~torchhand.coarse.search.palm_turns`), refined with the
    kept candidates; the best ``coarse.keep`` distinct of all stay (0: none). Where no kept
    candidate is near the hand, its palm is usually turned ~12° and the joints bent to make up
    for it (4.9° where one is near); the gradient does not leave that minimum, and neither
    does redrawing the palm or the fingers alone. Silhouette experiment, 100 seeds per user:
    candidate recall 0.773 / 0.797 -> 0.819 / 0.824, joint RMSE 6.07 / 5.98 -> 6.00 / 5.72°,
    at ~2.5× the coarse stage's time (``scripts/bench_track.py``, B = 256: 21.8 -> 8.5
    frames/s); 0 where speed matters more. With the refinement ending at its best iterate
    (``coarse.refine_best_iterate``) and every hypothesis' prediction kept, they still give
    0.955 -> 0.968 (32 seeds of the larger user) at 1.3-1.8× the wall time. 32 instead of 16
    (100 seeds per user, the mirror kept; two pairs of runs, the second after the analytic
    backward, whose float32 round-off moves every figure a little): recall 0.951 / 0.951 ->
    0.958 / 0.960 and 0.958 / 0.946 -> 0.953 / 0.953, joint RMSE 5.25 / 5.04 -> 5.44 / 5.44°
    and 5.32 / 5.48 -> 5.28 / 5.38°; on the tapered hand (not the model's primitives) recall
    0.882 / 0.904 -> 0.903 / 0.919 and joint RMSE 6.74 / 6.71 -> 6.07 / 6.19°; at 1.4-1.5×
    the wall time. 16 where speed matters more."""
    track_turn_shift_px: float = 2.0
    track_turn_quat_rel: float = 0.08
    """std of the turns' palm draws: px, and relative to |q| (0.08: ~9° of turn)."""
    kept_candidates: int = 32
    """candidates per sequence and frame that the coarse stage keeps after its gradient
    refinement: the best distinct (``coarse.distinct_deg``) of the refined and their starts.
    They are the frame's coarse hypotheses (``SilhouetteTrack.candidates``) and are carried
    into the next frame's search (``track_carry``); the first frame refines as many. The
    search itself keeps ``coarse.keep``, so this costs little: the refinement's pool (the
    search's kept, the palm turns, and their starts) is already there. A silhouette fits many
    poses nearly equally well, so the more of that pool is kept, the likelier the true pose
    is among them. In the silhouette experiment (16 seeds per user, 1,760 frames) keeping 8 /
    16 / 24 / 32 of a search that keeps 8 gave candidate recall 0.835 / 0.880 / 0.921 / 0.921;
    32 and 48 of one that keeps 16 (``coarse.keep``) 0.933 / 0.937, in the same time within
    the machine's noise. The recall of the best 8 of them rose too (0.835 -> 0.861: the
    carried candidates help the search), as did joint RMSE (5.16 -> 5.10°)."""
    track_keep_predictions: bool = True
    """tracked frames: each live hypothesis' prediction, pulled into the constraints, takes one
    of the last kept candidates' places where neither a kept candidate nor a more probable
    hypothesis' prediction is within ``coarse.distinct_deg`` of it. A silhouette that shows a
    part poorly (a finger hidden behind the palm, one seen end-on) is fitted better by poses
    that fold or hide that part than by the true one, so the search's candidates all leave the
    truth where the motion still holds it; and where the hypotheses disagree (mirror-depth
    branches), the truth is often a less probable one (32 seeds of the larger user: recall
    0.961 -> 0.968 over the most probable one's alone)."""
    track_keep_mirror: bool = True
    """with ``track_keep_predictions``: the most probable hypothesis' prediction in the other
    labelling of the same silhouette (fingers and their shape swapped, the pose reflected in
    depth: :mod:`torchhand.model.symmetry`) is kept too, after every hypothesis' own (nothing
    for a model without that symmetry). Where the estimate follows the other labelling for a
    stretch, its candidates are all of that labelling. On the same 100 sequences per user
    (each user in a batch of its own), candidate recall 0.945 / 0.936 -> 0.948 / 0.943 and
    joint RMSE 5.25 / 5.66 -> 5.11 / 5.13°; on the experiment's own (both users in one batch)
    0.948 / 0.947 -> 0.951 / 0.951 and 5.44 / 5.16 -> 5.25 / 5.04°."""
    continuous_labelling: bool = True
    """for a mirror-symmetric hand under weak perspective (two labellings of its fingers show
    one silhouette: :mod:`torchhand.model.symmetry`), each frame is reported in the labelling
    nearest the frame reported before it (:mod:`torchhand.labelling`), so a finger stays the
    same finger, with its link lengths, over the whole sequence where the filter's most
    probable hypothesis passes to the other labelling; ``SilhouetteTrack.relabelled`` marks
    those frames. Only the report changes: the filter, its candidates and the estimates up to
    the labelling are the same. Offline, the backward pass is reported in the labelling of the
    forward pass's last frame, whose shape it is combined with. False: each frame in the
    labelling of the filter's most probable hypothesis."""
    adapt_finger_thickness: bool = False
    """each sequence's model fingers take the thickness its silhouettes show: the median
    over the last 64 frames of the matched protrusions' widths against the model finger's
    (:attr:`~torchhand.coarse.correspondence.SilhouetteObservations.width_ratio`, fingers seen
    whole), clamped to 0.5-2, scales the finger capsules' radii in the coarse energy and the
    outline samples from the next frame on (``SilhouetteTrack.finger_scale``). For a hand
    whose fingers are thinner or thicker than the model file's, which otherwise loses its
    absolute size: fingers 0.7× the model's (tapered hand, 20 seeds per user) give a median
    r13 error of 9-11 px with the file's thickness. Off by default: under weak perspective
    only image scale × size is seen, and a known finger thickness is what fixes the absolute
    size; measured, the width ratio takes on the tracked scale's error (on the model's own
    masks 1.23 / 1.03 for the two users, median) and the shape drifts (r13 1.5 -> 5 px)."""
    adapt_thin_fingers_below: float = 0.0
    """a sequence whose fingers' measured width ratio (``SilhouetteTrack.finger_width_ratio``,
    with the file's thickness) is below this once ``adapt_thin_after_frames`` frames are seen
    adapts its finger thickness as ``adapt_finger_thickness`` does, from then on (0: never).
    A thinner finger makes the hand come out larger than its length ranges allow, and the
    ratio then reads low; a thicker one is taken up by the tracked scale and does not show,
    so only thin fingers are caught. Opt-in: it rescues part of a thin hand's shape but
    costs the tapered hand (fingers as thick as the file's on average, 0.92 at the true
    poses) its σ. Silhouette experiment, last frame, against never, at 0.85 after 5 frames:
    fingers drawn 0.7× the model's (20 seeds per user), 38 of 40 sequences adapt, median r13
    error 10.7 / 9.39 -> 6.03 / 4.71 px, r13 within ±2σ 0.05 / 0.05 -> 0.40 / 0.55, joint
    RMSE 6.84 / 5.81 -> 6.73 / 5.10°; the tapered hand (50 seeds per user), r13 1.13 / 1.18
    -> 1.26 / 1.67 px, within ±2σ 0.96 / 0.96 -> 0.96 / 0.78, joint RMSE 6.50 / 6.16 ->
    7.39 / 5.60°, recall 0.898 / 0.909 -> 0.888 / 0.925; with a forearm (20) within ±2σ
    0.95 / 0.95 -> 0.85 / 0.75. From frame 20 on instead of 5: 7.87 / 7.67 px on the thin
    hand (the shape has settled by then)."""
    adapt_thin_after_frames: int = 5
    """frames of widths before ``adapt_thin_fingers_below`` may act (>= 1)."""
    adapt_finger_taper: bool = True
    """each sequence's model fingers narrow toward their tips as its silhouettes' do: every
    ``taper_every`` frames the tracked estimate is drawn with the model's own capsules and
    its protrusions' taper (:attr:`~torchhand.features.HandFeatures.taper`, median over the
    fingers) is compared with the image's; ``taper_gain`` of the difference is added to the
    sequence's taper (:meth:`~torchhand.model.hand.HandModel.finger_taper`, within
    ``taper_range``), which scales the link radii of the coarse energy and the outline
    samples from the next frame on. Both readings go through the same extractor, so its own
    bias cancels: the model's taper is moved until its silhouette reads as the image's.
    Silhouette experiment, 50 seeds per user, against off: candidate recall 0.963 / 0.938 ->
    0.977 / 0.952 on the model's own masks (per sequence +0.014 ± 0.006; on another 100 per
    user, against the run before, 0.965 / 0.963 -> 0.959 / 0.956: level), 0.889 / 0.899 ->
    0.921 / 0.897 on the tapered hand (+0.015 ± 0.007; joint RMSE 6.17 / 5.81 -> 5.47 /
    5.63°, r13 2.25 / 1.44 -> 1.28 / 1.09 px; its taper ends at 0.36, drawn 0.4), level on
    the ellipsoid hand (25 seeds, -0.004 ± 0.004); the true taper given instead: +0.026."""
    taper_every: int = 4
    """frames between the taper's readings (>= 1)."""
    taper_gain: float = 0.3
    """share of a reading's difference the taper takes (in (0, 1]). One frame's reading is
    noisy (a std of ~0.4-0.5 on the experiment's fingers, ~11 px wide with ±1 px ragged
    edges), so several are averaged; the running mean of every frame's reading instead
    (its k-th reading's share ``1 / k``, at least 0.05) did worse, 50 seeds per user:
    recall +0.003 / -0.005 on the model's own / the tapered hand's masks."""
    taper_range: tuple[float, float] = (0.0, 0.8)
    """the taper's bounds (relative width change from base to tip). Not below 0 by default: a
    hand's fingers do not widen toward their tips, and the ellipsoid hand's (spheroid links,
    pinched at the joints, pointed tips) read as if they did, its taper running to -0.57
    (median; bounds ±0.8) and its recall down 0.020 ± 0.013 (25 seeds per user)."""
    working_size_px: float = 70.0
    """the hand size (px, the square root of the silhouette's area,
    :func:`torchhand.resample.hand_size`) the pixel settings are tuned for: the silhouette
    experiment's median on its first frame (240×320 masks; 68.5 for two_finger, 72.3 for
    five_finger; its sequences span 54.7-92.3 px, with a forearm up to 92). See
    ``resample_beyond`` and ``finer_grid_beyond``."""
    resample_beyond: float = 1.5
    """a sequence whose hand size on its first frame is more than this many times
    ``working_size_px`` is resampled down by a quarter-octave factor to about that size, and
    its estimates are mapped back to the input's pixels (:mod:`torchhand.resample`;
    ``SilhouetteTrack.resampled``): a hand twice as large otherwise costs about four times
    the raster work. Sequences sized alike are tracked together, so a sequence's result does
    not depend on its batch. <= 1: never. Smaller hands are not resampled up (measured: their
    edges' noise grows past what the noise settings assume). Not for an orthographic camera
    (its image scale is fixed, not a state)."""
    finer_grid_beyond: float = 1.5
    """a sequence whose hand size is less than ``working_size_px`` over this keeps its masks
    and filter as they are, and its coarse stage takes a finer grid: blocks of
    ``round(size / (grid_scale · working_size_px))`` px, at least 1, so that a finger spans
    about as many grid pixels as at the tuned size (``SilhouetteTrack.coarse_grid_scale``).
    <= 1: never."""
    palm_corner: tuple[float, float, float] | None = (0.1, 0.0, 0.4)
    """``(initial, lowest, highest)``: the palm's four corners cut by a fraction ``rc`` of its
    width and height (an octagonal prism, :mod:`torchhand.model.palm`), a shape parameter the
    tracker estimates from the outline, starting from ``initial`` with the std
    ``tracker.init_corner_std``, within [lowest, highest]; the state gains ``rc`` after
    ``rd``. None: the model file's palm as it is (a model file that estimates its corner keeps
    its own range). A silhouette shows how round a palm is; keypoints do not, so only this
    pipeline adds it. Silhouette experiment, 12 seeds per user, 1 thread, against the box
    (candidate recall, joint RMSE, the palm's orientation error): the model's own box masks
    0.929 / 0.897 -> 0.952 / 0.929, 5.05 / 5.60 -> 5.13 / 4.98°, 3.5° -> 3.7 / 3.0° (rc ends
    at 0.03); the ellipsoid hand 0.829 / 0.814 -> 0.911 / 0.921, 7.35 / 7.30 -> 5.96 / 4.86°,
    13.1° -> 6.5 / 3.3° (rc 0.23); the tapered hand 0.920 / 0.865 -> 0.917 / 0.861, 5.54 /
    6.45 -> 5.50 / 5.94° (rc 0.12), but over 50 seeds per user 0.913 / 0.944 -> 0.889 /
    0.899: the cut costs tapering fingers, on a sharp box palm as much (docs/measurements.md,
    the cause not found)."""
    start_at_coarse: bool = True
    """the most probable hypothesis' iterated update starts at the best coarse match (the
    prior is still the prediction): a far-off prediction is outside the outline's pull. The
    outline update, where checked (``contour_backtracks``), goes from both and keeps the end
    with the lower cost."""
    dtype: str = "float32"
    """of the coarse stage and the filter: "float32", or "float64" for reference runs (batched
    equals one at a time to ~1e-11 there; in float32 the refinement's steps can grow
    round-off to ~1e-2 px over a few frames)."""
    seed: int = 0
    offline: bool = False
    """fit each sequence in two passes (:mod:`torchhand.offline`): forward, then backward
    from the forward pass's last belief, each frame's pose from the pass whose coarse
    candidate fits better, the candidates the best of both, the shape the forward pass's
    last. The first frames, which a forward pass must find from nothing, are reached from a
    settled track. Twice the time; for data sets whose every frame is at hand."""

    def __post_init__(self):
        steps = self.track_refine_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"PipelineConfig.track_refine_steps: expected an int >= 0, got "
                             f"{steps!r}")
        for name in ("persistent_outline_px", "persistent_palm_px", "finger_thickness_std",
                     "tip_overhang_std", "adapt_thin_fingers_below"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
                raise ValueError(f"PipelineConfig.{name}: expected a finite number >= 0, got "
                                 f"{v!r}")
        f = self.contour_cov_factor
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 1 <= f < math.inf:
            raise ValueError(f"PipelineConfig.contour_cov_factor: expected a finite number >= 1, "
                             f"got {f!r}")
        for name in ("track_palm_turns", "init_palm_turns", "contour_backtracks",
                     "track_refine_halvings"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"PipelineConfig.{name}: expected an int >= 0, got {v!r}")
        for name in ("adapt_thin_after_frames", "taper_every"):
            a = getattr(self, name)
            if isinstance(a, bool) or not isinstance(a, int) or a < 1:
                raise ValueError(f"PipelineConfig.{name}: expected an int >= 1, got {a!r}")
        v = self.taper_gain
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 1:
            raise ValueError(f"PipelineConfig.taper_gain: expected a number in (0, 1], got "
                             f"{v!r}")
        r = self.taper_range
        if not (isinstance(r, (tuple, list)) and len(r) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)
                and -1 < r[0] <= r[1] < 1):
            raise ValueError(f"PipelineConfig.taper_range: expected (low, high) with "
                             f"-1 < low <= high < 1, got {r!r}")
        if not isinstance(self.adapt_finger_taper, bool):
            raise ValueError(f"PipelineConfig.adapt_finger_taper: expected true or false, got "
                             f"{self.adapt_finger_taper!r}")
        it = self.contour_iterations
        if isinstance(it, bool) or not isinstance(it, int) or it < 1:
            raise ValueError(f"PipelineConfig.contour_iterations: expected an int >= 1, got "
                             f"{it!r}")
        if not self.working_size_px > 0:
            raise ValueError(f"PipelineConfig.working_size_px: expected a number > 0, got "
                             f"{self.working_size_px!r}")
        k = self.kept_candidates
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"PipelineConfig.kept_candidates: expected an int >= 1, got {k!r}")
        pc = self.palm_corner
        if pc is not None and not (
                isinstance(pc, (tuple, list)) and len(pc) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pc)
                and 0 <= pc[1] <= pc[0] <= pc[2] < 0.5):
            raise ValueError(f"PipelineConfig.palm_corner: expected None or (initial, lowest, "
                             f"highest) with 0 <= lowest <= initial <= highest < 0.5, got "
                             f"{pc!r}")
        for name in ("track_turn_shift_px", "track_turn_quat_rel", "working_size_px",
                     "resample_beyond", "finer_grid_beyond"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
                raise ValueError(f"PipelineConfig.{name}: expected a finite number >= 0, got "
                                 f"{v!r}")
        for name in ("adapt_finger_thickness", "candidate_spread", "track_carry", "offline",
                     "track_keep_mirror", "continuous_labelling",
                     "track_keep_predictions", "track_refine_prior"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"PipelineConfig.{name}: expected true or false, got "
                                 f"{getattr(self, name)!r}")
        if self.track_refine_halvings and not self.coarse.refine_best_iterate:
            raise ValueError("PipelineConfig.track_refine_halvings needs "
                             "coarse.refine_best_iterate: a candidate that stops keeps its "
                             "best iterate")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"PipelineConfig.dtype: expected 'float32' or 'float64', got "
                             f"{self.dtype!r}")


@dataclass
class SilhouetteTrack:
    """Per-frame results of B sequences."""

    mean: Tensor  # (B, T, n) the most probable hypothesis (truncated: report_truncated)
    std: Tensor  # (B, T, n) with the repeating errors' part (persistent_outline_px,
    # persistent_palm_px, finger_thickness_std, tip_overhang_std)
    n_live: Tensor  # (B, T) hypotheses alive
    spawned: Tensor  # (B, T) branches spawned
    rejected: Tensor  # (B, T) hypotheses rejected by a constraint
    candidates: Tensor  # (B, T, K, n) the coarse candidates kept
    coarse_energy: Tensor  # (B, T) best silhouette energy
    observed_rows: Tensor  # (B, T) rows of h filled from the features
    fingers_seen: Tensor  # (B, T) fingers matched to a protrusion
    seconds: dict = field(default_factory=dict)  # time per stage, and counts of events
    cov: Tensor | None = None  # (B, T, n, n) of the most probable hypothesis, when kept
    filter_std: Tensor | None = None  # (B, T, n) the filter's own, which counts every frame
    # as fresh evidence and the file's finger thickness and capsule tips as known (as
    # ``std`` where the four repeating errors' stds are 0, candidate_spread off)
    finger_scale: Tensor | None = None  # (B, T) the fingers' thickness over the model's as
    # measured up to each frame, which the next frame uses (adapt_finger_thickness, or a
    # sequence caught by adapt_thin_fingers_below; 1 elsewhere, or until a finger is seen whole)
    finger_width_ratio: Tensor | None = None  # (B, T) the fingers' widths in the image over
    # the model's at the tracked scale, the median over the last 64 frames of the fingers
    # seen whole (NaN until one is), whether or not adapt_finger_thickness uses it: far from
    # 1, the hand's fingers are not as thick as the model file's, and its size is off
    resampled: Tensor | None = None  # (B,) the factor each sequence's masks were resampled
    # by before tracking (PipelineConfig.resample_beyond); every estimate is in the input's px
    hand_size_px: Tensor | None = None  # (B,) the first frame's hand size (√ of its area,
    # px; NaN: not seen) that factor and the coarse grid were chosen from
    coarse_grid_scale: Tensor | None = None  # (B,) the coarse grid's pixels per (resampled)
    # image pixel: finer than CoarseConfig.grid_scale for small hands
    candidate_energy: Tensor | None = None  # (B, T, K) each kept candidate's silhouette
    # energy (inf in a slot no candidate fills), in the order of ``candidates``
    backward: Tensor | None = None  # (B, T) bool: the frames whose estimate the backward
    # pass gave (PipelineConfig.offline; None: one pass)
    finger_taper: Tensor | None = None  # (B, T) how much the model's fingers narrow from base
    # to tip after each frame, which the next frame uses (adapt_finger_taper; 0: the file's)
    relabelled: Tensor | None = None  # (B, T) bool: the frames reported in the other labelling
    # of the fingers than the filter's most probable hypothesis (continuous_labelling; None:
    # a hand without that symmetry, or the option off)

    def sequences(self, rows: slice | Tensor) -> "SilhouetteTrack":
        """The results of the sequences ``rows`` (a slice or an index of the B)."""
        return dataclasses.replace(self, **{
            f.name: getattr(self, f.name)[rows] for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), Tensor)})


def _checked_lengths(lengths, B: int, T: int) -> Tensor:
    """(B,) long: ``lengths`` checked to be B frame counts in [1, T] (None: all T)."""
    if lengths is None:
        return torch.full((B,), T, dtype=torch.long)
    v = torch.as_tensor(lengths)
    if v.shape != (B,) or v.is_floating_point() or v.dtype == torch.bool:
        raise ValueError(f"lengths: expected (B,) = ({B},) ints, got {v.dtype} of shape "
                         f"{tuple(v.shape)}")
    if ((v < 1) | (v > T)).any():
        raise ValueError(f"lengths: expected frame counts in [1, T = {T}], got "
                         f"{v.min().item()} .. {v.max().item()}")
    return v.long()


def _gather(parts: list[tuple[Tensor, "SilhouetteTrack"]], B: int, size: Tensor
            ) -> "SilhouetteTrack":
    """One track of B sequences from tracks of some of their rows ``(rows (b,), track)``;
    the stage times and event counts summed."""
    tracks = [tr for _, tr in parts]
    out = {}
    for f in dataclasses.fields(SilhouetteTrack):
        vs = [getattr(tr, f.name) for tr in tracks]
        if isinstance(vs[0], Tensor):
            full = vs[0].new_empty((B,) + vs[0].shape[1:])
            for (rows, _), v in zip(parts, vs):
                full[rows] = v
            out[f.name] = full
        elif f.name == "seconds":
            out[f.name] = {k: sum(v.get(k, 0) for v in vs) for k in dict.fromkeys(
                k for v in vs for k in v)}
        else:
            out[f.name] = vs[0]
    out["hand_size_px"] = size
    return SilhouetteTrack(**out)


class SilhouetteTracker:
    """Tracks hands in silhouette sequences.

    Args:
        model: the hand model (its rough shape is the starting shape). Unless
            ``config.palm_corner`` is None the tracker's own :attr:`model` is this one with
            the palm's corner cut estimated (the state ``rc`` after ``rd``): its layout
            names the tracked states.
        config: settings of every stage.

    The features of batches of 16 masks or more are extracted by worker processes
    (:class:`~torchhand.features.FeatureWorkers`, ``config.features.workers``), started at the
    first such batch and kept for later calls; :meth:`close` (or ``with``) stops them.
    """

    def __init__(self, model: HandModel, config: PipelineConfig = PipelineConfig()):
        pc = config.palm_corner
        if pc is not None and not model.estimates_corner:  # the state gains rc
            model = model.with_palm_corner(float(pc[0]), (float(pc[1]), float(pc[2])))
        self.model, self.config = model, config
        self.matcher = CoarseMatcher(model, config.coarse)  # this call's (see _matcher_for)
        self._matchers = {config.coarse.grid_scale: self.matcher}
        self.filter = MultiHypothesisEKF(model, config.tracker)
        self.table = FingerTable(model)
        self.outline = OutlineSamples(model)
        self.proposals = (FingerProposals(model, config.proposal_configs, seed=config.seed)
                          if config.proposal_configs else None)
        sym = mirror_symmetry(model)  # None: a hand without two labellings of one silhouette
        self.symmetry = sym if config.track_keep_mirror else None
        # the labelling a track is reported in: only a weak-perspective (or orthographic)
        # camera shows both labellings as one silhouette
        self._relabelling = (sym if config.continuous_labelling
                             and not model.camera.is_perspective else None)
        # the pose entries a candidate's silhouette tests (t, q, joint angles), and the
        # labellings the candidates' spread is taken in
        self._fit_pose = slice(model.layout.t.start, model.layout.theta.stop)
        self._labels = sym if config.candidate_spread else None
        self._workers: FeatureWorkers | None = None
        self._sd_workspace: Tensor | None = None  # the signed-distance maps' buffer

    def _propose(self, x: Tensor, feats: HandFeatures):
        """Protrusion-guided finger proposals at starts x (B, S, n), or None."""
        if self.proposals is None:
            return None
        return self.proposals.propose(x, feats, self.config.proposals_per_protrusion)

    # ------------------------------------------------------------------------ first frame
    def _rough_placement(self, feats: HandFeatures, dtype) -> tuple[Tensor, Tensor, Tensor]:
        """(wrist (B, 2), direction (B, 2), scale (B,)) of each hand from its features."""
        model = self.model
        u = feats.direction.to(dtype)
        u = torch.where(torch.isfinite(u).all(-1, keepdim=True), u,
                        torch.tensor([0.0, -1.0], dtype=dtype))
        area = feats.masks.flatten(1).sum(-1).to(dtype)
        ys, xs = torch.meshgrid(torch.arange(feats.masks.shape[1]),
                                torch.arange(feats.masks.shape[2]), indexing="ij")
        m = feats.masks.to(dtype)
        cen = torch.stack([(m * xs).flatten(1).sum(-1), (m * ys).flatten(1).sum(-1)], -1) \
            / area.clamp(min=1)[:, None]
        wrist = torch.where(feats.wrist_valid[:, None], feats.wrist.to(dtype),
                            cen - 0.5 * u * area.clamp(min=1).sqrt()[:, None])
        # the rough model's silhouette area at scale 1 (palm face + straight fingers)
        r = model.rough_shape()  # link lengths in link-table order, then rw, rh, rd (, rc)
        S = model.links.S
        model_area = float(r[S] * r[S + 1] + (r[:S] * model.links.thickness).sum())
        # fingers are often bent: the hand looks smaller than straight, so aim a bit low
        scale = (area / (0.8 * model_area)).clamp(min=0.05).sqrt()
        return wrist, u, scale

    def initialise(self, feats: HandFeatures, target, generator: torch.Generator,
                   dtype=torch.float32, shape: Tensor | None = None,
                   candidates: int | None = None, quick: bool = False) -> CoarseResult:
        """The first frame's coarse candidates from the features and the rough model (or
        ``shape`` (B, S + 3), e.g. a lost track's learnt shape). ``quick``: half the starts,
        one round of the coordinate search and no gradient refinement (a re-detection, where
        the filter's update refines)."""
        cfg = self.config
        n_starts = max(1, cfg.init_starts // 2) if quick else cfg.init_starts
        wrist, u, scale = self._rough_placement(feats, dtype)
        N = candidates or cfg.coarse.init_candidates
        # a few sizes around the area estimate, the wrist ± a few px: all in the draws
        x = torch.cat([initial_candidates(self.model, wrist, u, scale * f, N // 3, generator,
                                          shape=shape)
                       for f in (0.85, 1.0, 1.15)], 1).to(dtype)
        kept_n = max(cfg.coarse.keep, cfg.kept_candidates)
        res = self.matcher.select(x, torch.zeros(x.shape[:2], dtype=dtype), target,
                                  keep=max(n_starts, kept_n))
        starts = res.x[:, : n_starts]
        q = starts[:, 0, self.model.layout.q]
        pose_std = torch.cat([torch.full((len(q), 2), cfg.init_shift_std_px, dtype=dtype),
                              q.norm(dim=-1, keepdim=True).expand(-1, 4) * cfg.init_quat_rel_std],
                             -1)
        blk = block_search(self.matcher, starts, target, cfg.init_block_draws, generator,
                           rounds=1 if quick else cfg.init_rounds, pose_std=pose_std,
                           proposals=self._propose(starts, feats))
        rest = CoarseResult(res.x[:, n_starts:], res.log_score[:, n_starts:],
                            res.energy[:, n_starts:], res.evaluated)
        merged = merge(blk, rest)
        kept = merged.take(merged.log_score.argsort(1, descending=True)[:, :kept_n])
        if quick:
            return kept
        if cfg.init_palm_turns:
            kept = merge(kept, self._palm_turns(kept.x[:, 0], feats, target, generator,
                                                cfg.init_palm_turns))
        return self.matcher.refine(kept, target, keep=cfg.kept_candidates)

    def _initial_set(self, res: CoarseResult) -> HypothesisSet:
        """The best coarse candidates as the first hypotheses, with the prior's spread."""
        model, cfg = self.model, self.config.tracker
        L = model.layout
        H = cfg.hypotheses
        B = res.x.shape[0]
        k = min(H, res.x.shape[1])
        x = res.x[:, :k]
        mean, cov = initial_belief(model, x.reshape(B * k, -1)[:, L.pose].clone(),
                                   model.rough_shape().to(x.dtype), cfg)
        mean[:, L.dtheta] = 0.0
        hs = HypothesisSet.from_belief(mean.reshape(B, k, -1)[:, 0],
                                       cov.reshape(B, k, L.n, L.n)[:, 0], H)
        hs.mean[:, :k] = mean.reshape(B, k, -1)
        hs.cov[:, :k] = cov.reshape(B, k, L.n, L.n)
        # weights from the coarse scores, tempered: the first frame decides little
        lw = (res.log_score[:, :k] - res.log_score[:, :1]) * 0.25
        keep = lw > math.log(cfg.prune_weight)
        hs.active[:, :k] = keep
        lw = torch.where(keep, lw, -math.inf)
        hs.log_weight[:, :k] = lw - torch.logsumexp(lw, 1, keepdim=True)
        return hs

    def _inject(self, hs: HypothesisSet, c: Tensor, e_c: Tensor, target, margin: float
                ) -> tuple[HypothesisSet, Tensor]:
        """Candidate ``c`` (B, n) with silhouette energy ``e_c`` (B,) becomes a hypothesis of
        its own where no hypothesis is near it (Mahalanobis > ``inject_distance`` on the pose)
        and it fits the silhouette better than all of them by ``margin``: a recovery the
        filter's own linearisation cannot make. It takes the most probable hypothesis'
        covariance, with the first frame's pose spread, and its weight; the update then
        judges it. Rows with ``e_c = inf`` are left alone."""
        cfg, model = self.config, self.model
        L = model.layout
        B, H, n = hs.mean.shape
        dev = hs.mean.device
        consider = torch.isfinite(e_c)
        if not bool(consider.any()):
            return hs, consider
        with torch.no_grad():
            e_h = self.matcher.energy(hs.mean, target)  # (B, H)
        e_h = torch.where(hs.active, e_h, torch.inf)
        idx = pose_index(model).to(dev)
        diff = (c[:, None] - hs.mean)[..., idx]  # (B, H, d)
        Pp = hs.cov[..., idx[:, None], idx[None, :]]
        d2 = (diff.unsqueeze(-2) @ torch.linalg.solve(
            Pp + 1e-9 * torch.eye(len(idx), dtype=Pp.dtype, device=dev),
            diff.unsqueeze(-1)))[..., 0, 0]
        d2 = torch.where(hs.active, d2, torch.inf)
        go = consider & (d2.amin(1) > cfg.inject_distance ** 2) & (
            e_c < e_h.amin(1) - margin)  # (B,)
        if not bool(go.any()):
            return hs, go
        best = hs.best
        ar = torch.arange(B, device=dev)
        # the slot: an inactive one, else the least probable (never the best)
        lw = torch.where(hs.active, hs.log_weight, -torch.inf)
        lw = lw.masked_fill(torch.arange(H, device=dev)[None] == best[:, None], torch.inf)
        slot = lw.argmin(1)
        _, cov0 = initial_belief(model, c[:, L.pose], c[:, L.shape], cfg.tracker)
        cov = hs.cov[ar, best].clone()
        pose = torch.arange(L.pose.start, L.pose.stop, device=dev)
        cov[:, pose[:, None], pose[None, :]] = cov0[:, pose[:, None], pose[None, :]]
        x = c.clone()
        x[:, L.dtheta] = hs.mean[ar, best][:, L.dtheta]
        mean, covs = hs.mean.clone(), hs.cov.clone()
        active, logw = hs.active.clone(), hs.log_weight.clone()
        rows = ar[go]
        mean[rows, slot[go]] = x[go]
        covs[rows, slot[go]] = cov[go]
        active[rows, slot[go]] = True
        logw[rows, slot[go]] = hs.log_weight[rows, best[go]]
        logw = torch.where(active, logw, -torch.inf)
        logw = logw - torch.logsumexp(logw, 1, keepdim=True)
        M = hs.bias_gain
        if M is not None:  # it takes the best's shape covariance, so its shape's history too
            M = M.clone()
            M[rows, slot[go]] = hs.bias_gain[rows, best[go]]
        return hs.replace(mean=mean, cov=covs, active=active, log_weight=logw, bias_gain=M), go

    def _redetect(self, hs: HypothesisSet, res: CoarseResult, feats: HandFeatures, target,
                  g: torch.Generator, dtype, secs: dict, wait: Tensor
                  ) -> tuple[HypothesisSet, CoarseResult]:
        """The global first-frame search for the sequences whose coarse match stays poor; a
        clearly better find replaces their coarse candidates and joins their hypotheses.
        ``wait`` (B,) frames until each sequence may be searched again, updated in place."""
        cfg = self.config
        due = (res.energy[:, 0] > cfg.redetect_energy) & (wait <= 0)
        wait -= 1
        lost = due.nonzero().flatten()
        if lost.numel() == 0:
            return hs, res
        wait[lost] = cfg.redetect_every - 1
        B = res.x.shape[0]
        shape = hs.mean[lost, hs.best[lost]][:, self.model.layout.shape].to(dtype)
        glob = self.initialise(feats[lost], subset_target(target, lost), g, dtype, shape=shape,
                               candidates=cfg.redetect_candidates, quick=True)
        better = glob.energy[:, 0] < res.energy[lost, 0] - cfg.redetect_margin
        secs["redetected"] = secs.get("redetected", 0) + int(lost.numel())
        if not bool(better.any()):
            return hs, res
        rows, found = lost[better], glob.x[better]
        K = min(res.x.shape[1], found.shape[1])
        x, e, s = res.x.clone(), res.energy.clone(), res.log_score.clone()
        x[rows, :K], e[rows, :K], s[rows, :K] = found[:, :K], glob.energy[better, :K], \
            glob.log_score[better, :K]
        c = torch.zeros(B, x.shape[-1], dtype=x.dtype)
        e_c = torch.full((B,), torch.inf, dtype=e.dtype)
        c[rows], e_c[rows] = found[:, 0], glob.energy[better, 0]
        hs, injected = self._inject(hs, c.to(hs.mean), e_c, target, cfg.redetect_margin)
        secs["recovered"] = secs.get("recovered", 0) + int(injected.sum())
        return hs, CoarseResult(x, s, e, res.evaluated)

    def _refine_tracked(self, res: CoarseResult, target, prior: SearchPrior | None
                        ) -> CoarseResult:
        """Gradient steps on a tracked frame's kept candidates, of the posterior the search
        scores by (energy and ``prior``) or, with ``prior`` None, of the energy alone. The
        candidates are judged afresh by that objective (the coordinate search replaced the
        best by energy alone, so its score no longer matched)."""
        lp = prior.log_prob if prior is not None else None
        score = -res.energy / self.config.coarse.temperature
        if lp is not None:
            score = score + lp(res.x)
        start = CoarseResult(res.x, torch.where(torch.isfinite(res.log_score), score, -math.inf),
                             res.energy, res.evaluated)
        return self.matcher.refine(start, target, log_prior_fn=lp,
                                   steps=self.config.track_refine_steps,
                                   keep=self.config.kept_candidates,
                                   halvings=self.config.track_refine_halvings)

    def _keep_predictions(self, res: CoarseResult, hs: HypothesisSet, target) -> CoarseResult:
        """``res`` with the predictions of the live hypotheses of ``hs`` (B, H slots), pulled
        into the constraints, in its last slots, most probable last: each where neither a kept
        candidate nor a more probable prediction is within ``coarse.distinct_deg`` of it;
        re-sorted. With ``track_keep_mirror`` the most probable one's mirror follows them."""
        c = self.config.coarse
        K, n = res.x.shape[1:]
        order = hs.log_weight.argsort(dim=1, descending=True, stable=True)  # (B, H), live first
        live = hs.active.gather(1, order)
        p = hs.mean.gather(1, order[..., None].expand(-1, -1, n)).to(res.x.dtype)  # (B, H, n)
        mirrored = int(self.symmetry is not None)
        if mirrored:  # the most probable in the other labelling, last of all
            p = torch.cat([p, self.symmetry.apply(p[:, :1])], 1)
            live = torch.cat([live, live[:, :1]], 1)
        p = project_to_constraints(self.model, p)
        H = p.shape[1]
        th = self.model.layout.theta
        joints = torch.arange(th.start, th.stop, device=p.device)
        r = math.radians(max(c.distinct_deg, 1e-6))
        near = (joint_distance(res.x[:, None], p[:, :, None], joints) < r).any(-1)  # (B, H)
        earlier = torch.ones(H, H, dtype=torch.bool, device=p.device).tril(-1)
        copy = ((joint_distance(p[:, :, None], p[:, None], joints) < r) & earlier).any(-1)
        put = live & ~near & ~copy
        if not bool(put.any()):
            return res
        with torch.no_grad():
            e = self.matcher.energy(p[:, :H - mirrored], target)  # (B, H - mirrored)
        if mirrored:  # the mirror shows the same silhouette: it takes the energy of its
            e = torch.cat([e, e[:, :1]], 1)  # original, so the two tie exactly in any batch
        slot = K - put.long().cumsum(1)  # the j-th placed one takes the j-th place from the end
        bi, hi = put.nonzero(as_tuple=True)
        fits = slot[bi, hi] >= 0  # more predictions than places: the most probable
        bi, hi = bi[fits], hi[fits]
        x, s, en = res.x.clone(), res.log_score.clone(), res.energy.clone()
        x[bi, slot[bi, hi]] = p[bi, hi]
        s[bi, slot[bi, hi]] = -e[bi, hi] / c.temperature
        en[bi, slot[bi, hi]] = e[bi, hi]
        order = s.argsort(dim=1, descending=True, stable=True)
        return CoarseResult(x, s, en, res.evaluated).take(order)

    def _palm_turns(self, centre: Tensor, feats: HandFeatures, target, g: torch.Generator,
                    turns: int) -> CoarseResult:
        """``turns`` turns of the hand around ``centre`` (B, n), fingers re-fitted."""
        cfg = self.config
        q = centre[:, self.model.layout.q]
        pose_std = torch.cat([torch.full((len(q), 2), cfg.track_turn_shift_px, dtype=q.dtype),
                              q.norm(dim=-1, keepdim=True).expand(-1, 4)
                              * cfg.track_turn_quat_rel], -1)
        propose = (lambda x: self._propose(x, feats)) if self.proposals is not None else None
        return palm_turns(self.matcher, centre, target, turns, g, pose_std, propose)

    def _carry(self, carried: tuple[Tensor, Tensor], predicted: Tensor) -> Tensor:
        """The last frame's kept candidates ``carried[0]`` (B, K, n), moved by the most
        probable hypothesis' motion from its last estimate ``carried[1]`` (B, n) to its
        prediction ``predicted`` (B, n), on the pose entries; joint velocities and shape as
        predicted."""
        x, ref = carried
        idx = pose_index(self.model).to(x.device)
        moved = predicted[:, None].expand_as(x).clone()
        moved[..., idx] = x[..., idx] + (predicted - ref)[:, None, idx]
        return project_to_constraints(self.model, moved)

    @property
    def _follows_repeating_errors(self) -> bool:
        cfg = self.config
        return (cfg.persistent_outline_px > 0 or cfg.persistent_palm_px > 0
                or cfg.finger_thickness_std > 0 or cfg.tip_overhang_std > 0)

    def _with_bias_gain(self, hs: HypothesisSet | None) -> HypothesisSet | None:
        """``hs`` following its repeating errors from here on (a zero ``bias_gain``,
        (B, H, n, K + 2): the K outline samples' own, then the fingers' thickness and their
        tips' overhang) where ``persistent_outline_px``, ``persistent_palm_px``,
        ``finger_thickness_std`` or ``tip_overhang_std`` asks and it does not yet."""
        if hs is None or not self._follows_repeating_errors or hs.bias_gain is not None:
            return hs
        return hs.replace(bias_gain=hs.mean.new_zeros(hs.mean.shape + (self.outline.K + 2,)))

    def _repeating_variances(self, like: Tensor) -> Tensor:
        """(K + 2,) the variances of the errors ``bias_gain``'s columns follow."""
        cfg = self.config
        var = like.new_full((self.outline.K + 2,), float(cfg.persistent_outline_px) ** 2)
        var[self.outline.palm_samples] = float(cfg.persistent_palm_px) ** 2
        var[-2] = float(cfg.finger_thickness_std) ** 2
        var[-1] = float(cfg.tip_overhang_std) ** 2
        return var

    def _contour_update(self, hs: HypothesisSet, sd: SignedDistance,
                        start: Tensor | None = None, secs: dict | None = None,
                        finger_scale: Tensor | None = None, link_factor: Tensor | None = None
                        ) -> HypothesisSet:
        """Iterated EKF update of every hypothesis with the silhouette boundary: each visible
        outline sample's signed distance to the mask boundary should be 0 (std
        ``contour_std``, inflated for large residuals so a mismatched part pulls gently), its
        steps checked against that robust cost (:mod:`torchhand.tracker.outline_update`). The
        most probable hypothesis is also iterated from ``start`` (B, n), the coarse match."""
        cfg = self.config
        B, H, n = hs.mean.shape
        up = outline_update(self.outline, sd, hs.mean, hs.cov, std=cfg.contour_std,
                            saturation=cfg.contour_saturation,
                            iterations=cfg.contour_iterations,
                            backtracks=cfg.contour_backtracks, retract=self.filter.ekf.retract,
                            start=start, start_belief=hs.best,
                            cov_factor=cfg.contour_cov_factor, finger_scale=finger_scale,
                            link_factor=link_factor)
        if secs is not None:  # how often the step control acted
            for key, v in (("halved", up.halved), ("refused", up.refused),
                           ("from_start", up.from_start)):
                if v is not None:
                    secs[f"outline_{key}"] = secs.get(f"outline_{key}", 0) + int(v.sum())
        info = up.info
        ll = info.log_likelihood.reshape(B, H)
        lw = torch.where(hs.active, hs.log_weight + ll, -math.inf)
        lw = lw - torch.logsumexp(lw, 1, keepdim=True)
        M = hs.bias_gain
        if M is not None:  # the samples' repeating errors are the update's rows, in order;
            # then the thickness and the tips' overhang, which move each sample by Hf, Ho
            K = self.outline.K
            Hm = torch.where(info.observed[..., None], up.Hm, 0.0)
            E = torch.where(info.observed[..., None], torch.stack([up.Hf, up.Ho], -1), 0.0)
            M = update_bias_gain(M.reshape(B * H, n, K + 2), info.gain, Hm, E).reshape(
                B, H, n, K + 2)
        return hs.replace(mean=up.mean.reshape(B, H, n), cov=up.cov.reshape(B, H, n, n),
                          log_weight=lw, bias_gain=M)

    def _taper_step(self, taper: Tensor, feats: HandFeatures, x: Tensor, radii: Tensor | None,
                    shape: tuple[int, ...]) -> Tensor:
        """The fingers' taper (B,) after one more reading (``adapt_finger_taper``): states
        ``x`` (B, n) drawn with the model's capsules, their radii times ``radii`` ((B,) or
        (B, S), None: the file's), on masks of ``shape`` (B, H, W), and read by the same
        extractor as the image's ``feats``; ``taper_gain`` of the difference is added. A
        sequence where either shows no finger keeps its taper."""
        cfg = self.config
        pr = project_primitives(self.model, x)
        if radii is not None:
            pr = pr.with_radius_scale(radii)
        own = extract_features(hard_silhouettes(pr.to_grid(), shape[-2], shape[-1]),
                               cfg.features)

        def reading(f: HandFeatures) -> Tensor:  # (B,) the fingers' median, NaN: none seen
            return torch.where(f.valid, f.taper, math.nan).nanmedian(1).values.to(taper)

        d = (reading(feats) - reading(own)).nan_to_num(0.0)
        return (taper + cfg.taper_gain * d).clamp(*cfg.taper_range)

    # ------------------------------------------------------------------------------ frames
    def track(self, masks: Tensor | np.ndarray, progress=None,
              initial: HypothesisSet | None = None, keep_cov: bool = False,
              lengths=None) -> SilhouetteTrack:
        """Track B sequences of T masks.

        Args:
            masks: (B, T, H, W) silhouettes: bool, 0/1, uint8 grey levels (the hand where
                > 127) or floats in [0, 1] (where > 0.5).
            progress: optional callable ``(t, T)`` after each frame (with ``offline``, T counts
                both passes' frames, 2 T - 1).
            initial: a belief to continue from (the hypotheses after the frame before
                ``masks[:, 0]``), instead of the first-frame search.
            keep_cov: also return every frame's covariance of the most probable hypothesis.
            lengths: (B,) ints in [1, T], or None (all T): each sequence's own frame count,
                the frames after it padding. Offline, the backward pass starts at each
                sequence's own last frame; a sequence's estimates over its frames are then
                what it alone gives. (One pass is causal: padding after the end changes
                nothing before it.)

        Returns:
            A :class:`SilhouetteTrack` of T frames (a sequence's after its length: padding).
        """
        masks = torch.as_tensor(masks)
        B = check_shape(masks, "B T H W", name="masks",
                        hint="B sequences of T binary silhouettes")["B"]
        # 0/1 once for every stage (grey levels and soft masks: the hand above half); no copy
        # of a contiguous bool or 0/1 uint8 batch
        masks = torch.from_numpy(as_mask_batch(masks.reshape(-1, *masks.shape[2:]))
                                 ).reshape(masks.shape)
        if masks.shape[1] == 0:
            raise ValueError(f"masks: expected at least one frame per sequence, got shape "
                             f"{tuple(masks.shape)} (T = 0)")
        if initial is not None and initial.mean.shape[0] != B:
            raise ValueError(f"initial: expected a hypothesis set of B = {B} sequences, got "
                             f"{initial.mean.shape[0]}")
        lengths = _checked_lengths(lengths, B, masks.shape[1])
        if self._workers is None:  # started once, kept for the tracker's later calls
            self._workers = FeatureWorkers(self.config.features)
        size = self._hand_sizes(masks)
        factor, grid = self._sizing(size.numpy())
        # sequences sized alike are tracked together, so that each one's result depends on its
        # own size alone, whatever else is in its batch
        keys, which = np.unique(np.stack([factor, grid], 1), axis=0, return_inverse=True)
        if len(keys) == 1:
            tr = self._track_sized(masks, progress, initial, keep_cov, *keys[0].tolist(),
                                   lengths=lengths)
            return dataclasses.replace(tr, hand_size_px=size)
        parts = []
        for i, (s, g) in enumerate(keys.tolist()):
            idx = torch.from_numpy(np.flatnonzero(which.reshape(-1) == i))
            sub = None if initial is None else initial.replace(**{
                f.name: getattr(initial, f.name)[idx] for f in dataclasses.fields(initial)
                if getattr(initial, f.name) is not None})
            part_progress = None if progress is None else (
                lambda t, T, i=i: progress(i * T + t, len(keys) * T))
            parts.append((idx, self._track_sized(masks[idx], part_progress, sub, keep_cov, s, g,
                                                 lengths=lengths[idx])))
        return _gather(parts, B, size)

    def _track_sized(self, masks: Tensor, progress, initial: HypothesisSet | None,
                     keep_cov: bool, s: float, g: float, lengths: Tensor) -> SilhouetteTrack:
        """Tracks masks (B, T, H, W) of ``lengths`` (B,) frames resampled by ``s`` on a coarse
        grid of scale ``g``, the estimates mapped back to the input's pixels."""
        self.matcher = self._matcher_for(g)
        B = masks.shape[0]
        full = lambda v: torch.full((B,), v, dtype=torch.float64)  # noqa: E731
        if s == 1:
            tr = self._passes(masks, progress, initial, keep_cov, 1.0, lengths)
            return dataclasses.replace(tr, resampled=full(1.0), coarse_grid_scale=full(g))
        sc = StateScaling(self.model.layout, s)
        if initial is not None:
            initial = initial.replace(
                mean=sc.to_working(initial.mean), cov=sc.cov_to_working(initial.cov),
                bias_gain=None if initial.bias_gain is None else
                sc.rows_to_working(initial.bias_gain))
        tr = self._passes(masks, progress, initial, keep_cov, s, lengths)
        return dataclasses.replace(
            tr, mean=sc.to_input(tr.mean), std=sc.std_to_input(tr.std),
            candidates=sc.to_input(tr.candidates),
            cov=None if tr.cov is None else sc.cov_to_input(tr.cov),
            filter_std=None if tr.filter_std is None else sc.std_to_input(tr.filter_std),
            resampled=full(s), coarse_grid_scale=full(g))

    def _passes(self, masks: Tensor, progress, initial: HypothesisSet | None, keep_cov: bool,
                s: float, lengths: Tensor) -> SilhouetteTrack:
        """Tracks masks (B, T, H, W) of ``lengths`` (B,) frames resampled by ``s``: one pass,
        or (``offline``) a forward pass, a backward one from each sequence's belief after its
        last frame, and the two combined (:mod:`torchhand.offline`)."""
        T = masks.shape[1]
        if not self.config.offline or T < 2:
            return self._track(masks, self._workers, progress, initial, keep_cov, s)[0]
        total = 2 * T - 1  # the progress counts both passes' frames

        def counted(done: int):
            return None if progress is None else (lambda t, _T: progress(done + t, total))

        last = lengths - 1  # (B,) each sequence's last frame
        fwd, end = self._track(masks, self._workers, counted(0), initial, keep_cov, s,
                               keep_at=last)
        layout = self.model.layout
        taper = fwd.finger_taper.gather(1, last[:, None])[:, 0]
        bwd, _ = self._track(reversed_frames(masks, lengths), self._workers, counted(T),
                             reverse_belief(end, layout), keep_cov, s, taper=taper)
        bwd = reverse_track(bwd, layout, lengths)
        if self._relabelling is not None:
            # the backward pass starts from the forward pass's filter after its last frame;
            # it is reported in the labelling that frame is reported in (its shape's)
            at_end = fwd.relabelled.gather(1, last[:, None])  # (B, 1)
            bwd = relabel(bwd, at_end.expand_as(bwd.relabelled), self._relabelling)
        return combine_passes(fwd, bwd, layout, lengths)

    def _hand_sizes(self, masks: Tensor) -> Tensor:
        """(B,) float64 each sequence's hand size (:func:`~torchhand.resample.hand_size`) on
        its first frame that shows something (of the first 8; NaN where none does)."""
        B, T = masks.shape[:2]
        sizes = np.full(B, np.nan)
        if self.config.resample_beyond <= 1 and self.config.finer_grid_beyond <= 1:
            return torch.from_numpy(sizes)
        for t in range(min(T, 8)):
            todo = np.flatnonzero(~np.isfinite(sizes))
            if todo.size == 0:
                break
            sizes[todo] = hand_sizes(as_mask_batch(masks[torch.from_numpy(todo), t]))
        return torch.from_numpy(sizes)

    def _matcher_for(self, g: float) -> CoarseMatcher:
        """The coarse matcher on a grid of scale ``g`` (one per grid, kept)."""
        if g not in self._matchers:
            self._matchers[g] = CoarseMatcher(self.model, dataclasses.replace(
                self.config.coarse, grid_scale=g))
        return self._matchers[g]

    def _sizing(self, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s (B,), g (B,)) for hands of sizes (B,) (px; NaN: not seen): the masks'
        resampling factors and the coarse grid's scales (``PipelineConfig.resample_beyond``,
        ``finer_grid_beyond``). A finer grid's blocks span about as many of the hand's pixels
        as the configured ones at the tuned size (a whole number of pixels, at least one)."""
        cfg = self.config
        g0, tuned = cfg.coarse.grid_scale, cfg.working_size_px
        if self.model.camera.kind == "orthographic":
            return np.ones_like(size), np.full_like(size, g0)
        s = resample_factors(size, tuned, cfg.resample_beyond)
        if self.model.camera.is_perspective:  # its focal length and centre are the input's px
            s = np.ones_like(size)
        with np.errstate(invalid="ignore"):
            small = (s == 1) & (size * cfg.finer_grid_beyond < tuned) \
                if cfg.finer_grid_beyond > 1 else np.zeros(size.shape, bool)
            block = np.maximum(1, np.round(np.nan_to_num(size) / (g0 * tuned)))
        return s, np.where(small, np.maximum(1 / block, g0), g0)

    def close(self) -> None:
        """Stops the feature worker processes (also done at exit)."""
        if self._workers is not None:
            self._workers.close()
            self._workers = None

    def __enter__(self) -> "SilhouetteTracker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _track(self, masks: Tensor, workers: FeatureWorkers, progress, hs: HypothesisSet | None,
               keep_cov: bool, s: float, taper: Tensor | None = None,
               keep_at: Tensor | None = None) -> tuple[SilhouetteTrack, HypothesisSet]:
        """Tracks masks (B, T, H, W) resampled by ``s`` (estimates in the resampled pixels)
        from the belief ``hs`` (None: the first-frame search) and the fingers' ``taper`` (B,)
        (None: the file's); returns the track and the hypotheses after frame ``keep_at`` (B,)
        of each sequence (None: after the last)."""
        B, T = masks.shape[:2]

        def frame(t: int) -> Tensor:  # (B, H', W') frame t as the pipeline sees it
            if s == 1:
                return masks[:, t]
            return torch.from_numpy(resample_masks(as_mask_batch(masks[:, t]), s))

        cfg = self.config
        dtype = getattr(torch, cfg.dtype)
        g = torch.Generator().manual_seed(cfg.seed)
        secs = {"features": 0.0, "coarse": 0.0, "filter": 0.0}
        out = {k: [] for k in ("mean", "std", "live", "sp", "rej", "cand", "energy", "rows",
                               "fingers", "cov", "own", "fscale", "wratio", "cenergy",
                               "taper")}
        ratios: list[Tensor] = []  # (B, F) per frame: protrusion widths over the model's
        fscale = None  # (B,) the fingers' thickness over the model's, once seen
        thin = torch.zeros(B, dtype=torch.bool)  # sequences adapting (adapt_thin_fingers_below)
        taper = None if not cfg.adapt_finger_taper else (  # (B,)
            torch.zeros(B, dtype=dtype) if taper is None else taper.to(dtype))
        wait = torch.zeros(B, dtype=torch.long)  # frames until a sequence may be re-searched
        # a frame's features depend on its masks alone: the workers extract the next frame's
        # while this process tracks the current one
        now = frame(0)
        pending = workers.submit(now)
        carried = None  # the last frame's kept candidates, and its best hypothesis' estimate
        hs = self._with_bias_gain(hs)
        kept = None  # (keep_at) the hypotheses after each sequence's frame keep_at
        for t in range(T):
            t0 = time.perf_counter()
            pm = None  # the most probable hypothesis' prediction, on a tracked frame
            feats = pending.result()
            if t + 1 < T:
                nxt = frame(t + 1)
                pending = workers.submit(nxt)
            mask_t = cut_forearm(now, feats) if cfg.cut_forearm else now
            t1 = time.perf_counter()
            # the finger radii this frame's fit draws: the coarse energy takes them per link;
            # the outline update takes the two factors apart (its dp_df is per unit of fscale)
            link = None if taper is None else self.model.finger_taper(taper)  # (B, S)
            radii = fscale if link is None else link * (1 if fscale is None else fscale[:, None])
            target = self.matcher.target(mask_t, dtype).with_finger_scale(radii)
            if hs is None:
                res = self.initialise(feats, target, g, dtype)
                hs = self._with_bias_gain(self._initial_set(res))
            else:
                hs = self.filter.predict(hs)
                b = hs.best
                pm = hs.mean[torch.arange(B), b]
                pc = hs.cov[torch.arange(B), b]
                prior = SearchPrior(self.model, pm, pc, spread=cfg.coarse.spread,
                                    min_std=self.matcher.min_std)
                cand, lp = prior.draw(cfg.coarse.candidates, g)
                if cfg.track_carry and carried is not None:
                    moved = self._carry(carried, pm)
                    cand = torch.cat([cand[:, :1], moved, cand[:, 1:]], 1)
                    lp = torch.cat([lp[:, :1], prior.log_prob(moved), lp[:, 1:]], 1)
                res = self.matcher.select(cand, lp, target)
                if cfg.track_block_draws:
                    th = self.model.layout.theta
                    sd = pc[:, th, th].diagonal(dim1=-2, dim2=-1).sqrt() * cfg.coarse.spread
                    sd = sd.clamp(min=math.radians(cfg.coarse.min_angle_std_deg))
                    blk = block_search(self.matcher, res.x[:, :1], target,
                                       cfg.track_block_draws, g, rounds=1, std=sd,
                                       proposals=self._propose(res.x[:, :1], feats))
                    better = blk.energy[:, 0] < res.energy[:, 0]
                    res.x[:, 0] = torch.where(better[:, None], blk.x[:, 0], res.x[:, 0])
                    res.energy[:, 0] = torch.where(better, blk.energy[:, 0], res.energy[:, 0])
                if cfg.redetect_energy > 0:
                    # its own draws, the same whichever sequences are lost: a sequence's
                    # result does not depend on the others in its batch
                    g_re = torch.Generator().manual_seed(cfg.seed * 100_003 + t)
                    hs, res = self._redetect(hs, res, feats, target, g_re, dtype, secs, wait)
                if cfg.track_palm_turns:
                    turned = self._palm_turns(res.x[:, 0], feats, target, g,
                                              cfg.track_palm_turns)
                    res = merge(res, turned)
                if cfg.track_refine_steps or cfg.track_palm_turns:
                    res = self._refine_tracked(res, target,
                                               prior if cfg.track_refine_prior else None)
            res = res.first(cfg.kept_candidates)  # every frame reports as many
            if pm is not None and cfg.track_keep_predictions:
                res = self._keep_predictions(res, hs, target)
            t2 = time.perf_counter()
            sobs = SilhouetteObservations.build(self.model, self.table, feats, res.x[:, 0],
                                                cfg.observation)
            if cfg.inject_below_energy > 0 and t > 0:
                hs, injected = self._inject(hs, res.x[:, 0], res.energy[:, 0], target,
                                            cfg.inject_below_energy)
                secs["injected"] = secs.get("injected", 0) + int(injected.sum())
            start = res.x[:, 0] if cfg.start_at_coarse else None
            hs, info = self.filter.correct(hs, sobs.y, sobs.visible, sobs.std ** 2, start)
            if cfg.contour_std > 0:
                # samples beyond the saturation are dropped: maps of a window around each hand
                margin = int(math.ceil(cfg.contour_saturation)) + 3
                sd = SignedDistance(mask_t, dtype, margin=margin, workspace=self._sd_workspace)
                self._sd_workspace = sd.workspace  # kept: its memory is touched already
                hs = self._contour_update(hs, sd, start, secs, fscale, link)
            ratios = ratios[-(_WIDTH_WINDOW - 1):] + [sobs.width_ratio]
            widths = torch.cat(ratios, 1)  # (B, F · frames) NaN where a finger was not whole
            measured = torch.nanmedian(widths, dim=1).values  # (B,) NaN until one is
            if cfg.adapt_finger_thickness:  # for the next frame: this one's fit used the last
                fscale = scale_of_median(measured)
            elif cfg.adapt_thin_fingers_below > 0 and t + 1 >= cfg.adapt_thin_after_frames:
                thin |= torch.isfinite(measured) & (measured < cfg.adapt_thin_fingers_below)
                if bool(thin.any()):
                    fscale = torch.where(thin, scale_of_median(measured), 1.0)
            t3 = time.perf_counter()
            secs["features"] += t1 - t0
            secs["coarse"] += t2 - t1
            secs["filter"] += t3 - t2
            bi = hs.best
            ar = torch.arange(B)
            if taper is not None and (t + 1) % cfg.taper_every == 0:  # timed as features
                taper = self._taper_step(taper, feats, hs.mean[ar, bi], radii, mask_t.shape)
                secs["features"] += time.perf_counter() - t3
            m_b, c_b = self.filter.ekf.reported(hs.mean[ar, bi], hs.cov[ar, bi])
            out["own"].append(c_b.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt())
            out["fscale"].append(torch.ones(B, dtype=dtype) if fscale is None else fscale)
            out["wratio"].append(measured.to(dtype))
            out["taper"].append(torch.zeros(B, dtype=dtype) if taper is None else taper)
            if hs.bias_gain is not None and self._follows_repeating_errors:
                # the estimate as before; its covariance with the repeating errors' part
                M_b = hs.bias_gain[ar, bi]
                c_b = self.filter.ekf.reported(hs.mean[ar, bi], persistent_cov(
                    hs.cov[ar, bi], M_b, self._repeating_variances(M_b)))[1]
            if cfg.candidate_spread:  # the candidates that fit about as well (coarse/spread)
                c_b = cover(c_b, candidate_spread(m_b, res.x, res.energy,
                                                  cfg.coarse.temperature, self._fit_pose,
                                                  self.model.layout.theta, self._labels),
                            self._fit_pose)
            carried = (res.x, hs.mean[ar, bi])
            out["mean"].append(m_b)
            out["std"].append(c_b.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt())
            if keep_cov:
                out["cov"].append(c_b)
            out["live"].append(hs.n_live)
            out["sp"].append(info["spawned"])
            out["rej"].append(info["rejected"])
            out["cand"].append(res.x)
            out["energy"].append(res.energy[:, 0])
            out["cenergy"].append(res.energy)
            out["rows"].append(torch.isfinite(sobs.y).sum(-1))
            out["fingers"].append((sobs.match >= 0).sum(-1))
            # each sequence's hypotheses after its own last frame (copied only where one ends)
            if keep_at is not None and (ends := keep_at == t).any():
                kept = where_sequences(ends, hs, hs if kept is None else kept)
            if progress:
                progress(t + 1, T)
            if t + 1 < T:
                now = nxt
        st = lambda k: torch.stack(out[k], 1)  # noqa: E731
        track = SilhouetteTrack(st("mean"), st("std"), st("live"), st("sp"), st("rej"),
                                st("cand"), st("energy"), st("rows"), st("fingers"), secs,
                                st("cov") if keep_cov else None, st("own"), st("fscale"),
                                st("wratio"), candidate_energy=st("cenergy"),
                                finger_taper=st("taper"))
        if self._relabelling is not None:  # one labelling of the fingers from frame 0 on
            track = relabel(track, labelling_changes(track.mean, self._relabelling,
                                                     self.model.layout), self._relabelling)
        return track, hs if keep_at is None else kept

