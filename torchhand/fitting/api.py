"""``torchhand.fit``: tensors in, tensors out, for scripts and training pipelines.

Keypoints go through the multi-hypothesis constrained EKF directly (their first frame from the
palm landmarks, :mod:`.keypoints`); masks through the whole silhouette pipeline
(:class:`torchhand.track.SilhouetteTracker`). Either way the output is one
:class:`FitOutput` with the layout of the result files (:mod:`torchhand.io.results`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..core import check_shape
from ..io.config import FitConfig
from ..io.results import PARTIAL, PRUNED, REJECTED, SPAWNED, UNOBSERVED
from ..model.camera import camera_for
from ..model.hand import HandModel, load_model
from ..track import SilhouetteTracker
from ..tracker.hypotheses import MultiHypothesisEKF
from .keypoints import initial_from_keypoints, keypoint_observations, keypoint_rows

__all__ = ["FitOutput", "fit"]


@dataclass
class FitOutput:
    """Fitted sequences ``(B, T)``: the result-file arrays, batched, as tensors."""

    mean: Tensor  # (B, T, n)
    std: Tensor  # (B, T, n)
    keypoints: Tensor  # (B, T, K, 2) the fitted model's projected keypoints
    hypotheses: Tensor  # (B, T) int32 live hypotheses
    flags: Tensor  # (B, T) uint8, see torchhand.io.results
    names: tuple[str, ...]  # (n,)
    is_shape: Tensor  # (n,) bool
    keypoint_names: tuple[str, ...]  # (K,)
    model: str
    cov: Tensor | None = None  # (B, T, n, n) when asked for
    finger_scale: Tensor | None = None  # (B, T) silhouette fits: finger thickness / the model's
    finger_width_ratio: Tensor | None = None  # (B, T) silhouette fits: the fingers' widths seen
    # over the model's (NaN until a finger is seen whole; see SilhouetteTrack)
    finger_taper: Tensor | None = None  # (B, T) silhouette fits: how much the model's fingers
    # narrow from base to tip, read up to each frame (PipelineConfig.adapt_finger_taper)
    backward: Tensor | None = None  # (B, T) bool offline silhouette fits: the frames whose
    # pose the backward pass gave (PipelineConfig.offline)
    relabelled: Tensor | None = None  # (B, T) bool silhouette fits of a mirror-symmetric hand:
    # the frames reported in the other labelling of its fingers than the filter's, so that one
    # labelling runs through the sequence (PipelineConfig.continuous_labelling)
    resampled: Tensor | None = None  # (B,) silhouette fits: each sequence's masks' resampling
    # factor (large hands; PipelineConfig.resample_beyond)
    coarse_grid_scale: Tensor | None = None  # (B,) silhouette fits: the coarse grid's scale
    # (finer for small hands)
    focal_px: Tensor | None = None  # (B,) keypoint fits with focal_candidates_px: the focal
    # length each sequence kept (0: weak perspective)

    @property
    def shape(self) -> Tensor:
        """(B, S) the personalised shape: the last frame's estimate of the shape parameters."""
        return self.mean[:, -1, self.is_shape]

    def arrays(self, i: int, frames: int | None = None) -> dict[str, np.ndarray]:
        """Sequence ``i``'s first ``frames`` frames as the arrays of a result file."""
        T = self.mean.shape[1] if frames is None else frames
        out = {"mean": self.mean[i, :T], "std": self.std[i, :T], "keypoints": self.keypoints[i, :T],
               "hypotheses": self.hypotheses[i, :T], "flags": self.flags[i, :T]}
        out = {k: v.cpu().numpy() for k, v in out.items()}
        for k in ("cov", "finger_scale", "finger_width_ratio", "finger_taper", "backward",
                  "relabelled"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)[i, :T].cpu().numpy()
        for k in ("resampled", "coarse_grid_scale", "focal_px"):  # one number per sequence
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)[i].cpu().numpy()
        out["names"] = np.array(self.names)
        out["is_shape"] = self.is_shape.cpu().numpy()
        out["keypoint_names"] = np.array(self.keypoint_names)
        out["model"] = np.array(self.model)
        return out


