"""A data set of sequence files → one result file per sequence, resumable.

The sequences are put in name order and cut into fixed chunks of ``config.batch``; a chunk is
the unit of work (one batched fit) wherever it runs. After a chunk, each of its sequences'
files is written atomically, then ``summary.json``. A fit started again with the same
arguments skips every sequence whose file exists, so an interrupted fit (Ctrl-C, kill -9) loses
nothing finished (and removes the temporary file a kill mid-write left behind). A sequence
that cannot be read or fitted is recorded as failed in the summary with a one-line reason; the
others go on. Results do not depend on how sequences are
chunked (:func:`torchhand.fitting.fit` keeps a sequence's numbers independent of its batch), so
a resumed or sharded fit writes the same files as an uninterrupted one (bit for bit at the same
torch thread count; other thread counts move the last bits only).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch

from ..io.config import FitConfig, config_hash, dump_config, load_config
from ..io.inputs import InputError, Sequence, SequenceSource, discover
from ..io.results import read_summary, save_npz, write_summary
from ..model.camera import camera_for
from ..model.hand import load_model
from .api import fit

__all__ = ["SequenceResult", "check_result", "fit_chunk", "fit_dataset", "plan_chunks",
           "RESULT_INDEPENDENT", "THIN_FINGERS_BELOW"]

RESULT_INDEPENDENT = ("batch", "threads")
"""Config fields that change speed and memory, not results: a fit may resume with others."""

THIN_FINGERS_BELOW = 0.9
"""a silhouette fit whose last ``finger_width_ratio`` is below this gets a warning (summary
and stderr). Silhouette experiment, 20 seeds per user, last frame: on the model's own masks
it reads 1.09 / 1.03 (median; none below), on the tapered hand drawn with the file's thickness
0.97 / 0.92 (4 of 40 below, their r13 fine), on fingers drawn 0.7× as thick 0.86 / 0.79 (37 of
40 below; median |r13 error| 9.6 px). Fingers drawn 1.35× as thick read 1.11 / 1.01 and are
not warned of: the tracked scale takes a thicker finger up wholly, the hand coming out
smaller within its length ranges, where a thinner one makes it larger than they allow."""


def check_result(arrays: dict[str, np.ndarray]) -> list[str]:
    """Warnings about one sequence's result arrays (empty: none)."""
    wr = arrays.get("finger_width_ratio")
    if wr is None or not len(wr) or not np.isfinite(wr[-1]) or wr[-1] >= THIN_FINGERS_BELOW:
        return []
    r = float(wr[-1])
    fs = arrays.get("finger_scale")
    used = np.flatnonzero(fs != 1) if fs is not None else np.zeros(0, dtype=int)
    # finger_scale[t] is what frame t + 1 uses; frames counted from 1
    adapted = (f" (it tracked with fingers {float(fs[-1]):.2f}x the file's from frame "
               f"{int(used[0]) + 2} of {len(fs)} on, which takes up part of that)"
               if len(used) else "")
    return [f"finger_width_ratio {r:.2f}: the fingers' widths read {r:.2f}x the model's at "
            f"the tracked scale, so the hand's fingers are thinner than the model file's for its "
            f"size, and its estimated size is likely too large (by up to {1 / r:.2f}x) with a "
            f"σ too small{adapted}; give the model file this hand's link thickness, or try "
            f"--set silhouettes.adapt_finger_thickness=true"]


@dataclass
class SequenceResult:
    """One sequence's outcome: its result arrays, or why it failed."""

    name: str
    source: str
    arrays: dict[str, np.ndarray] | None = None
    error: str | None = None
    seconds: float = 0.0
    frames: int = 0


def plan_chunks(sources: list[SequenceSource], batch: int) -> list[list[SequenceSource]]:
    """Fixed chunks of ``batch`` sources in name order."""
    srcs = sorted(sources, key=lambda s: s.name)
    return [srcs[i:i + batch] for i in range(0, len(srcs), batch)]


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}".rstrip(": ")


