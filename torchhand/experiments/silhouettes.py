"""Tracking from silhouettes (digest §2, §6): masks rendered by an independent renderer.

For each model and user, ``seeds`` sequences of smooth synthetic motion are rendered to
240×320 masks by OpenCV polygon filling (:mod:`torchhand.synth.silhouettes`, not the soft
rasteriser the tracker uses), with ragged ±1 px edges and a few frames per sequence where one
finger is hidden. The tracker starts from the model file's rough shape and no pose. With
``look`` the masks show a hand the model's primitives do not match (tapered fingers, a rounded
palm, a forearm: :mod:`torchhand.synth.tapered`; spheroid links, a superellipsoid palm, a
blurred edge and specks: :mod:`torchhand.synth.ellipsoids`; swept-sphere fingers with
knuckles, webbing between them, a trapezoid palm and a wrist: :mod:`torchhand.synth.organic`).

View: the palm is turned ``yaw_deg`` about the finger direction (a three-quarter view). Facing
the camera squarely, finger flexion happens purely in depth and a silhouette shows it only by
foreshortening.

Metrics per model and user (frames are 1-based in the names, as in the paper):
    ``joint_rmse_deg``         all joint angles, frames 20..T, each sequence against the
                               labelling of its truth it is nearer to where the model has an
                               image symmetry (two_finger: the two fingers swap under a
                               reflection in depth, and the silhouette is the same pixel for
                               pixel); ``joint_rmse_deg_labelled`` against the truth as
                               labelled, ``mirror_labelled_fraction`` how many swapped;
    ``r13_abs_err_median_px``  median over seeds of |r13 error| at the last frame;
    ``r13_coverage_2sigma``    fraction of seeds with the true r13 within ±2σ there;
                               ``r13_coverage_2sigma_filter`` with the filter's own σ
                               (without ``persistent_outline_px``'s part);
    ``joint_coverage_2sigma``  fraction of joint angles within ±2σ of the truth, frames
                               20..T (``_filter``: with the filter's own σ);
    ``joint_coverage_by_k``    the same within ±kσ for k in :data:`COVERAGE_K` (a
                               calibration curve; a normal error gives erf(k/√2));
    ``candidate_recall``       fraction of frames whose true pose is among the kept coarse
                               candidates, within 10° on every joint (in the sequence's
                               labelling); ``candidate_recall_either_labelling`` where a
                               candidate may match either labelling of the frame's truth
                               (they give the same silhouette, so the coarse stage cannot
                               tell them apart); ``candidate_recall_by_deg`` the
                               same within each of :data:`RECALL_DEG` (a miss by 12° is a
                               pose the model's shape fits as well, one by 40° a lost track);
    ``palm_orientation_err_median_deg``  median over seeds and frames 20..T of the palm's
                               rotation error, its image scale left out (in the sequence's
                               labelling): how far a hand the model's box does not fit was
                               turned;
    ``palm_corner_last_frame_median``  where the tracker estimates the palm's corner cut
                               (``PipelineConfig.palm_corner``), its median at the last frame
                               (the model's own masks draw box palms: 0);
    ``relabelled_frame_fraction``  frames reported in the other labelling of the fingers than
                               the filter's most probable hypothesis, so that each sequence
                               keeps one (``PipelineConfig.continuous_labelling``);
                               ``relabelled_sequence_fraction`` sequences with any.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import Tensor

from ..core import wrap_angle
from ..model.camera import camera_for
from ..model.hand import load_model
from ..model.symmetry import mirror_symmetry
from ..synth import (EllipsoidHand, Motion, OrganicHand, TaperedHand, pick_occlusions,
                     render_ellipsoid_masks, render_masks, render_organic_masks,
                     render_tapered_masks, synthesize_motion)
from ..synth.rotation import axis_angle_to_quat, quat_mul
from ..track import PipelineConfig, SilhouetteTracker
from .paper import USERS

__all__ = ["COVERAGE_K", "RECALL_DEG", "SilhouetteExperiment", "experiment_motion",
           "run_silhouette_experiment", "users_for"]

# the looks the masks may show instead of the model's primitives, and their renderers
_LOOKS = {TaperedHand: render_tapered_masks, EllipsoidHand: render_ellipsoid_masks,
          OrganicHand: render_organic_masks}


def users_for(model) -> dict[str, tuple[float, ...]]:
    """The paper's two users for two_finger; for other models two sizes of the rough shape.
    Their palms are boxes: the corner cut, where the model estimates it, is left out (0)."""
    if model.name == "two_finger":
        return dict(USERS)
    L = model.layout
    r = model.rough_shape()[: L.palm.stop - L.r.start]
    return {"small": tuple((r * 0.93).tolist()), "large": tuple((r * 1.07).tolist())}


@dataclass(frozen=True)
class SilhouetteExperiment:
    seeds: int = 100
    frames: int = 55
    models: tuple[str, ...] = ("two_finger", "five_finger")
    height: int = 240
    width: int = 320
    yaw_deg: float = 45.0
    scale: float = 0.8
    image_scale: float = 1.0
    """the image and the hand scaled together by this: masks ``height·R × width·R``, the
    hand's image scale, wrist and drift × R (hands of other sizes in pixels; see
    ``PipelineConfig.resample_beyond`` and ``finer_grid_beyond``)."""
    motion_speed: float = 1.0
    """the joints' sweeps and the palm's wobble this many times as fast (their cycles per
    sequence × this): larger motion between frames."""
    quarter_turns: int = 0
    """the masks turned this many quarter turns counter-clockwise in the image plane (the
    camera rolled about its axis: joint angles and shape unchanged, the hand pointing another
    way)."""
    hidden_frames: int = 3
    flexion_fraction: float = 1 / 3
    """each flexion joint sweeps from straight over this fraction of its range (0-30° of
    0-90°): the fingers stay visible, except in the ``hidden_frames`` where one is hidden.
    1 sweeps limit to limit, which curls the fingers onto the palm half the time."""
    seed: int = 0
    look: TaperedHand | EllipsoidHand | OrganicHand | None = None
    """None: the primary renderer (the model's own primitives, filled by OpenCV); a
    :class:`~torchhand.synth.TaperedHand`: tapered fingers, a rounded palm and optionally a
    forearm (:func:`~torchhand.synth.render_tapered_masks`); an
    :class:`~torchhand.synth.EllipsoidHand`: spheroid links, a superellipsoid palm, a blurred
    edge and specks (:func:`~torchhand.synth.render_ellipsoid_masks`); an
    :class:`~torchhand.synth.OrganicHand`: swept-sphere fingers with knuckles and webbing, a
    trapezoid palm, a wrist stub (:func:`~torchhand.synth.render_organic_masks`, a renderer
    written without reading the others or the tracker). All three are hands the
    tracker's primitives do not match."""
    known_camera: bool = False
    """with a ``look`` seen through a pinhole (``focal_px``), track with that camera
    (:class:`~torchhand.model.Camera` ``"perspective"``, the masks' centre as its principal
    point) instead of weak perspective."""
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)

    def __post_init__(self):
        if isinstance(self.image_scale, bool) or not isinstance(self.image_scale, (int, float)) \
                or not 0 < self.image_scale < math.inf:
            raise ValueError(f"SilhouetteExperiment.image_scale: expected a number > 0, got "
                             f"{self.image_scale!r}")
        v = self.motion_speed
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
            raise ValueError(f"SilhouetteExperiment.motion_speed: expected a number > 0, got "
                             f"{v!r}")
        h = self.hidden_frames
        if isinstance(h, bool) or not isinstance(h, int) or not 0 <= h <= self.frames:
            raise ValueError(f"SilhouetteExperiment.hidden_frames: expected an int in 0..frames "
                             f"= 0..{self.frames}, got {h!r}")
        if self.look is not None and type(self.look) not in _LOOKS:  # one renderer per kind
            raise TypeError(f"SilhouetteExperiment.look: expected None, a TaperedHand, an "
                            f"EllipsoidHand or an OrganicHand, got {type(self.look).__name__}")
        if self.known_camera and not getattr(self.look, "focal_px", 0):
            raise ValueError("SilhouetteExperiment.known_camera: needs a look seen through a "
                             "pinhole camera (TaperedHand(focal_px=...)), got look="
                             f"{self.look!r}")
        if isinstance(self.quarter_turns, bool) or not isinstance(self.quarter_turns, int):
            raise ValueError(f"SilhouetteExperiment.quarter_turns: expected an int, got "
                             f"{self.quarter_turns!r}")