def _as_tensor(v: Any, name: str, dtype=None) -> Tensor | None:
    if v is None:
        return None
    try:
        t = torch.as_tensor(np.asarray(v) if not isinstance(v, Tensor) else v)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name}: expected an array or tensor, got {type(v).__name__} ({e})") \
            from None
    return t if dtype is None else t.to(dtype)


def _batched(t: Tensor | None, spec: str, name: str) -> Tensor | None:
    """Add the batch dimension to a single sequence."""
    if t is not None and t.dim() == len(spec.split()) - 1:
        t = t.unsqueeze(0)
    if t is not None:
        check_shape(t, spec, name=name)
    return t


def fit(masks=None, keypoints=None, visible=None, *, model: str | HandModel = "two_finger",
        config: FitConfig | None = None, progress=None, lengths=None) -> FitOutput:
    """Fit pose and individual shape to B sequences.

    Args:
        masks: (B, T, H, W) or (T, H, W) silhouettes, or None: bool or 0/1, uint8 grey
            levels 0-255 (the hand where > 127: also an anti-aliased edge) or floats in
            [0, 1] (a soft mask: the hand where > 0.5).
        keypoints: (B, T, K, 2) or (T, K, 2) image keypoints (px) in the model's keypoint
            order (``five_finger``: MediaPipe's 21 landmarks), or None. NaN = missing.
        visible: (B, T, K) or (T, K) bool, or None (every finite keypoint).
        model: a built-in model name, a model-file path, or a :class:`HandModel`.
        config: the settings (:class:`torchhand.io.config.FitConfig`); its ``model`` field is
            not used here.
        progress: optional ``(t, T)`` callback after each frame of the mask pipeline.
        lengths: (B,) each mask sequence's own frame count, the frames after it padding
            (None: all T). An offline fit's backward pass starts at each one's last frame,
            so a sequence gives over its frames what it gives alone.

    Returns:
        A :class:`FitOutput`. With keypoints the keypoint filter runs (masks are then not
        used); with masks only, the silhouette pipeline.
    """
    cfg = config or FitConfig()
    m = model if isinstance(model, HandModel) else load_model(model)
    dtype = getattr(torch, cfg.dtype)
    kp = _batched(_as_tensor(keypoints, "keypoints", dtype), "B T K 2", "keypoints")
    if kp is not None:
        vis = _batched(_as_tensor(visible, "visible", torch.bool), "B T K", "visible")
        if vis is None:
            vis = torch.ones(kp.shape[:-1], dtype=torch.bool)
        check_shape(vis, "B T K", name="visible", dims=dict(zip("BTK", kp.shape[:3])))
        if cfg.focal_candidates_px:
            return _fit_keypoints_focal(m, kp, vis, cfg)
        return _fit_keypoints(m, kp, vis, cfg)
    mk = _batched(_as_tensor(masks, "masks"), "B T H W", "masks")
    if mk is None:
        raise ValueError("fit: expected masks and/or keypoints, got neither")
    if cfg.focal_candidates_px:
        raise ValueError("config.focal_candidates_px: keypoint input only (the silhouette "
                         "energies do not tell the focal lengths apart); expected focal_px for "
                         "masks")
    return _fit_masks(m, mk, cfg, progress, lengths)


def _flags(spawned, rejected, pruned, unobserved, partial) -> Tensor:
    f = torch.zeros(spawned.shape, dtype=torch.uint8)
    for bit, on in ((SPAWNED, spawned > 0), (REJECTED, rejected > 0), (PRUNED, pruned > 0),
                    (UNOBSERVED, unobserved), (PARTIAL, partial)):
        f |= on.to(torch.uint8) * bit
    return f


def _output(m: HandModel, mean, std, cov, hyp, flags) -> FitOutput:
    B, T, n = mean.shape
    kp2 = m.keypoints_2d(mean.reshape(B * T, n)).reshape(B, T, -1, 2)
    L = m.layout
    is_shape = torch.zeros(n, dtype=torch.bool)
    is_shape[L.shape] = True
    return FitOutput(mean, std, kp2, hyp.to(torch.int32), flags, tuple(L.names), is_shape,
                     tuple(m.keypoint_names), m.name, cov)


