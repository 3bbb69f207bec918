"""Metrics of a result folder against a synthetic data set's ground truth (``torchhand eval``).

Per sequence, matched by name; angles compared modulo 2π, in degrees:

    joint_rmse_deg            joint angles over all frames from ``skip_frames`` on
    shape_abs_err_px          |error| of every shape parameter at the last frame (the
                              personalised shape), and its median over parameters
    shape_coverage_2sigma     fraction of shape parameters within ±2σ at the last frame
    keypoint_err_px           mean distance of the fitted keypoints to the noise-free ones

The truth's parameters are compared; a result's parameters that the truth lacks (the palm's
corner cut ``rc`` that the silhouette pipeline estimates) are listed in ``not_in_truth``. A
silhouette fit of a mirror-symmetric hand (``two_finger``: :mod:`torchhand.model.symmetry`)
cannot tell which finger is which, so it is scored, as the silhouette experiment scores it,
against the labelling of its truth that its joint angles are nearer to over the frames from
``skip_frames`` on (``mirror_labelled``); keypoint fits have labelled fingers and are scored
as labelled.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from .io.results import load_result, read_summary
from .model.hand import load_model
from .model.symmetry import mirror_symmetry

__all__ = ["evaluate", "scored_truth"]


@functools.lru_cache(maxsize=16)
def _mirror(model_name: str):
    """The relabelling of a mirror-symmetric model's states and keypoints
    (:class:`~torchhand.model.symmetry.MirrorSymmetry`; None: none, or not loadable), once
    per model: a data set's sequences share it."""
    try:
        model = load_model(model_name)
    except Exception:  # a model file moved since the fit: score as labelled
        return None
    return mirror_symmetry(model)


def _joint_errors(mean: np.ndarray, x: np.ndarray, th: np.ndarray) -> np.ndarray:
    return np.remainder(mean[:, th] - x[:, th] + math.pi, 2 * math.pi) - math.pi


def _columns(res: Mapping, truth: Mapping) -> tuple[list[str], list[str], np.ndarray]:
    """The result's and the truth's names, and the result's columns in the truth's order."""
    names = [str(v) for v in res["names"]]
    tnames = [str(v) for v in truth["truth_names"]]
    if not set(tnames) <= set(names):
        raise ValueError(f"parameter names differ between the result and the truth (another "
                         f"model?): the truth's {sorted(set(tnames) - set(names))} are not in "
                         f"the result")
    return names, tnames, np.array([names.index(n) for n in tnames])


def scored_truth(res: Mapping, truth: Mapping, skip: int = 19) -> tuple[dict, bool]:
    """The truth (``truth_mean``, ``truth_names``, ``truth_keypoints`` where given) in the
    labelling a result is scored in, and whether that is the other one: a silhouette fit
    (it has ``resampled``) of a mirror-symmetric model is scored against the labelling of
    its truth that its joint angles are nearer to from frame ``skip`` on (module docstring);
    anything else as labelled."""
    names, tnames, cols = _columns(res, truth)
    out = dict(truth)
    sym = _mirror(str(res["model"])) if "resampled" in res and "model" in res else None
    if sym is None:
        return out, False
    T = min(len(res["mean"]), len(truth["truth_mean"]))
    x = np.asarray(truth["truth_mean"], dtype=np.float64)
    xm = sym.apply(torch.from_numpy(np.ascontiguousarray(x))).numpy()
    th = np.array([n.startswith("theta") for n in tnames])
    first = min(skip, T - 1)
    mean = res["mean"][:T, cols]
    e, em = (_joint_errors(mean, v[:T], th)[first:] for v in (x, xm))
    if not np.mean(em ** 2) < np.mean(e ** 2):
        return out, False
    out["truth_mean"] = xm
    if "truth_keypoints" in truth:  # finger f is drawn where its partner was
        out["truth_keypoints"] = np.asarray(truth["truth_keypoints"])[:, sym.keypoints.numpy()]
    return out, True