COVERAGE_K = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
"""the multiples of σ of ``joint_coverage_by_k``."""
RECALL_DEG = (5.0, 10.0, 15.0, 20.0)
"""the tolerances (deg, every joint) of ``candidate_recall_by_deg``."""


def _metrics(track, x, model, recall_deg: float = 10.0, corner: int | None = None) -> dict:
    """Metrics of B sequences; truth x (B, T, n). Where the model has an image symmetry (two
    labellings of the fingers give one silhouette, :mod:`torchhand.model.symmetry`), each
    sequence is scored against the labelling of its truth that its joint angles are nearer
    to, over frames 20..T, and that labelling is kept for every metric of the sequence."""
    L = model.layout
    first = min(19, x.shape[1] - 1)
    sym = mirror_symmetry(model)
    err = wrap_angle(track.mean[..., L.theta] - x[..., L.theta])
    sse = err[:, first:].pow(2).mean((1, 2))  # (B,)
    mirrored = torch.zeros_like(sse, dtype=torch.bool)
    labelled_rmse = float(torch.rad2deg(sse.mean().sqrt()))
    x_other = x  # the other labelling of each sequence's truth (itself without a symmetry)
    if sym is not None:
        xm = sym.apply(x)
        err_m = wrap_angle(track.mean[..., L.theta] - xm[..., L.theta])
        mirrored = err_m[:, first:].pow(2).mean((1, 2)) < sse
        x_other = torch.where(mirrored[:, None, None], x, xm)
        x = torch.where(mirrored[:, None, None], xm, x)
        err = torch.where(mirrored[:, None, None], err_m, err)
    i13 = L.index("r13")
    e13 = (track.mean[:, -1, i13] - x[:, -1, i13]).abs()
    own = getattr(track, "filter_std", None)
    own = track.std if own is None else own
    # joint angles within ±kσ over frames 20..T, in the sequence's labelling: (len(K),)
    e_j = err[:, first:].abs()
    ks = torch.tensor(COVERAGE_K, dtype=e_j.dtype).view(-1, 1, 1, 1)

    def coverage(std: Tensor) -> list[float]:
        return (e_j <= ks * std[:, first:, L.theta]).double().mean((1, 2, 3)).tolist()

    curve, curve_own = coverage(track.std), coverage(own)
    at2 = COVERAGE_K.index(2.0)
    cand = wrap_angle(track.candidates[..., L.theta] - x[:, :, None, L.theta])
    worst = cand.abs().amax(-1)  # (B, T, K) each candidate's worst joint
    nearest = worst.amin(-1)  # (B, T)
    within = nearest <= math.radians(recall_deg)
    by_deg = [float((nearest <= math.radians(d)).double().mean()) for d in RECALL_DEG]
    cand_o = wrap_angle(track.candidates[..., L.theta] - x_other[:, :, None, L.theta])
    within_either = torch.minimum(worst, cand_o.abs().amax(-1)).amin(-1) \
        <= math.radians(recall_deg)
    # the palm's rotation error, the scale |q|² left out, frames 20..T: for unit quaternions
    # of one sign, 4 atan2(|a - b|, |a + b|) (acos of their dot loses small angles in float32)
    qa, qb = track.mean[:, first:, L.q], x[:, first:, L.q].to(track.mean.dtype)
    qa, qb = qa / qa.norm(dim=-1, keepdim=True), qb / qb.norm(dim=-1, keepdim=True)
    qb = qb * torch.where((qa * qb).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    palm_err = torch.rad2deg(4 * torch.atan2((qa - qb).norm(dim=-1), (qa + qb).norm(dim=-1)))
    return {"joint_rmse_deg": float(torch.rad2deg(err[:, first:].pow(2).mean().sqrt())),
            "palm_orientation_err_median_deg": float(palm_err.median()),
            "joint_rmse_deg_labelled": labelled_rmse,
            "mirror_labelled_fraction": float(mirrored.double().mean()),
            "r13_abs_err_median_px": float(e13.median()),
            "r13_coverage_2sigma": float((e13 <= 2 * track.std[:, -1, i13]).double().mean()),
            "r13_coverage_2sigma_filter": float((e13 <= 2 * own[:, -1, i13]).double().mean()),
            "joint_coverage_2sigma": curve[at2],
            "joint_coverage_2sigma_filter": curve_own[at2],
            # within ±kσ for k in COVERAGE_K: a calibration curve (the normal's: erf(k/√2))
            "joint_coverage_by_k": curve,
            "joint_coverage_by_k_filter": curve_own,
            "candidate_recall": float(within.double().mean()),
            "candidate_recall_either_labelling": float(within_either.double().mean()),
            # within d degrees on every joint for d in RECALL_DEG: are the misses near ones
            "candidate_recall_by_deg": by_deg,
            "fingers_seen_per_frame": float(track.fingers_seen.double().mean()),
            "observed_rows_per_frame": float(track.observed_rows.double().mean()),
            # the palm's corner cut the tracker estimated (its state rc, column ``corner``)
            **({} if corner is None else {
                "palm_corner_last_frame_median": float(track.mean[:, -1, corner].median())}),
            **({} if (fs := getattr(track, "finger_scale", None)) is None else {
                # the fingers' thickness over the model's (adapt_finger_thickness; else 1)
                "finger_scale_last_frame_median": float(fs[:, -1].median())}),
            **({} if (tp := getattr(track, "finger_taper", None)) is None else {
                # how much the fingers narrow base -> tip, as read (adapt_finger_taper; else 0)
                "finger_taper_last_frame_median": float(tp[:, -1].median())}),
            **({} if (bk := getattr(track, "backward", None)) is None else {
                # offline fits: the share of frames whose pose the backward pass gave
                "backward_frame_fraction": float(bk.double().mean())}),
            **({} if (rl := getattr(track, "relabelled", None)) is None else {
                # the share of frames reported in the other labelling than the filter's
                # (continuous_labelling), and of sequences with any
                "relabelled_frame_fraction": float(rl.double().mean()),
                "relabelled_sequence_fraction": float(rl.any(1).double().mean())}),
            "finite": bool(torch.isfinite(track.mean).all())}


def experiment_motion(exp: SilhouetteExperiment) -> Motion:
    """The experiment's motion: the three-quarter view, fingers kept visible."""
    yaw = torch.tensor([0.0, math.radians(exp.yaw_deg), 0.0], dtype=torch.float64)
    base = quat_mul(torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64),
                    axis_angle_to_quat(yaw))
    R = exp.image_scale
    v = exp.motion_speed
    return Motion(scale=exp.scale * R, base_quat=tuple(base.tolist()),
                  wrist=(160.0 * R, 215.0 * R), wrist_drift_px=Motion.wrist_drift_px * R,
                  flexion_fraction=exp.flexion_fraction,
                  cycles=tuple(c * v for c in Motion.cycles),
                  rotation_cycles=tuple(c * v for c in Motion.rotation_cycles))


