"""Find and load tracker inputs: mask videos, PNG-mask folders, keypoint/mask ``.npz`` files and
data-set folders of these.

:func:`discover` only looks at names (cheap, no decoding) and fails at once on inputs that cannot
be meant (missing path, unknown file type, duplicate names). Content errors surface in
:meth:`SequenceSource.load`, so one bad sequence of a data set does not stop the others.
Every problem is an :class:`InputError` with a one-line message
``"<path>: <problem> (expected <X>, got <Y>)"``.
"""

from __future__ import annotations

import re
import zipfile
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..features.cleanup import as_mask_batch

__all__ = ["VIDEO_SUFFIXES", "InputError", "Sequence", "SequenceSource", "discover",
           "load_sequence"]

VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg"})
_KINDS = ("video", "png_folder", "npz")
_EXPECTED_INPUT = ("a video file (" + ", ".join(sorted(VIDEO_SUFFIXES)) + "), an .npz file, "
                   "a folder of *.png masks or a data-set folder")


class InputError(ValueError):
    """An input that cannot be used; the message is one line naming the path and the problem."""


@dataclass
class Sequence:
    """One hand in T frames.

    Attributes:
        name: unique within a data set (file stem / folder name).
        masks: (T, H, W) uint8 in {0, 1}, or None.
        keypoints: (T, K, 2) float64 image px (x right, y down), or None.
        visible: (T, K) bool, False where a keypoint is missing/NaN; None without keypoints.
        source: where it came from (path).
    """

    name: str
    masks: np.ndarray | None
    keypoints: np.ndarray | None
    visible: np.ndarray | None
    source: str

    @property
    def T(self) -> int:
        """Number of frames."""
        if self.masks is not None:
            return int(self.masks.shape[0])
        if self.keypoints is not None:
            return int(self.keypoints.shape[0])
        return 0


@dataclass(frozen=True)
class SequenceSource:
    """A sequence found by :func:`discover`, not yet read.

    Attributes:
        name: sequence name (file stem / folder name).
        path: the video file, PNG folder or .npz file.
        kind: "video" | "png_folder" | "npz".
    """

    name: str
    path: Path
    kind: str

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"kind: unknown source kind (expected one of {_KINDS}, "
                             f"got {self.kind!r})")

    def load(self) -> Sequence:
        """Read and validate the sequence; raises :class:`InputError` on bad content."""
        if self.kind == "video":
            masks = _load_video(self.path)
            return Sequence(self.name, masks, None, None, str(self.path))
        if self.kind == "png_folder":
            masks = _load_png_folder(self.path)
            return Sequence(self.name, masks, None, None, str(self.path))
        masks, keypoints, visible = _load_npz(self.path)
        return Sequence(self.name, masks, keypoints, visible, str(self.path))


# ---------------------------------------------------------------- discovery


def _ignored(p: Path) -> bool:
    """Hidden entries and half-written files (``*.tmp``) are never inputs."""
    return p.name.startswith(".") or p.name.lower().endswith(".tmp")


def _is_png(p: Path) -> bool:
    return p.suffix.lower() == ".png" and not _ignored(p) and p.is_file()


def _png_files(folder: Path) -> list[Path]:
    """The PNG frames directly inside ``folder``, in natural order (frame2 before frame10)."""
    return sorted((p for p in folder.iterdir() if _is_png(p)), key=_natural_key)


def _natural_key(p: Path) -> tuple:
    # re.split with a capture group alternates text, number, text, ... so keys always compare
    parts = re.split(r"(\d+)", p.name)
    return tuple(int(s) if i % 2 else s.lower() for i, s in enumerate(parts)), p.name


def _has_png(folder: Path) -> bool:
    return any(_is_png(p) for p in folder.iterdir())


def _folder_name(folder: Path) -> str:
    return folder.name or folder.resolve().name


def _file_source(p: Path) -> SequenceSource | None:
    suffix = p.suffix.lower()
    if suffix in VIDEO_SUFFIXES:
        return SequenceSource(p.stem, p, "video")
    if suffix == ".npz":
        return SequenceSource(p.stem, p, "npz")
    return None


def _describe(entries: list[Path]) -> str:
    if not entries:
        return "nothing"
    names = [e.name + ("/" if e.is_dir() else "") for e in entries[:4]]
    more = f", ... ({len(entries)} in all)" if len(entries) > 4 else ""
    return ", ".join(names) + more


def _folder_sources(folder: Path) -> list[SequenceSource]:
    if _has_png(folder):
        return [SequenceSource(_folder_name(folder), folder, "png_folder")]
    entries = sorted((p for p in folder.iterdir() if not _ignored(p)), key=lambda p: p.name)
    sources: list[SequenceSource] = []
    for p in entries:
        if p.is_dir():
            if _has_png(p):
                sources.append(SequenceSource(p.name, p, "png_folder"))
        elif p.is_file():
            src = _file_source(p)
            if src is not None:
                sources.append(src)
        # anything else (dataset.json, summary.json, README, plots/) is not a sequence
    if sources:
        return sources
    if not any(p.is_dir() for p in entries):
        raise InputError(f"{folder}: empty mask folder, no *.png frames inside (expected *.png "
                         f"masks, or .npz/video sequences of a data set, got "
                         f"{_describe(entries)})")
    raise InputError(f"{folder}: no sequences found (expected .npz files, videos or subfolders "
                     f"of *.png masks, got {_describe(entries)})")


