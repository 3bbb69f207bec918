"""Result files: one ``.npz`` per sequence and a ``summary.json`` per data set.

Files are written atomically (a temporary file in the same folder, then ``os.replace``), so a
reader — or a fit resumed after a kill — never sees half a file. The ``.npz`` writer is also
deterministic (fixed zip timestamps, no compression): the same arrays give the same bytes,
which lets a resumed fit be checked file for file against an uninterrupted one.

Result arrays per sequence (``T`` frames, ``n`` parameters, ``K`` keypoints)::

    mean (T, n), std (T, n)     estimate and marginal std (angles in rad, lengths in px)
    names (n,), is_shape (n,)   parameter names; True for the time-invariant shape parameters
    keypoints (T, K, 2)         the fitted model's projected keypoints, keypoint_names (K,)
    hypotheses (T,) int32       live hypotheses per frame
    flags (T,) uint8            SPAWNED | REJECTED | PRUNED | UNOBSERVED | PARTIAL bits
    model ()                    model name
    cov (T, n, n)               only when asked for
    finger_scale (T,)           silhouette fits: the fingers' thickness over the model file's,
                                measured up to each frame (1 unless adapt_finger_thickness,
                                or the fingers read thin: adapt_thin_fingers_below)
    finger_width_ratio (T,)     silhouette fits: the fingers' widths in the image over the
                                model's at the tracked scale, median of the last 64 frames
                                (NaN until a finger is seen whole); far from 1, the size is off
    finger_taper (T,)           silhouette fits: how much the model's fingers narrow from base
                                to tip (relative to their mean width), read up to each frame
                                (0: the model file's; adapt_finger_taper)
    backward (T,) bool          offline silhouette fits (silhouettes.offline): the frames
                                whose pose the backward pass gave (torchhand.offline)
    relabelled (T,) bool        silhouette fits of a mirror-symmetric hand (two_finger): the
                                frames reported in the other labelling of the fingers than
                                the filter's, so one labelling runs through the sequence
                                (silhouettes.continuous_labelling; torchhand.labelling)
    resampled (), coarse_grid_scale ()
                                silhouette fits: the factor the masks were resampled by (large
                                hands; estimates are in the input's pixels), the coarse grid's
                                pixels per (resampled) pixel (finer for small hands)
    focal_px ()                 keypoint fits with focal_candidates_px: the focal length the
                                sequence kept (0: weak perspective)
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["SPAWNED", "REJECTED", "PRUNED", "UNOBSERVED", "PARTIAL", "FLAG_NAMES",
           "save_npz", "load_result", "atomic_write_text", "read_summary", "write_summary"]

SPAWNED, REJECTED, PRUNED, UNOBSERVED, PARTIAL = 1, 2, 4, 8, 16
FLAG_NAMES = {SPAWNED: "spawned", REJECTED: "rejected", PRUNED: "pruned",
              UNOBSERVED: "unobserved", PARTIAL: "partial"}

_EPOCH = (1980, 1, 1, 0, 0, 0)  # the zip format's earliest timestamp: same bytes every run


def _tmp_in(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(tmp)


def save_npz(path: str | Path, **arrays: Any) -> Path:
    """Write ``arrays`` to ``path`` as an uncompressed ``.npz``, atomically and reproducibly.

    Readable with ``np.load(path)``; no pickles (object arrays are refused).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_in(path)
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for key in sorted(arrays):
                a = np.asanyarray(arrays[key])
                if a.dtype.hasobject:
                    raise TypeError(f"save_npz: array {key!r} has dtype object; expected "
                                    f"numbers, bool or str")
                info = zipfile.ZipInfo(f"{key}.npy", date_time=_EPOCH)
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as f:
                    a = a if a.flags.c_contiguous else a.copy(order="C")  # keeps 0-d arrays
                    np.lib.format.write_array(f, a, allow_pickle=False)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def load_result(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of a result file (plain NumPy; the file is closed on return)."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def atomic_write_text(path: str | Path, text: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_in(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_summary(folder: str | Path) -> dict:
    """``folder/summary.json``, or an empty summary when there is none yet."""
    p = Path(folder) / "summary.json"
    if not p.exists():
        return {"format": 1, "sequences": {}}
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON ({e.msg} at line {e.lineno})") from None


def write_summary(folder: str | Path, summary: Mapping) -> Path:
    """Write ``summary.json`` with up-to-date counts (atomically)."""
    s = dict(summary)
    seqs = s.get("sequences", {})
    s["done"] = sum(v.get("status") == "done" for v in seqs.values())
    s["failed"] = sum(v.get("status") == "failed" for v in seqs.values())
    s["total"] = len(seqs)
    return atomic_write_text(Path(folder) / "summary.json", json.dumps(s, indent=1) + "\n")