def run_silhouette_experiment(exp: SilhouetteExperiment = SilhouetteExperiment(),
                              progress=None) -> dict:
    out: dict = {}
    timing: dict = {}
    H, W = round(exp.height * exp.image_scale), round(exp.width * exp.image_scale)
    for mi, name in enumerate(exp.models):
        model = load_model(name)
        users = users_for(model)
        shapes = model.full_shape(torch.cat([
            torch.tensor(v, dtype=torch.float64).expand(exp.seeds, -1) for v in users.values()]))
        B = shapes.shape[0]
        g = torch.Generator().manual_seed(exp.seed + 100 * mi)
        x = synthesize_motion(model, shapes, exp.frames, g, experiment_motion(exp))
        hide = pick_occlusions(B, exp.frames, len(model.spec.fingers),
                               per_sequence=exp.hidden_frames, seed=exp.seed + 1)
        if exp.look is None:
            masks = render_masks(model, x, H, W, seed=exp.seed + 2, hide=hide)
        else:
            draw = _LOOKS[type(exp.look)]
            masks = draw(model, x, H, W, seed=exp.seed + 2, hide=hide, look=exp.look)
        if exp.quarter_turns % 4:
            masks = np.ascontiguousarray(np.rot90(masks, exp.quarter_turns, axes=(-2, -1)))
        seen = model
        if exp.known_camera:
            h, w = masks.shape[-2:]
            seen = model.with_camera(camera_for(exp.look.focal_px, ((w - 1) / 2, (h - 1) / 2)))
        tracker = SilhouetteTracker(seen, exp.pipeline)
        t0 = time.perf_counter()
        track = tracker.track(torch.from_numpy(masks), progress=(
            (lambda t, T, n=name: progress(f"{n}: frame {t}/{T}")) if progress else None))
        timing[name] = {"seconds": time.perf_counter() - t0, "stages": track.seconds,
                        "sequences": B, "frames": exp.frames}
        xf = x.to(track.mean.dtype)
        out[name] = {}
        for u, user in enumerate(users):
            sl = slice(u * exp.seeds, (u + 1) * exp.seeds)
            out[name][user] = _metrics(track.sequences(sl), xf[sl], model, corner=(
                tracker.model.layout.corner.start if tracker.model.estimates_corner else None))
    out["settings"] = {k: v for k, v in asdict(exp).items() if k != "pipeline"}
    out["settings"]["pipeline"] = asdict(exp.pipeline)
    out["settings"]["look_kind"] = None if exp.look is None else type(exp.look).__name__
    out["timing"] = timing
    return out