def _fit_keypoints(m: HandModel, kp: Tensor, vis: Tensor, cfg: FitConfig) -> FitOutput:
    B = kp.shape[0]
    # A lone sequence is filtered beside a copy of itself: BLAS rounds a batch of one (gemv)
    # differently from a batch (gemm), and a sequence's numbers must not depend on its batch
    # (a resumed or sharded fit equals an uninterrupted one bit for bit).
    if B == 1:
        kp, vis = kp.expand(2, *kp.shape[1:]), vis.expand(2, *vis.shape[1:])
    vis = vis & torch.isfinite(kp).all(-1)
    y, v = keypoint_observations(m, kp, vis)
    mean0, cov0, start0 = initial_from_keypoints(m, kp[:, 0], vis[:, 0], y[:, 0], v[:, 0],
                                                 cfg.keypoints)
    track = MultiHypothesisEKF(m, cfg.keypoints, keypoint_rows(m)).run(
        y, mean0, cov0, v, keep_cov=cfg.save_cov, start0=start0)
    seen = vis.sum(-1)
    flags = _flags(track.spawned, track.rejected, track.pruned, seen == 0,
                   (seen > 0) & (seen < vis.shape[-1]))
    out = _output(m, track.mean, track.std, track.cov if cfg.save_cov else None, track.n_live,
                  flags)
    if B == 1:
        for k in ("mean", "std", "keypoints", "hypotheses", "flags", "cov"):
            if getattr(out, k) is not None:
                setattr(out, k, getattr(out, k)[:1].clone())
    return out


def _fit_keypoints_focal(m: HandModel, kp: Tensor, vis: Tensor, cfg: FitConfig) -> FitOutput:
    """:func:`_fit_keypoints` under each of ``cfg.focal_candidates_px``; each sequence keeps
    the fit whose projected keypoints lie nearest its own (RMS over the visible ones from frame
    10 on, or the second half of a shorter sequence). A sequence's choice and result do not
    depend on the others: each candidate's fit is batched as any fit is."""
    T = kp.shape[1]
    first = min(10, T // 2)
    seen = (vis & torch.isfinite(kp).all(-1))[:, first:]
    fits, cost = [], []
    for f in cfg.focal_candidates_px:
        out = _fit_keypoints(m.with_camera(camera_for(f, cfg.principal_point)), kp, vis, cfg)
        d2 = (out.keypoints[:, first:].double() - kp[:, first:].double()).pow(2).sum(-1)
        c = torch.where(seen, d2, 0.0).sum((1, 2)) / seen.sum((1, 2)).clamp(min=1)
        fits.append(out)
        cost.append(torch.where(torch.isfinite(c), c, math.inf))
    pick = torch.stack(cost).argmin(0)  # (B,) the first of equal ones
    out = fits[0]
    for k in ("mean", "std", "keypoints", "hypotheses", "flags", "cov"):
        if getattr(out, k) is not None:
            v = torch.stack([getattr(o, k) for o in fits])  # (C, B, ...)
            setattr(out, k, v[pick, torch.arange(len(pick))])
    out.focal_px = torch.tensor(cfg.focal_candidates_px, dtype=torch.float64)[pick]
    return out


def _fit_masks(m: HandModel, masks: Tensor, cfg: FitConfig, progress, lengths=None
               ) -> FitOutput:
    tracker = SilhouetteTracker(m, cfg.silhouettes)
    tr = tracker.track(masks, progress=progress, keep_cov=cfg.save_cov, lengths=lengths)
    n_fingers = len(m.spec.fingers)
    flags = _flags(tr.spawned, tr.rejected, torch.zeros_like(tr.spawned), tr.observed_rows == 0,
                   (tr.observed_rows > 0) & (tr.fingers_seen < n_fingers))
    dtype = getattr(torch, cfg.dtype)
    out = _output(tracker.model, tr.mean.to(dtype), tr.std.to(dtype),
                  None if tr.cov is None else tr.cov.to(dtype), tr.n_live, flags)
    out.finger_scale = tr.finger_scale.to(dtype)
    out.finger_width_ratio = tr.finger_width_ratio.to(dtype)
    out.finger_taper = tr.finger_taper.to(dtype)
    out.backward = tr.backward
    out.relabelled = tr.relabelled
    out.resampled, out.coarse_grid_scale = tr.resampled, tr.coarse_grid_scale
    return out
