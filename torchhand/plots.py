"""Pictures of a tracked sequence: parameter-versus-time panels, skeleton overlays (PNG strip or
MP4) and histograms of evaluation errors.

Convention:
    Frames are numbered from 1 in every picture. Images are (H, W, 3) uint8 in OpenCV's BGR
    order. Angles (``theta*``, ``dtheta*``) are radians in the arrays and degrees in the pictures;
    lengths are px. Every file is written to a temporary name in the target folder (same suffix,
    so writers pick the right format) and moved into place with ``os.replace``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import cv2
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["skeleton_edges", "plot_parameters", "overlay_frames", "write_strip", "write_video",
           "plot_sequence", "eval_report", "plot_calibration"]

_SHIFT = 4  # cv2 sub-pixel bits: coordinates are drawn at 1/16 px
_MAX_SIDE = 4096  # a canvas fitted to diverged keypoints stays this small
_FAR = 1e6  # px; farther points are skipped (they would overflow cv2's int coordinates)
_GREY = 110
_EDGE_BGR = [(60, 160, 255), (255, 170, 50), (90, 220, 90), (230, 90, 230), (60, 220, 230),
             (200, 120, 255)]  # one colour per finger (chain of edges)
_JOINT_BGR = (0, 235, 255)
_TRUTH_BGR = (255, 255, 255)


# ---------------------------------------------------------------------------------------------
# files


@contextmanager
def _atomic(out: Path) -> Iterator[Path]:
    """Yield a temporary path next to ``out`` with the same suffix; move it onto ``out`` when the
    block succeeds, remove it when it fails."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp{out.suffix}")
    try:
        yield tmp
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()


def _save_fig(fig, out: Path) -> Path:
    out = Path(out)
    try:
        with _atomic(out) as tmp:
            fig.savefig(tmp, dpi=100, format=out.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return out


def _write_image(img: np.ndarray, out: Path) -> Path:
    out = Path(out)
    with _atomic(out) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"{out}: cv2.imwrite could not write a {img.shape} image")
    return out


# ---------------------------------------------------------------------------------------------
# parameters


def skeleton_edges(model) -> list[tuple[int, int]]:
    """Keypoint index pairs (into ``model.keypoint_names``): the wrist to each finger's base,
    then consecutive keypoints of each finger, base to tip."""
    names = list(model.keypoint_names)

    def idx(name: str) -> int:
        if name not in names:
            raise ValueError(f"model {model.name!r}: keypoint {name!r} is not among the model's "
                             f"keypoints {names}")
        return names.index(name)

    wrist = idx(model.spec.wrist_keypoint)
    edges = []
    for f in model.spec.fingers:
        chain = [idx(k) for k in f.keypoints]
        if chain:
            edges.append((wrist, chain[0]))
        edges.extend(zip(chain[:-1], chain[1:]))
    return edges


def _unit(name: str) -> tuple[str, float]:
    """(unit label, factor from the stored unit) of a parameter."""
    if name.startswith("dtheta"):
        return "deg/frame", 180 / math.pi
    if name.startswith("theta"):
        return "deg", 180 / math.pi
    if name[:1] == "q" and name[1:].isdigit():
        return "", 1.0  # quaternion components (their squared norm is the scale)
    if name == "rc":
        return "fraction", 1.0  # the palm's corner cut, of its width and height
    return "px", 1.0


def _str_list(a, what: str) -> list[str]:
    a = np.asarray(a)
    if a.ndim != 1:
        raise ValueError(f"{what}: expected a 1-D array of names, got shape {a.shape}")
    return [str(v) for v in a]