def _pad_keypoints(seqs: list[Sequence]) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (B, T_max, K, 2) NaN-padded and visibility (B, T_max, K) False-padded."""
    T = max(s.T for s in seqs)
    K = seqs[0].keypoints.shape[1]
    kp = np.full((len(seqs), T, K, 2), np.nan)
    vis = np.zeros((len(seqs), T, K), dtype=bool)
    for i, s in enumerate(seqs):
        kp[i, :s.T] = s.keypoints
        vis[i, :s.T] = s.visible if s.visible is not None else True
    return kp, vis


def _pad_masks(seqs: list[Sequence]) -> np.ndarray:
    T = max(s.T for s in seqs)
    out = np.zeros((len(seqs), T) + seqs[0].masks.shape[1:], dtype=np.uint8)
    for i, s in enumerate(seqs):
        out[i, :s.T] = s.masks
    return out


def _select(seq: Sequence, use: str) -> Sequence:
    """The input of ``seq`` to fit (``FitConfig.use``)."""
    if use == "masks":
        if seq.masks is None:
            raise InputError(f"{seq.source}: no masks (expected masks (T, H, W) with use=masks)")
        seq.keypoints = seq.visible = None
    elif use == "keypoints":
        if seq.keypoints is None:
            raise InputError(f"{seq.source}: no keypoints (expected keypoints (T, K, 2) with "
                             f"use=keypoints)")
        seq.masks = None
    return seq


def _fit_group(seqs: list[Sequence], config: FitConfig, model, progress=None
               ) -> list[SequenceResult]:
    t0 = time.perf_counter()
    if seqs[0].keypoints is not None:
        kp, vis = _pad_keypoints(seqs)
        out = fit(keypoints=kp, visible=vis, model=model, config=config)
    else:
        out = fit(masks=_pad_masks(seqs), model=model, config=config, progress=progress,
                  lengths=[s.T for s in seqs])
    dt = (time.perf_counter() - t0) / len(seqs)
    res = []
    for i, s in enumerate(seqs):
        arr = out.arrays(i, s.T)
        if not np.isfinite(arr["mean"]).all():
            res.append(SequenceResult(s.name, s.source, error="the estimate is not finite",
                                      seconds=dt, frames=s.T))
        else:
            res.append(SequenceResult(s.name, s.source, arr, seconds=dt, frames=s.T))
    return res


def fit_chunk(sources: list[SequenceSource], config: FitConfig, progress=None
              ) -> list[SequenceResult]:
    """Load and fit one chunk (the unit of work of every engine), in ``sources`` order.

    ``progress``: optional ``(t, T)`` callback per frame of the mask pipeline (a long chunk).

    Keypoint sequences are fitted together, mask sequences together per frame size (padded
    to the longest; an offline fit's backward pass starts at each one's own last frame); a group
    whose batched fit raises is fitted one sequence at a time, so one bad sequence fails alone.
    """
    threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        return _fit_chunk(sources, config, progress)
    finally:  # the caller's thread count is its own
        torch.set_num_threads(threads)


def _fit_chunk(sources: list[SequenceSource], config: FitConfig, progress
               ) -> list[SequenceResult]:
    model = load_model(config.model)
    K = len(model.keypoint_names)
    results: dict[str, SequenceResult] = {}
    groups: dict[tuple, list[Sequence]] = {}
    for src in sources:
        try:
            seq = _select(src.load(), config.use)
            if seq.keypoints is not None and seq.keypoints.shape[1] != K:
                raise InputError(f"{src.path}: keypoints has {seq.keypoints.shape[1]} per frame; "
                                 f"expected {K} for model {model.name!r}")
            key = ("keypoints",) if seq.keypoints is not None else ("masks",) + seq.masks.shape[1:]
            groups.setdefault(key, []).append(seq)
        except Exception as e:  # noqa: BLE001 — a sequence that cannot be read fails alone
            results[src.name] = SequenceResult(src.name, str(src.path), error=_one_line(e))
    for key, seqs in groups.items():
        try:
            seen = _with_camera(model, config, key)
        except InputError as e:  # keypoints without a principal point: these fail, not all
            for s in seqs:
                results[s.name] = SequenceResult(s.name, s.source, error=_one_line(e),
                                                 frames=s.T)
            continue
        try:
            for r in _fit_group(seqs, config, seen, progress):
                results[r.name] = r
        except Exception:  # noqa: BLE001 — find the sequence that breaks the batch
            for s in seqs:
                try:
                    results[s.name] = _fit_group([s], config, seen)[0]
                except Exception as e:  # noqa: BLE001
                    results[s.name] = SequenceResult(s.name, s.source, error=_one_line(e),
                                                     frames=s.T)
    return [results[s.name] for s in sources]


def _with_camera(model, config: FitConfig, key: tuple):
    """``model`` seen through ``config``'s pinhole camera (if it has one) for a group of
    sequences (``key``: ``("keypoints",)`` or ``("masks", H, W)``). With
    ``focal_candidates_px`` the fit itself tries each camera (keypoints only)."""
    if config.focal_candidates_px:
        if key[0] == "masks":
            raise InputError("focal_candidates_px is for keypoint input (the silhouette "
                             "energies do not tell the focal lengths apart); expected focal_px "
                             "for masks")
        return model
    if not config.focal_px:
        return model
    pp = config.principal_point
    if pp is None:
        if key[0] != "masks":
            raise InputError("focal_px is set but principal_point is not: keypoint input has no "
                             "image size to take its centre from; expected principal_point: "
                             "[x, y]")
        pp = ((key[2] - 1) / 2, (key[1] - 1) / 2)
    return model.with_camera(camera_for(config.focal_px, pp))


@dataclass
class _Progress:
    """Sequences done, frames per second and time left, on stderr (``tqdm``)."""

    total: int
    quiet: bool = False
    frames: int = 0
    t0: float = field(default_factory=time.perf_counter)

    def __post_init__(self):
        self.bar = None
        if not self.quiet and self.total:
            from tqdm import tqdm
            self.bar = tqdm(total=self.total, unit="seq", dynamic_ncols=True, smoothing=0.1)

    def frame(self, t: int, T: int):
        """Within a chunk of the mask pipeline: which frame it is on."""
        if self.bar is not None:
            self.bar.set_postfix_str(f"chunk at frame {t}/{T}")

    def update(self, results: list[SequenceResult]):
        self.frames += sum(r.frames for r in results)
        if self.bar is not None:
            fps = self.frames / max(time.perf_counter() - self.t0, 1e-9)
            failed = sum(r.error is not None for r in results)
            self.bar.set_postfix_str(f"{fps:,.0f} frames/s" + (f", {failed} failed" if failed
                                                              else ""), refresh=False)
            self.bar.update(len(results))

    def warn(self, name: str, warnings: list[str]):
        """Each warning on stderr, above the bar."""
        for w in warnings:
            msg = f"warning: {name}: {w}"
            if self.bar is not None:
                self.bar.write(msg, file=sys.stderr)
            elif not self.quiet:
                print(msg, file=sys.stderr)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _reconcile(out: Path, summary: dict, sources: list[SequenceSource]) -> set[str]:
    """Mark every sequence whose result file exists as done (a file is complete: writes are
    atomic), even where the summary missed it (a kill between the two writes); returns them."""
    done = {s.name for s in sources if (out / f"{s.name}.npz").exists()}
    for s in sources:
        entry = summary["sequences"].get(s.name, {})
        if s.name in done and entry.get("status") != "done":
            summary["sequences"][s.name] = {"status": "done", "source": str(s.path)}
    return done


def fit_dataset(inputs: Iterable[str | Path], out: str | Path, config: FitConfig | None = None,
                *, engine: str = "local", address: str | None = None, workers: int | None = None,
                quiet: bool = True, on_chunk: Callable[[list[SequenceResult]], None] | None = None
                ) -> dict:
    """Fit every sequence of ``inputs`` into ``out``; returns the summary.

    Args:
        inputs: video files, PNG-mask folders, ``.npz`` files or data-set folders.
        out: the result folder (created). If it holds results of the same config, the fit
            resumes; results of another config are an error (use another folder).
        config: the settings (default: :class:`FitConfig`).
        engine: ``"local"`` (this process) or ``"ray"`` (chunks as Ray tasks).
        address: a running Ray cluster to join (``engine="ray"``); None starts a local one.
        workers: CPUs of a local Ray cluster (None: all).
        quiet: no progress bar.
        on_chunk: called with each chunk's results after they are written.
    """
    from .engines import run_chunks

    cfg = config or FitConfig()
    out = Path(out)
    sources = discover(inputs)
    h = config_hash(cfg, exclude=RESULT_INDEPENDENT)
    if (out / "config.yaml").exists():  # the config written with the results decides
        old = config_hash(load_config(out / "config.yaml"), exclude=RESULT_INDEPENDENT)
        if old != h:
            raise ValueError(f"{out}: holds results of another config (hash {old}, this one "
                             f"{h}; see its config.yaml); expected the same config to resume, "
                             f"or a new --out folder")
    out.mkdir(parents=True, exist_ok=True)
    # a fit killed mid-write (kill -9) leaves its hidden temporary behind; a folder has one fit
    # at a time, so any found now is such a leftover
    for stale in out.glob(".*.tmp"):
        stale.unlink(missing_ok=True)
    summary = read_summary(out)
    dump_config(cfg, out / "config.yaml")
    summary.update({"format": 1, "model": load_model(cfg.model).name, "config_hash": h})
    summary.setdefault("sequences", {})
    done = _reconcile(out, summary, sources)
    chunks = [[s for s in c if s.name not in done] for c in plan_chunks(sources, cfg.batch)]
    chunks = [c for c in chunks if c]
    write_summary(out, summary)
    bar = _Progress(sum(map(len, chunks)), quiet)
    try:
        for results in run_chunks(chunks, cfg, engine=engine, address=address, workers=workers,
                                  progress=bar.frame):
            for r in results:
                if r.arrays is not None:
                    save_npz(out / f"{r.name}.npz", **r.arrays)
                    summary["sequences"][r.name] = {"status": "done", "frames": r.frames,
                                                    "seconds": round(r.seconds, 4),
                                                    "source": r.source}
                    if warns := check_result(r.arrays):
                        summary["sequences"][r.name]["warnings"] = warns
                        bar.warn(r.name, warns)
                else:
                    summary["sequences"][r.name] = {"status": "failed", "error": r.error,
                                                    "frames": r.frames, "source": r.source}
            write_summary(out, summary)
            bar.update(results)
            if on_chunk:
                on_chunk(results)
    finally:  # interrupted too: the summary lists every file written so far
        _reconcile(out, summary, sources)
        write_summary(out, summary)
        bar.close()
    summary = read_summary(out)
    summary["wall_s"] = time.perf_counter() - bar.t0
    summary["fitted_now"] = bar.total
    summary["skipped"] = len(done)
    if bar.frames:
        summary["frames_per_s"] = bar.frames / max(summary["wall_s"], 1e-9)
    else:
        summary["frames_per_s"] = math.nan
    return summary
