"""Silhouettes (N, H, W) -> :class:`HandFeatures`: per-image OpenCV/NumPy work, batched output.

The per-image work is Python-bound (many small NumPy calls hold the GIL, so threads do not
help); :class:`FeatureWorkers` runs it in worker processes instead, and ahead of its use.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import warnings
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np
import torch

from .cleanup import as_mask_batch, clean_mask, refine_contour
from .lines import fit_line
from .palm import find_palm, find_wrist, fit_palm_sides
from .protrusions import Protrusion, find_protrusions
from .types import FeatureConfig, HandFeatures

__all__ = ["FeatureWorkers", "extract_features"]


def _rotate(u: np.ndarray, phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])


def _hand_direction(center: np.ndarray, fingers: list[Protrusion]) -> np.ndarray:
    """Unit wrist → fingers direction from the bearings of the finger bases seen from the palm
    centre: their mean, after dropping (from four fingers on) one that lies far off the median
    (a thumb low on the palm's side)."""
    vec = np.stack([f.base - center for f in fingers])
    vec /= np.linalg.norm(vec, axis=1, keepdims=True).clip(1e-9)
    u0 = vec.sum(0)
    if np.linalg.norm(u0) < 1e-6:
        u0 = vec[0]
    u0 /= np.linalg.norm(u0)
    ang = np.arctan2(vec @ np.array([-u0[1], u0[0]]), vec @ u0)
    dev = np.abs(ang - np.median(ang))
    if len(ang) >= 4 and dev.max() > math.radians(45):
        ang = np.delete(ang, dev.argmax())
    return _rotate(u0, float(ang.mean()))


def _palm_frame(clean, points, keep, c, r, u, top):
    """Wrist and palm sides for direction u."""
    wrist, wrist_conf, at_border = find_wrist(clean, c, r, u)
    lines, line_conf = fit_palm_sides(points, keep, c, r, u, wrist, top)
    return wrist, wrist_conf, at_border, lines, line_conf


def _one(mask: np.ndarray, cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray, dict]:
    """Features of one (H, W) uint8 0/1 mask as a dict of NumPy values (only what was seen)."""
    clean, contour, blur = clean_mask(mask, cfg.smooth_sigma, cfg.min_area)
    out: dict = {}
    if len(contour) == 0:
        return clean, contour.astype(np.float64), out
    points = refine_contour(blur, contour)
    palm = find_palm(clean, contour, cfg.palm_open_ratio)
    if palm is None:
        return clean, points, out
    found = find_protrusions(contour, points, palm, clean.shape, cfg.centreline_points,
                             cfg.peak_prominence)
    fingers = [f for f in found if not f.truncated and f.confidence >= cfg.min_confidence]
    if not fingers:
        return clean, points, out
    fingers = sorted(fingers, key=lambda f: -f.confidence)[: cfg.max_protrusions]
    c, r = palm.center, palm.radius
    u = _hand_direction(c, fingers)
    palm_conf = max(f.confidence for f in fingers)
    H, W = clean.shape
    border = (contour[:, 0] == 0) | (contour[:, 1] == 0) | (contour[:, 0] == W - 1) | \
        (contour[:, 1] == H - 1)
    keep = ~border  # the palm's share of the outline: all but the fingers above their bases
    for f in fingers:
        above = (points[f.index] - f.base) @ f.root_dir > -1.0
        keep[f.index[above]] = False
    top = max(float((f.base - c) @ u) for f in fingers)
    wrist, wrist_conf, at_border, lines, line_conf = _palm_frame(
        clean, points, keep, c, r, u, top)
    if (line_conf > 0).all():  # both palm sides seen: their mean direction is the hand's axis
        d = np.stack([np.cos(lines[:, 0]), np.sin(lines[:, 0])], 1)  # (side, xy)
        u1 = d.sum(0) / np.linalg.norm(d.sum(0))
        if d[0] @ d[1] > math.cos(math.radians(25)) and u1 @ u > math.cos(math.radians(30)):
            u = u1
            top = max(float((f.base - c) @ u) for f in fingers)
            wrist, wrist_conf, at_border, lines, line_conf = _palm_frame(
                clean, points, keep, c, r, u, top)
    wrist_side = border & (((contour - c) @ u) < 0)
    forearm = at_border or int(wrist_side.sum()) >= max(3, int(0.3 * r))
    v = np.array([u[1], -u[0]])
    bearing = [math.atan2((f.base - c) @ u, (f.base - c) @ v) for f in fingers]
    # sweep left → over the fingers → right; the cut is on the wrist side
    bearing = [(b + math.pi / 2) % (2 * math.pi) for b in bearing]
    fingers = [f for _, f in sorted(zip(bearing, fingers), key=lambda z: z[0])]
    out.update(fingers=fingers, center=c, radius=r, palm_conf=palm_conf, u=u, wrist=wrist,
               wrist_conf=wrist_conf * palm_conf, forearm=forearm, lines=lines,
               line_conf=line_conf * palm_conf)
    return clean, points, out


def _many(batch: np.ndarray, cfg: FeatureConfig) -> list[tuple]:
    """:func:`_one` of each (H, W) mask of ``batch`` (N, H, W), the cleaned masks bit-packed
    (what a worker process sends back)."""
    out = []
    for mask in batch:
        clean, points, f = _one(mask, cfg)
        out.append((np.packbits(clean > 0), points, f))
    return out


def _init_worker() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already


class FeatureWorkers:
    """Worker processes that extract the features of mask batches, ahead of their use.

    ``submit(masks)`` returns at once; ``.result()`` of what it returns is the
    :class:`HandFeatures` of ``masks``, equal to :func:`extract_features` (the images are
    split over the workers and put back in order). With one worker, or a batch smaller than
    ``min_batch``, the work is done in this process when the result is asked for.

    The workers are started on first use, by "spawn" (OpenCV is not fork-safe), so each
    imports torch once (~3 s); keep one instance for many batches. As with any spawned
    worker, the calling script needs the ``if __name__ == "__main__":`` guard (without it
    each worker runs the script's top level again, hence processes are opt-in:
    ``FeatureConfig.workers`` is 1 by default). Where the workers cannot start or die, the
    work goes on in this process, with a warning.

    Args:
        config: the feature settings.
        workers: processes (None: ``config.workers``; 0 there: one per CPU, at most 8).
        min_batch: smaller batches are not worth the transfer.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, config: FeatureConfig | None = None, workers: int | None = None,
                 min_batch: int = 16):
        self.config = FeatureConfig() if config is None else config
        n = self.config.workers if workers is None else workers
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"workers: expected an int >= 0 or None, got {n!r}")
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        self.workers = n or min(cpus or os.cpu_count() or 1, 8)
        self.min_batch = min_batch
        self._pool: ProcessPoolExecutor | None = None
        self._broken = False

    def submit(self, masks: object) -> "_Pending":
        batch = as_mask_batch(masks)
        N = batch.shape[0]
        if self._broken or self.workers <= 1 or N < max(self.min_batch, 2 * self.workers):
            return _Pending(batch, self, None)
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx,
                                             initializer=_init_worker)
        bounds = np.linspace(0, N, self.workers + 1).round().astype(int)
        try:
            parts = [self._pool.submit(_many, batch[a:b], self.config)
                     for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        except RuntimeError as err:  # a broken pool refuses work
            self._fail(err)
            return _Pending(batch, self, None)
        return _Pending(batch, self, parts)

    def _fail(self, err: BaseException) -> None:
        self._broken = True
        lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
        why = f"{type(err).__name__}: {lines[0] if lines else ''}"
        if "bootstrapping" in str(err):
            why = 'the calling script needs an `if __name__ == "__main__":` guard'
        warnings.warn(f"FeatureWorkers: the worker processes failed ({why}); extracting "
                      f"features in this process from now on", RuntimeWarning, stacklevel=3)
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> "FeatureWorkers":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Pending:
    """The features of one submitted batch: computed here, or gathered from the workers."""

    def __init__(self, batch: np.ndarray, owner: FeatureWorkers, parts: list[Future] | None):
        self.batch, self.owner, self.parts = batch, owner, parts

    def result(self) -> HandFeatures:
        cfg = self.owner.config
        per_image = None
        if self.parts is not None:
            try:
                per_image = [r for p in self.parts for r in p.result()]
            except BrokenProcessPool as err:  # a worker died (or could not start)
                self.owner._fail(err)
        if per_image is None:
            per_image = _many(self.batch, cfg)
        return _assemble(per_image, self.batch.shape, cfg)


def extract_features(masks: object, config: FeatureConfig | None = None) -> HandFeatures:
    """Hand features of N binary silhouettes, in this process (see :class:`FeatureWorkers`
    for worker processes).

    Args:
        masks: (N, H, W) NumPy array or torch tensor: bool, integer or float with values 0/1
            (uint8 may be 0/255).
        config: settings; default :class:`FeatureConfig()`.

    Returns:
        :class:`HandFeatures` with P = ``config.max_protrusions`` slots and
        L = ``config.centreline_points`` centreline samples.
    """
    cfg = FeatureConfig() if config is None else config
    if not isinstance(cfg, FeatureConfig):
        raise TypeError(f"config: expected a FeatureConfig, got {type(cfg).__name__}.")
    batch = as_mask_batch(masks)
    return _assemble(_many(batch, cfg), batch.shape, cfg)


def _assemble(per_image: list[tuple], shape: tuple[int, int, int],
              cfg: FeatureConfig) -> HandFeatures:
    """The batched :class:`HandFeatures` of the per-image results of :func:`_many`."""
    N, H, W = shape
    P, L = cfg.max_protrusions, cfg.centreline_points
    nan = np.nan
    tip = np.full((N, P, 2), nan)
    base = np.full((N, P, 2), nan)
    length = np.full((N, P), nan)
    width = np.full((N, P), nan)
    taper = np.full((N, P), nan)
    conf = np.zeros((N, P))
    valid = np.zeros((N, P), bool)
    line = np.full((N, P, L, 2), nan)
    center = np.full((N, 2), nan)
    radius = np.full(N, nan)
    palm_conf = np.zeros(N)
    direction = np.full((N, 2), nan)
    palm_lines = np.full((N, 2, 2), nan)
    palm_lines_conf = np.zeros((N, 2))
    wrist = np.full((N, 2), nan)
    wrist_conf = np.zeros(N)
    forearm = np.zeros(N, bool)
    cleaned = np.zeros((N, H, W), bool)
    contours = []
    for n in range(N):
        packed, contour, f = per_image[n]
        cleaned[n] = np.unpackbits(packed, count=H * W).reshape(H, W)
        contours.append(contour)
        if not f:
            continue
        for k, p in enumerate(f["fingers"]):
            tip[n, k], base[n, k], line[n, k] = p.tip, p.base, p.centreline
            length[n, k], width[n, k], conf[n, k] = p.length, p.width, p.confidence
            taper[n, k] = p.taper
            valid[n, k] = True
        center[n], radius[n], palm_conf[n] = f["center"], f["radius"], f["palm_conf"]
        direction[n] = f["u"]
        palm_lines[n], palm_lines_conf[n] = f["lines"], f["line_conf"]
        if f["wrist_conf"] > 0:
            wrist[n], wrist_conf[n] = f["wrist"], f["wrist_conf"]
        forearm[n] = f["forearm"]
    dt = cfg.dtype

    def T(a):
        return torch.as_tensor(a, dtype=dt) if a.dtype != np.bool_ else torch.as_tensor(a)

    cl_valid = torch.as_tensor(np.repeat(valid[:, :, None], L, axis=2))
    # the axes of all fingers at once (in float64, so a batch rounds like each image alone)
    alpha, rho, rms = (t.to(dt) for t in fit_line(torch.as_tensor(line), cl_valid.double()))
    cl = T(line)
    lines_valid = palm_lines_conf > 0
    return HandFeatures(
        valid=torch.as_tensor(valid), confidence=T(conf), tip=T(tip), base=T(base),
        length=T(length), width=T(width), taper=T(taper),
        axis=torch.stack([alpha, rho], -1), axis_rms=rms,
        centreline=cl, centreline_valid=cl_valid,
        palm_valid=torch.as_tensor(palm_conf > 0), palm_center=T(center), palm_radius=T(radius),
        palm_confidence=T(palm_conf), direction=T(direction),
        palm_lines=T(palm_lines), palm_lines_valid=torch.as_tensor(lines_valid),
        palm_lines_confidence=T(palm_lines_conf),
        wrist=T(wrist), wrist_valid=torch.as_tensor(wrist_conf > 0),
        wrist_confidence=T(wrist_conf), forearm=torch.as_tensor(forearm),
        masks=torch.as_tensor(cleaned), contours=contours)