def discover(inputs: Iterable[str | Path]) -> list[SequenceSource]:
    """The sequences named by ``inputs``, sorted by name.

    Each input is a video file, an .npz file, a folder of *.png masks (one sequence) or a
    data-set folder whose entries are .npz files, videos and/or subfolders of *.png masks (one
    sequence each; other files are ignored). Hidden entries and ``*.tmp`` files are ignored.

    Raises:
        InputError: a path does not exist, has an unknown type, holds no sequence, or two
            sources share a name.
    """
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    found: list[SequenceSource] = []
    for item in inputs:
        p = Path(item)
        if not p.exists():
            raise InputError(f"{p}: input does not exist (expected {_EXPECTED_INPUT})")
        if p.is_dir():
            found.extend(_folder_sources(p))
            continue
        src = _file_source(p) if p.is_file() else None
        if src is None:
            got = f"suffix {p.suffix!r}" if p.suffix else "a file without suffix"
            if not p.is_file():
                got = "not a regular file"
            raise InputError(f"{p}: unknown input type (expected {_EXPECTED_INPUT}, got {got})")
        found.append(src)
    by_name: dict[str, SequenceSource] = {}
    for src in found:
        if src.name in by_name:
            raise InputError(f"{src.path}: duplicate sequence name {src.name!r}, also used by "
                             f"{by_name[src.name].path} (expected unique file stems / folder "
                             f"names)")
        by_name[src.name] = src
    return sorted(found, key=lambda s: s.name)


def load_sequence(path: str | Path) -> Sequence:
    """Load one sequence (video, PNG folder or .npz); a data set of several is an error."""
    sources = discover([path])
    if len(sources) != 1:
        raise InputError(f"{path}: holds {len(sources)} sequences (expected one sequence, got "
                         f"{', '.join(s.name for s in sources[:4])}"
                         f"{', ...' if len(sources) > 4 else ''})")
    return sources[0].load()


# ---------------------------------------------------------------- loading


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _binarise(img: np.ndarray) -> np.ndarray:
    """(H, W) bool/integer image -> (H, W) uint8 {0, 1}: above half the dtype's maximum, or
    > 0 for an image already in {0, 1}."""
    if img.dtype == np.bool_:
        return img.astype(np.uint8)
    if np.issubdtype(img.dtype, np.integer):
        if img.size == 0 or img.max() <= 1:
            return (img > 0).astype(np.uint8)
        return (img > np.iinfo(img.dtype).max // 2).astype(np.uint8)
    # float images (rare in PNG/video): treat the range as [0, 1] unless clearly larger
    hi = 1.0 if img.size == 0 or np.nanmax(img) <= 1.0 else 255.0
    return (img > hi / 2).astype(np.uint8)


def _to_gray(img: np.ndarray) -> np.ndarray:
    """(H, W[, C]) -> (H, W): alpha when there is one, else luminance."""
    if img.ndim == 2:
        return img
    c = img.shape[2]
    if c == 1:
        return img[:, :, 0]
    if c in (2, 4):  # gray+alpha / BGRA: the alpha channel is the silhouette
        return img[:, :, c - 1]
    return cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)


def _load_video(path: Path) -> np.ndarray:
    """Video -> (T, H, W) uint8 {0, 1}, grayscale > 127."""
    bad = InputError(f"{path}: cannot read video (corrupt, empty or unsupported codec)")
    frames: list[np.ndarray] = []
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise bad
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            mask = _binarise(_to_gray(frame))
            if frames and mask.shape != frames[0].shape:
                raise InputError(f"{path}: frame {len(frames)} changes size (expected "
                                 f"{_hw(frames[0])}, got {_hw(mask)})")
            frames.append(mask)
    except cv2.error as e:
        raise InputError(f"{path}: cannot read video ({_one_line(e)})") from None
    finally:
        cap.release()
    if not frames:
        raise bad
    return np.stack(frames)


def _hw(a: np.ndarray) -> str:
    return f"{a.shape[0]}x{a.shape[1]}"