def _sequence_metrics(res: dict, truth: dict, skip: int) -> dict:
    truth, mirrored = scored_truth(res, truth, skip)
    names, tnames, cols = _columns(res, truth)
    T = min(len(res["mean"]), len(truth["truth_mean"]))
    mean, std, x = res["mean"][:T, cols], res["std"][:T, cols], truth["truth_mean"][:T]
    th = np.array([n.startswith("theta") for n in tnames])
    sh = res["is_shape"].astype(bool)[cols]
    first = min(skip, T - 1)
    e = _joint_errors(mean, x, th)
    es = np.abs(mean[-1, sh] - x[-1, sh])
    out = {"frames": T,
           "joint_rmse_deg": float(np.degrees(np.sqrt(np.mean(e[first:] ** 2)))),
           "joint_err_deg": np.degrees(np.abs(e[first:])).ravel(),
           "shape_abs_err_px": {n: float(v) for n, v in zip(np.array(tnames)[sh], es)},
           "shape_abs_err_median_px": float(np.median(es)),
           "shape_coverage_2sigma": float(np.mean(es <= 2 * std[-1, sh])),
           "mirror_labelled": mirrored,
           "not_in_truth": [n for n in names if n not in tnames]}
    if "truth_keypoints" in truth:
        d = np.linalg.norm(res["keypoints"][:T] - truth["truth_keypoints"][:T], axis=-1)
        out["keypoint_err_px"] = float(np.nanmean(d))
    return out


def evaluate(results: str | Path, truth: str | Path, skip_frames: int = 19) -> dict:
    """Metrics of every fitted sequence of ``results`` that has a truth file in ``truth``.

    Returns:
        ``{"sequences": N, "missing": [...], "failed": [...], "joint_rmse_deg": ...,
        "shape_abs_err_median_px": ..., "shape_coverage_2sigma": ..., "keypoint_err_median_px":
        ..., "per_sequence": {name: {...}}, "_errors": {metric: array}}`` (``_errors`` holds
        the per-item errors for a report; not JSON).
    """
    results, truth = Path(results), Path(truth)
    if not results.is_dir():
        raise FileNotFoundError(f"{results}: no such result folder (expected the --out of a fit)")
    if not truth.is_dir():
        raise FileNotFoundError(f"{truth}: no such data-set folder (expected the OUT of "
                                f"torchhand synth)")
    summary = read_summary(results)
    files = sorted(p for p in results.glob("*.npz") if not p.name.startswith("."))
    if not files:
        raise FileNotFoundError(f"{results}: no result files (*.npz); expected a fit's output")
    per, missing = {}, []
    for p in files:
        tp = truth / p.name
        if not tp.exists():
            missing.append(p.stem)
            continue
        t = load_result(tp)
        if "truth_mean" not in t:
            raise ValueError(f"{tp}: no truth_mean array (expected a data set from torchhand "
                             f"synth)")
        per[p.stem] = _sequence_metrics(load_result(p), t, skip_frames)
    if not per:
        raise ValueError(f"{results}: no sequence has a truth file in {truth} (names differ?)")
    jerr = np.concatenate([m.pop("joint_err_deg") for m in per.values()])
    shape_err = np.concatenate([list(m["shape_abs_err_px"].values()) for m in per.values()])
    kp = np.array([m["keypoint_err_px"] for m in per.values() if "keypoint_err_px" in m])
    failed = sorted(k for k, v in summary.get("sequences", {}).items()
                    if v.get("status") == "failed")
    out = {"sequences": len(per), "missing_truth": missing, "failed": failed,
           "joint_rmse_deg": float(np.sqrt(np.mean(np.radians(jerr) ** 2)) * 180 / math.pi),
           "shape_abs_err_median_px": float(np.median(shape_err)),
           "shape_coverage_2sigma": float(np.mean([m["shape_coverage_2sigma"]
                                                   for m in per.values()])),
           "mirror_labelled_fraction": float(np.mean([m["mirror_labelled"]
                                                       for m in per.values()])),
           "per_sequence": per}
    errors = {"joint error (deg)": jerr, "|shape error| (px)": shape_err,
              "joint RMSE per sequence (deg)": np.array([m["joint_rmse_deg"]
                                                          for m in per.values()])}
    if kp.size:
        out["keypoint_err_median_px"] = float(np.median(kp))
        errors["keypoint error per sequence (px)"] = kp
    out["_errors"] = errors
    return out
