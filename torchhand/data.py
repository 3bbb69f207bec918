"""Fitted sequences as a PyTorch ``Dataset``, for training models on tracker output.

A result folder holds one ``<name>.npz`` per fitted sequence (``T`` frames, ``n`` parameters,
``K`` keypoints, ``S`` shape parameters; see ``torchhand.io.results``) and a ``summary.json``.
``FitResults`` indexes the folder once, from array headers only, and loads files lazily with a
small per-process LRU cache, so random access over many files stays cheap and the dataset
pickles to ``DataLoader`` workers without open file handles.

Items are dicts that the default ``DataLoader`` collation batches::

    name        str                      sequence name (collates into a list)
    frame       int                      frame index (0-based; a window's first frame)
    mean, std   (n,) or (W, n)           filtered estimate and marginal std
    keypoints   (K, 2) or (W, K, 2)      the fitted model's projected keypoints (px)
    hypotheses  () or (W,) int32         live hypotheses
    flags       () or (W,) uint8         ``torchhand.io.results`` flag bits
    shape       (S,)                     personalised shape: the last frame's mean of the shape
                                         parameters (shape is time-invariant and every frame
                                         narrows it, so the last estimate is the best)
    shape_std   (S,)                     the last frame's std of the shape parameters
    cov         (n, n) or (W, n, n)      only with ``include_cov=True``
"""

from __future__ import annotations

import bisect
import difflib
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from .io.results import read_summary

__all__ = ["FitResults"]

_REQUIRED = ("mean", "std", "names", "is_shape", "keypoints", "keypoint_names",
             "hypotheses", "flags")
_PER_FRAME = ("mean", "std", "keypoints", "hypotheses", "flags")  # plus "cov" when asked
_CACHE_FILES = 16


def _npy_shape(path: Path, key: str) -> tuple[int, ...]:
    """Shape of array ``key`` in the ``.npz`` at ``path``, read from its header alone."""
    with zipfile.ZipFile(path) as zf, zf.open(f"{key}.npy") as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, _ = np.lib.format.read_array_header_1_0(f)
        else:
            shape, _, _ = np.lib.format.read_array_header_2_0(f)
    return tuple(shape)