def _load_png_folder(folder: Path) -> np.ndarray:
    """Folder of PNG frames (natural order) -> (T, H, W) uint8 {0, 1}."""
    try:
        files = _png_files(folder)
    except OSError as e:
        raise InputError(f"{folder}: cannot list mask folder ({_one_line(e)})") from None
    if not files:
        raise InputError(f"{folder}: empty mask folder (expected *.png frames, got none)")
    frames: list[np.ndarray] = []
    for f in files:
        try:
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        except cv2.error as e:
            raise InputError(f"{f}: cannot read PNG ({_one_line(e)})") from None
        if img is None or img.size == 0:
            raise InputError(f"{f}: cannot read PNG (corrupt or not an image)")
        mask = _binarise(_to_gray(img))
        if frames and mask.shape != frames[0].shape:
            raise InputError(f"{f}: frame size differs from {files[0].name} (expected "
                             f"{_hw(frames[0])}, got {_hw(mask)})")
        frames.append(mask)
    return np.stack(frames)


# what a damaged archive or member raises (truncated zip, bad CRC, bad .npy header, pickles)
_NPZ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def _read_npz(path: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    """The archive's array names and the arrays the loader uses."""
    if not zipfile.is_zipfile(path):
        raise InputError(f"{path}: cannot read npz (not a zip archive of arrays)")
    wanted = ("masks", "keypoints", "visible")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            return names, {k: np.asarray(z[k]) for k in wanted if k in names}
    except _NPZ_ERRORS as e:
        raise InputError(f"{path}: cannot read npz ({type(e).__name__}: {_one_line(e)})") \
            from None


def _npz_masks(m: np.ndarray, path: Path) -> np.ndarray:
    """An archive's masks (T, H, W) -> uint8 {0, 1}, read as the Python API reads them
    (:func:`~torchhand.features.cleanup.as_mask_batch`: bool, 0/1, uint8 grey levels > 127,
    floats in [0, 1] > 0.5); other integers where > 0 (labels: any one is the hand)."""
    try:
        return as_mask_batch(m)
    except ValueError as e:
        if np.issubdtype(m.dtype, np.integer):
            return (m > 0).astype(np.uint8)
        raise InputError(f"{path}: {e}") from None


def _shape(a: np.ndarray) -> str:
    return str(tuple(int(n) for n in a.shape))


def _load_npz(path: Path) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """.npz -> masks (T, H, W) uint8 | None, keypoints (T, K, 2) float64 | None,
    visible (T, K) bool | None."""
    names, arr = _read_npz(path)
    if "masks" not in arr and "keypoints" not in arr:
        got = ", ".join(sorted(names)) if names else "no arrays"
        raise InputError(f"{path}: no 'masks' or 'keypoints' array (expected at least one, "
                         f"got {got})")
    masks = keypoints = visible = None
    if "masks" in arr:
        m = arr["masks"]
        if m.ndim != 3:
            raise InputError(f"{path}: masks has shape {_shape(m)}; expected (T, H, W)")
        if not (m.dtype == np.bool_ or np.issubdtype(m.dtype, np.integer)
                or np.issubdtype(m.dtype, np.floating)):
            raise InputError(f"{path}: masks has dtype {m.dtype}; expected bool, integer or "
                             f"float")
        if min(m.shape) < 1:
            raise InputError(f"{path}: masks has shape {_shape(m)}; expected (T, H, W) with "
                             f"T, H, W >= 1")
        masks = _npz_masks(m, path)
    if "keypoints" in arr:
        k = arr["keypoints"]
        if k.ndim != 3 or k.shape[2] != 2:
            raise InputError(f"{path}: keypoints has shape {_shape(k)}; expected (T, K, 2)")
        if k.dtype == np.bool_ or not (np.issubdtype(k.dtype, np.integer)
                                       or np.issubdtype(k.dtype, np.floating)):
            raise InputError(f"{path}: keypoints has dtype {k.dtype}; expected float or integer")
        if k.shape[0] < 1 or k.shape[1] < 1:
            raise InputError(f"{path}: keypoints has shape {_shape(k)}; expected (T, K, 2) with "
                             f"T, K >= 1")
        keypoints = k.astype(np.float64)
        finite = np.isfinite(keypoints).all(axis=2)  # (T, K): NaN/inf coordinates are missing
        if "visible" in arr:
            v = arr["visible"]
            if v.shape != keypoints.shape[:2]:
                raise InputError(f"{path}: visible has shape {_shape(v)}; expected (T, K) = "
                                 f"{_shape(keypoints[..., 0])}")
            if v.dtype != np.bool_:
                if not np.issubdtype(v.dtype, np.integer):
                    raise InputError(f"{path}: visible has dtype {v.dtype}; expected bool or "
                                     f"0/1 integers")
                if not np.isin(v, (0, 1)).all():
                    raise InputError(f"{path}: visible has values other than 0/1 (expected "
                                     f"bool or 0/1 integers, got {np.unique(v)[:5].tolist()})")
                v = v.astype(bool)
            visible = v & finite
        else:
            visible = finite
    # 'visible' without keypoints says nothing; unknown arrays (truth_*, ...) are ignored
    if masks is not None and keypoints is not None and masks.shape[0] != keypoints.shape[0]:
        raise InputError(f"{path}: masks and keypoints differ in frame count (expected the same "
                         f"T, got masks {masks.shape[0]}, keypoints {keypoints.shape[0]})")
    return masks, keypoints, visible