def plot_parameters(result: Mapping[str, np.ndarray], out: Path, *,
                    names: Sequence[str] | None = None, truth: Mapping | None = None,
                    title: str = "") -> Path:
    """Parameter-versus-time panels: the mean as a line with a ±2σ band, truth dashed.

    Args:
        result: ``mean (T, n)``, ``std (T, n)``, ``names (n,)`` and, for the default selection,
            ``is_shape (n,)`` (the result file's arrays).
        out: the PNG to write.
        names: the parameters to show; default the shape parameters then the joint angles
            ``theta*`` (not their velocities).
        truth: optional ``truth_mean (T', n')``, ``truth_names (n',)``; drawn where a name
            matches.
        title: figure title.

    Returns:
        ``out``.
    """
    for k in ("mean", "std", "names"):
        if k not in result:
            raise ValueError(f"result: missing array {k!r} (have {sorted(result)})")
    mean = np.asarray(result["mean"], dtype=np.float64)
    std = np.asarray(result["std"], dtype=np.float64)
    all_names = _str_list(result["names"], "result['names']")
    if mean.ndim != 2 or mean.shape[1] != len(all_names) or std.shape != mean.shape:
        raise ValueError(f"result: expected mean and std of shape (T, {len(all_names)}), got "
                         f"mean {mean.shape}, std {std.shape}")
    if names is None:
        if "is_shape" in result:
            shape = np.asarray(result["is_shape"], dtype=bool).reshape(-1)
            if shape.shape != (len(all_names),):
                raise ValueError(f"result['is_shape']: expected shape ({len(all_names)},), got "
                                 f"{shape.shape}")
        else:  # older files: the link lengths and palm size are the r* names
            shape = np.array([n.startswith("r") for n in all_names], dtype=bool)
        names = [n for n, s in zip(all_names, shape) if s]
        names += [n for n, s in zip(all_names, shape) if not s and n.startswith("theta")]
    names = [str(n) for n in names]
    missing = [n for n in names if n not in all_names]
    if missing:
        raise ValueError(f"names: {missing} not in the result's parameters {all_names}")
    if not names:
        raise ValueError("names: nothing to plot (no shape parameters or joint angles found)")

    tru: dict[str, np.ndarray] = {}
    if truth is not None:
        tm = np.asarray(truth["truth_mean"], dtype=np.float64)
        tn = _str_list(truth["truth_names"], "truth['truth_names']")
        if tm.ndim != 2 or tm.shape[1] != len(tn):
            raise ValueError(f"truth: expected truth_mean of shape (T, {len(tn)}), got {tm.shape}")
        tru = {n: tm[:, i] for i, n in enumerate(tn)}

    T = mean.shape[0]
    t = np.arange(1, T + 1)
    ncols = min(4, len(names))
    nrows = math.ceil(len(names) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.4 * ncols, 2.5 * nrows + 0.6),
                             squeeze=False, sharex=True)
    for k, name in enumerate(names):
        ax = axes[k // ncols, k % ncols]
        i = all_names.index(name)
        unit, f = _unit(name)
        mu, sd = mean[:, i] * f, std[:, i] * f
        ax.fill_between(t, mu - 2 * sd, mu + 2 * sd, color="tab:blue", alpha=0.25, lw=0,
                        label="±2σ")
        ax.plot(t, mu, color="tab:blue", lw=1.2, label="estimate")
        if name in tru:
            ax.plot(np.arange(1, len(tru[name]) + 1), tru[name] * f, "k--", lw=1.0,
                    label="truth")
        ax.set_title(f"{name} [{unit}]" if unit else name, fontsize=10)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        if k == 0:
            ax.legend(loc="best", fontsize=7)
    for k in range(len(names), nrows * ncols):
        axes[k // ncols, k % ncols].set_visible(False)
    for c in range(ncols):  # the lowest visible panel of each column carries the x label
        r = (len(names) - 1 - c) // ncols
        if r >= 0:
            axes[r, c].set_xlabel("frame")
            axes[r, c].xaxis.set_tick_params(labelbottom=True)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save_fig(fig, out)


# ---------------------------------------------------------------------------------------------
# overlays


def _points(kp, what: str, T: int | None = None) -> np.ndarray:
    kp = np.asarray(kp, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[2] != 2 or (T is not None and kp.shape[0] != T):
        want = f"({T if T is not None else 'T'}, K, 2)"
        raise ValueError(f"{what}: expected shape {want}, got {kp.shape}")
    return kp


def _ok(p: np.ndarray) -> bool:
    return bool(np.isfinite(p).all() and (np.abs(p) < _FAR).all())


def _fix(p: np.ndarray) -> tuple[int, int]:
    return int(round(p[0] * (1 << _SHIFT))), int(round(p[1] * (1 << _SHIFT)))


def overlay_frames(masks: np.ndarray | None, keypoints: np.ndarray,
                   edges: Sequence[tuple[int, int]], *, truth_keypoints: np.ndarray | None = None,
                   size: tuple[int, int] | None = None) -> np.ndarray:
    """The fitted skeleton drawn over each frame's silhouette.

    Args:
        masks: (T, H, W) silhouettes (nonzero = hand), drawn grey on black; or None for a black
            background of ``size``.
        keypoints: (T, K, 2) the fitted model's keypoints, image px (x right, y down); NaN
            points (and edges touching them) are skipped.
        edges: keypoint index pairs (:func:`skeleton_edges`).
        truth_keypoints: optional (T, K', 2), drawn as small hollow circles.
        size: (H, W) of the background when ``masks`` is None; default the extent of the
            keypoints (from the image origin, shifted where points are negative).

    Returns:
        (T, H, W, 3) uint8 BGR frames.
    """
    kp = _points(keypoints, "keypoints")
    T, K = kp.shape[:2]
    tk = None if truth_keypoints is None else _points(truth_keypoints, "truth_keypoints", T)
    for a, b in edges:
        if not (0 <= a < K and 0 <= b < K):
            raise ValueError(f"edges: pair ({a}, {b}) is out of range for {K} keypoints")
    offset = np.zeros(2)
    if masks is not None:
        masks = np.asarray(masks)
        if masks.ndim != 3 or masks.shape[0] != T:
            raise ValueError(f"masks: expected shape ({T}, H, W) to match the keypoints, got "
                             f"{masks.shape}")
        frames = np.where(masks[..., None] > 0, np.uint8(_GREY), np.uint8(0))
        frames = np.repeat(frames, 3, axis=-1)
    else:
        if size is None:
            pts = kp.reshape(-1, 2) if tk is None else np.concatenate(
                [kp.reshape(-1, 2), tk.reshape(-1, 2)])
            pts = pts[np.isfinite(pts).all(1) & (np.abs(pts) < _FAR).all(1)]
            if len(pts):
                margin = 10.0
                lo = np.minimum(np.floor(pts.min(0) - margin), 0)
                hi = np.ceil(pts.max(0) + margin)
                offset = -lo
                W, H = (np.clip(hi - lo, 16, _MAX_SIDE)).astype(int)
            else:
                H, W = 64, 64
        else:
            H, W = (int(v) for v in size)
            if H <= 0 or W <= 0:
                raise ValueError(f"size: expected a positive (H, W), got {size}")
        frames = np.zeros((T, H, W, 3), np.uint8)
    frames = np.ascontiguousarray(frames)

    # one colour per chain: a new one wherever an edge does not continue an earlier edge
    colours, seen, c = [], set(), -1
    for a, b in edges:
        c += a not in seen
        colours.append(_EDGE_BGR[c % len(_EDGE_BGR)])
        seen.add(b)

    for t in range(T):
        img = frames[t]
        p = kp[t] + offset
        for (a, b), col in zip(edges, colours):
            if _ok(p[a]) and _ok(p[b]):
                cv2.line(img, _fix(p[a]), _fix(p[b]), col, 2, cv2.LINE_AA, _SHIFT)
        for k in range(K):
            if _ok(p[k]):
                cv2.circle(img, _fix(p[k]), 3 << _SHIFT, _JOINT_BGR, -1, cv2.LINE_AA, _SHIFT)
        if tk is not None:
            for q in tk[t] + offset:
                if _ok(q):
                    cv2.circle(img, _fix(q), 4 << _SHIFT, _TRUTH_BGR, 1, cv2.LINE_AA, _SHIFT)
    return frames


def _frames(frames, what: str = "frames") -> np.ndarray:
    f = np.asarray(frames)
    if f.ndim != 4 or f.shape[-1] != 3 or f.dtype != np.uint8 or f.shape[0] == 0:
        raise ValueError(f"{what}: expected (T, H, W, 3) uint8 with T >= 1, got {f.shape} "
                         f"{f.dtype}")
    return f


def write_strip(frames: np.ndarray, out: Path, n: int = 8) -> Path:
    """A PNG of ``n`` evenly spaced frames side by side, each labelled with its frame number
    (from 1). ``frames``: (T, H, W, 3) uint8 BGR. Returns ``out``."""
    f = _frames(frames)
    T, H = f.shape[:2]
    if n < 1:
        raise ValueError(f"n: expected at least 1 frame in the strip, got {n}")
    idx = np.unique(np.linspace(0, T - 1, min(n, T)).round().astype(int))
    gap = np.full((H, 4, 3), 255, np.uint8)
    tiles = []
    scale = max(0.4, min(1.0, H / 300))
    for i in idx:
        tile = f[i].copy()
        cv2.putText(tile, f"{i + 1}", (6, int(22 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.7 * scale, (255, 255, 255), 1, cv2.LINE_AA)
        tiles += [tile, gap]
    return _write_image(np.concatenate(tiles[:-1], axis=1), Path(out))


def write_video(frames: np.ndarray, out: Path, fps: float = 15) -> Path:
    """An MP4 (fourcc ``mp4v``) of (T, H, W, 3) uint8 BGR frames. Returns ``out``; raises
    OSError when no writer can be opened."""
    f = _frames(frames)
    out = Path(out)
    T, H, W = f.shape[:3]
    # the MPEG-4 encoder wants even sides: pad with black rather than resample
    He, We = H + H % 2, W + W % 2
    with _atomic(out) as tmp:
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (We, He))
        if not vw.isOpened():
            raise OSError(f"{out}: cannot open an MP4 writer (fourcc mp4v, {We}x{He}, {fps} fps) "
                          f"with this OpenCV build")
        try:
            for img in f:
                if (He, We) != (H, W):
                    img = cv2.copyMakeBorder(img, 0, He - H, 0, We - W, cv2.BORDER_CONSTANT)
                vw.write(np.ascontiguousarray(img))
        finally:
            vw.release()
        if not tmp.exists() or tmp.stat().st_size == 0:
            raise OSError(f"{out}: the MP4 writer (fourcc mp4v) produced no data")
    return out


# ---------------------------------------------------------------------------------------------
# whole sequences and evaluations


def _as_mapping(obj, what: str) -> Mapping | None:
    if obj is None or isinstance(obj, Mapping):
        return obj
    if isinstance(obj, (str, os.PathLike)):
        with np.load(obj) as z:
            return {k: z[k] for k in z.files}
    raise TypeError(f"{what}: expected a mapping of arrays or a .npz path, got "
                    f"{type(obj).__name__}")


def plot_sequence(result_path: Path, out: Path, *, masks: np.ndarray | None = None,
                  truth: Mapping | Path | None = None, model=None) -> list[Path]:
    """Pictures of one result file.

    Args:
        result_path: a result ``.npz`` (``mean, std, names, is_shape, keypoints, model``).
        out: ``*.png`` writes ``<stem>_params.png`` and the skeleton strip ``out``; ``*.mp4``
            writes the skeleton video ``out`` and ``<stem>_params.png`` next to it.
        masks: optional (T, H, W) silhouettes under the skeleton; default the truth's ``masks``
            when it has them, else a black background.
        truth: optional synthetic truth (a mapping or its ``.npz``): ``truth_mean``,
            ``truth_names`` dashed in the panels, ``truth_keypoints`` as hollow circles.
        model: the hand model; default ``load_model(result["model"])``.

    Returns:
        [params PNG, strip PNG or MP4].
    """
    result_path, out = Path(result_path), Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".png", ".mp4"):
        raise ValueError(f"out: expected a .png or .mp4 path, got {out}")
    with np.load(result_path) as z:
        result = {k: z[k] for k in z.files}
    if "keypoints" not in result:
        raise ValueError(f"{result_path}: missing array 'keypoints' (have {sorted(result)})")
    truth = _as_mapping(truth, "truth")
    if model is None:
        if "model" not in result:
            raise ValueError(f"{result_path}: no 'model' array; pass model=")
        from .model.hand import load_model
        model = load_model(str(result["model"]))
    if "keypoint_names" in result:
        kn = _str_list(result["keypoint_names"], f"{result_path}: keypoint_names")
        if kn != list(model.keypoint_names):
            raise ValueError(f"{result_path}: keypoint_names {kn} differ from model "
                             f"{model.name!r}'s {list(model.keypoint_names)}")
    if masks is None and truth is not None and "masks" in truth:
        masks = truth["masks"]
    title = f"{result_path.stem} ({model.name})"
    if truth is not None and "truth_mean" in truth and "names" in result:
        from .evaluate import scored_truth  # the labelling torchhand eval scores it in
        try:
            truth, mirrored = scored_truth(result, truth)
        except ValueError:  # another model's truth: drawn where the names match, as labelled
            mirrored = False
        if mirrored:
            title += ", truth in the other labelling of the fingers"
    tk = None if truth is None else truth.get("truth_keypoints")

    params = out.with_name(f"{out.stem}_params.png")
    plot_parameters(result, params, truth=truth, title=title)
    frames = overlay_frames(masks, result["keypoints"], skeleton_edges(model),
                            truth_keypoints=tk)
    second = write_strip(frames, out) if suffix == ".png" else write_video(frames, out)
    return [params, second]


def eval_report(errors: Mapping[str, np.ndarray], out: Path, *, title: str = "") -> Path:
    """Histograms of evaluation errors, one panel per metric (e.g. ``"joint error (deg)"``),
    the median marked and written in the panel title. Non-finite values are dropped.
    ``errors``: metric name -> array of any shape. Returns ``out``."""
    if not errors:
        raise ValueError("errors: expected at least one metric, got none")
    ncols = min(3, len(errors))
    nrows = math.ceil(len(errors) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows + 0.5),
                             squeeze=False)
    for k, (name, v) in enumerate(errors.items()):
        ax = axes[k // ncols, k % ncols]
        v = np.asarray(v, dtype=np.float64).ravel()
        v = v[np.isfinite(v)]
        if v.size == 0:
            ax.set_title(f"{name}: no finite values", fontsize=10)
            ax.set_axis_off()
            continue
        med = float(np.median(v))
        bins = int(np.clip(np.sqrt(v.size), 10, 60))
        ax.hist(v, bins=bins, color="tab:blue", alpha=0.8)
        ax.axvline(med, color="tab:red", lw=1.5, ls="--", label=f"median {med:.3g}")
        ax.set_title(f"{name}: median {med:.3g} (n={v.size})", fontsize=10)
        ax.set_ylabel("count")
        ax.grid(alpha=0.3)
    for k in range(len(errors), nrows * ncols):
        axes[k // ncols, k % ncols].set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save_fig(fig, out)


def plot_calibration(curves: Mapping[str, tuple[Sequence[float], Sequence[float]]], out: Path,
                     *, title: str = "") -> Path:
    """Fraction of errors within ±kσ against k, one line per entry ``name -> (k, fraction)``,
    beside a normal error's ``erf(k/√2)``: a line below it is overconfident, above it
    cautious. Returns ``out``."""
    if not curves:
        raise ValueError("curves: expected at least one (k, fraction) curve, got none")
    for name, (k, frac) in curves.items():  # before a figure is opened
        if len(k) != len(frac):
            raise ValueError(f"curves[{name!r}]: expected as many fractions as k, got "
                             f"{len(frac)} and {len(k)}")
    fig, ax = plt.subplots(figsize=(5.2, 4.0))
    kk = np.linspace(0, max(max(k) for k, _ in curves.values()), 100)
    ax.plot(kk, [math.erf(k / math.sqrt(2)) for k in kk], color="black", lw=1.2, ls="--",
            label="normal error")
    for name, (k, frac) in curves.items():
        ax.plot(k, frac, marker="o", ms=3, label=name)
    ax.set_xlabel("k (error within ±kσ)")
    ax.set_ylabel("fraction")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save_fig(fig, out)