class FitResults(torch.utils.data.Dataset):
    """Per-frame (``window=None``) or windowed items over the fitted sequences in ``path``.

    Args:
        path: a result folder. Its sequences are the ``*.npz`` files (hidden and ``.tmp``
            files ignored); with a ``summary.json``, only those whose status is ``"done"``.
        window: ``None`` for one item per frame, else ``W`` consecutive frames per item, taken
            within one sequence every ``stride`` frames (default ``W``); a sequence shorter
            than ``W`` gives none and a last partial window is dropped.
        stride: the step between window starts (only with ``window``).
        include_cov: add ``"cov"`` (needs files written with ``--save-cov``).
        dtype: the floating dtype of float arrays; integer arrays stay integer.
        sequences: restrict to these sequence names.
    """

    def __init__(self, path: str | Path, *, window: int | None = None,
                 stride: int | None = None, include_cov: bool = False,
                 dtype: torch.dtype = torch.float32,
                 sequences: Sequence[str] | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise FileNotFoundError(f"FitResults: path {str(self.path)!r} is not a folder; "
                                    f"expected a result folder of <name>.npz files")
        if window is not None and (isinstance(window, bool) or not isinstance(window, int)
                                   or window < 1):
            raise ValueError(f"FitResults: window must be None or an int >= 1, got {window!r}")
        if stride is not None:
            if window is None:
                raise ValueError(f"FitResults: stride={stride!r} needs a window; got "
                                 f"window=None (one item per frame)")
            if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
                raise ValueError(f"FitResults: stride must be an int >= 1, got {stride!r}")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise TypeError(f"FitResults: dtype must be a floating torch dtype, got {dtype!r}")
        self.window = window
        self.stride = stride if stride is not None else window
        self.include_cov = bool(include_cov)
        self.dtype = dtype

        files = self._discover()
        if sequences is not None:
            if isinstance(sequences, str):
                sequences = [sequences]
            for s in sequences:
                if s not in files:
                    known = sorted(files)
                    close = difflib.get_close_matches(str(s), known, n=3, cutoff=0.5)
                    hint = f"did you mean {', '.join(close)}? " if close else ""
                    shown = ", ".join(known[:5]) + (", ..." if len(known) > 5 else "")
                    raise KeyError(f"FitResults: unknown sequence {s!r} in {self.path}; {hint}"
                                   f"known ({len(known)}): {shown}")
            files = {s: files[s] for s in dict.fromkeys(sequences)}
        self._index(files)
        self._cache: OrderedDict[str, dict[str, torch.Tensor]] = OrderedDict()

    # -- construction ------------------------------------------------------------------
    def _discover(self) -> dict[str, Path]:
        """Sequence name -> result file, sorted by name."""
        found = {p.stem: p for p in sorted(self.path.glob("*.npz"))
                 if not p.name.startswith(".") and ".tmp" not in p.name and p.is_file()}
        if (self.path / "summary.json").exists():
            entries = read_summary(self.path).get("sequences", {})
            done = sorted(k for k, v in entries.items()
                          if isinstance(v, dict) and v.get("status") == "done")
            for name in done:
                if name not in found:
                    raise FileNotFoundError(
                        f"FitResults: sequence {name!r} is 'done' in "
                        f"{self.path / 'summary.json'} but its file "
                        f"{self.path / (name + '.npz')} is missing")
            found = {k: found[k] for k in done}
        if not found:
            raise FileNotFoundError(
                f"FitResults: no result files in {self.path}; expected <name>.npz files"
                + (" with status 'done' in summary.json"
                   if (self.path / "summary.json").exists() else ""))
        return found

    def _index(self, files: dict[str, Path]) -> None:
        """Check every file's names and header shapes; build the item index."""
        self._files: dict[str, Path] = {}
        self._T: dict[str, int] = {}
        self._starts: list[int] = []  # cumulative item count before each sequence
        self._seq_order: list[str] = []
        ref: dict[str, Any] | None = None
        total = 0
        for name, p in files.items():
            with np.load(p, allow_pickle=False) as z:
                missing = [k for k in _REQUIRED if k not in z.files]
                if missing:
                    raise ValueError(f"FitResults: {p} lacks arrays {missing}; expected a "
                                     f"result file with {list(_REQUIRED)}")
                if self.include_cov and "cov" not in z.files:
                    raise ValueError(f"FitResults: {p} has no 'cov' array (include_cov=True "
                                     f"needs results written with --save-cov)")
                meta = {"names": tuple(str(s) for s in z["names"]),
                        "is_shape": np.asarray(z["is_shape"], bool),
                        "keypoint_names": tuple(str(s) for s in z["keypoint_names"])}
            T, n = self._shape_of(p, "mean", 2)
            if n != len(meta["names"]) or meta["is_shape"].shape != (n,):
                raise ValueError(f"FitResults: {p}: mean is (T, {n}) but names has "
                                 f"{len(meta['names'])} and is_shape {meta['is_shape'].shape}")
            if ref is None:
                ref, ref_path = meta, p
            else:
                for k in ("names", "is_shape", "keypoint_names"):
                    if not np.array_equal(np.asarray(meta[k]), np.asarray(ref[k])):
                        raise ValueError(f"FitResults: {p} has different {k} from {ref_path}; "
                                         f"all files in a data set must share them")
            self._files[name], self._T[name] = p, T
            self._seq_order.append(name)
            self._starts.append(total)
            total += self._count(T)
        assert ref is not None
        self._names = ref["names"]
        self._is_shape = ref["is_shape"]
        self._keypoint_names = ref["keypoint_names"]
        self._len = total

    @staticmethod
    def _shape_of(p: Path, key: str, ndim: int) -> tuple[int, ...]:
        try:
            shape = _npy_shape(p, key)
        except (KeyError, ValueError, zipfile.BadZipFile):  # unusual layout: load it instead
            with np.load(p, allow_pickle=False) as z:
                shape = z[key].shape
        if len(shape) != ndim:
            raise ValueError(f"FitResults: {p}: {key} has shape {shape}; expected {ndim} dims")
        return shape

    def _count(self, T: int) -> int:
        if self.window is None:
            return T
        return 0 if T < self.window else (T - self.window) // self.stride + 1

    # -- loading -----------------------------------------------------------------------
    def _load(self, name: str) -> dict[str, torch.Tensor]:
        """Full arrays of one sequence as tensors, via the per-process LRU cache."""
        hit = self._cache.get(name)
        if hit is not None:
            self._cache.move_to_end(name)
            return hit
        p = self._files[name]
        keys = _PER_FRAME + (("cov",) if self.include_cov else ())
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in keys}
        if arrays["mean"].shape[0] != self._T[name]:  # file replaced since indexing
            raise RuntimeError(f"FitResults: {p} changed since the data set was indexed "
                               f"({self._T[name]} frames then, {arrays['mean'].shape[0]} now)")
        out = {k: self._tensor(a) for k, a in arrays.items()}
        out["shape"] = out["mean"][-1, self._is_shape]
        out["shape_std"] = out["std"][-1, self._is_shape]
        self._cache[name] = out
        if len(self._cache) > _CACHE_FILES:
            self._cache.popitem(last=False)
        return out

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(a))
        return t.to(self.dtype) if t.is_floating_point() else t

    def __getstate__(self) -> dict[str, Any]:
        s = self.__dict__.copy()
        s["_cache"] = OrderedDict()  # per-process: workers start empty and fill their own
        return s

    # -- public ------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names, (n,)."""
        return self._names

    @property
    def shape_names(self) -> tuple[str, ...]:
        """Names of the shape parameters, (S,), in the order of ``item["shape"]``."""
        return tuple(n for n, s in zip(self._names, self._is_shape) if s)

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        """Keypoint names, (K,)."""
        return self._keypoint_names

    @property
    def sequence_names(self) -> tuple[str, ...]:
        """The sequences in the data set, sorted by name."""
        return tuple(self._seq_order)

    def __len__(self) -> int:
        return self._len

    def __getitem__(self, i: int) -> dict[str, Any]:
        if isinstance(i, torch.Tensor):
            i = int(i)
        if not isinstance(i, (int, np.integer)) or isinstance(i, bool):
            raise TypeError(f"FitResults: index must be an int, got {type(i).__name__}")
        i = int(i)
        if i < 0:
            i += self._len
        if not 0 <= i < self._len:
            raise IndexError(f"FitResults: index {i} out of range for {self._len} items")
        # The last sequence starting at or before i (empty ones share the next one's start).
        k = bisect.bisect_right(self._starts, i) - 1
        name = self._seq_order[k]
        j = i - self._starts[k]
        data = self._load(name)
        keys = _PER_FRAME + (("cov",) if self.include_cov else ())
        if self.window is None:
            frame, sel = j, j
        else:
            frame = j * self.stride
            sel = slice(frame, frame + self.window)
        # Clone: items must not share storage with the cache (in-place edits, worker IPC).
        item: dict[str, Any] = {"name": name, "frame": frame}
        item.update({k: data[k][sel].clone() for k in keys})
        item["shape"] = data["shape"].clone()
        item["shape_std"] = data["shape_std"].clone()
        return item

    def sequence(self, name: str) -> dict[str, Any]:
        """Full arrays of one sequence: ``mean, std (T, n)``, ``keypoints (T, K, 2)``,
        ``hypotheses, flags (T,)``, ``shape, shape_std (S,)``, ``cov (T, n, n)`` with
        ``include_cov``; plus ``"name"``."""
        if name not in self._files:
            known = self._seq_order
            shown = ", ".join(known[:5]) + (", ..." if len(known) > 5 else "")
            raise KeyError(f"FitResults: unknown sequence {name!r}; known ({len(known)}): "
                           f"{shown}")
        out: dict[str, Any] = {"name": name}
        out.update({k: v.clone() for k, v in self._load(name).items()})
        return out

    def __repr__(self) -> str:
        how = "frames" if self.window is None else f"windows of {self.window}/{self.stride}"
        return (f"FitResults({str(self.path)!r}: {len(self._seq_order)} sequences, "
                f"{self._len} {how}, n={len(self._names)})")
