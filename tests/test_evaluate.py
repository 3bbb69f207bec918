"""``torchhand eval``'s scoring of one sequence against its truth (:mod:`torchhand.evaluate`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchhand.evaluate import _sequence_metrics
from torchhand.model.hand import load_model
from torchhand.model.symmetry import mirror_symmetry
from torchhand.synth import Motion, synthesize_motion


@pytest.fixture(scope="module")
def truth():
    """A two_finger sequence's truth as ``torchhand synth`` writes it."""
    m = load_model("two_finger")
    g = torch.Generator().manual_seed(3)
    x = synthesize_motion(m, m.rough_shape()[None], 25, g,
                          Motion(scale=0.8, wrist=(160.0, 215.0)))[0]  # (T, n) float64
    return m, x, {"truth_mean": x.numpy(), "truth_names": np.array(m.layout.names),
                  "truth_keypoints": m.keypoints_2d(x).numpy()}


def _result(m, est: torch.Tensor, silhouettes: bool, extra: bool = True) -> dict:
    """A result file's arrays for estimates ``est`` (T, n): a silhouette fit's carry
    ``resampled`` and the palm's corner cut ``rc`` after the shape (``extra``)."""
    L = m.layout
    names = list(L.names)
    mean, is_shape = est.numpy(), np.zeros(L.n, bool)
    is_shape[L.shape] = True
    if extra:
        names.append("rc")
        mean = np.concatenate([mean, np.full((len(mean), 1), 0.1)], 1)
        is_shape = np.append(is_shape, True)
    out = {"mean": mean, "std": np.full_like(mean, 0.5), "names": np.array(names),
           "is_shape": is_shape, "keypoints": m.keypoints_2d(est).numpy(),
           "model": np.array("two_finger")}
    if silhouettes:
        out["resampled"] = np.array(1.0)
    return out


def test_a_silhouette_fit_in_the_mirror_labelling_is_scored_in_it(truth):
    """Estimates that are the truth in its other labelling (the same silhouettes) score zero
    error on every joint, shape entry and keypoint: the keypoints are compared finger to
    partner finger, which the model's own projection of the mirrored states checks here; the
    result's ``rc``, which the truth lacks, is named, not compared."""
    m, x, t = truth
    sym = mirror_symmetry(m)
    got = _sequence_metrics(_result(m, sym.apply(x), silhouettes=True), t, skip=5)
    assert got["mirror_labelled"] and got["not_in_truth"] == ["rc"]
    assert got["joint_rmse_deg"] < 1e-9 and got["shape_abs_err_median_px"] < 1e-9
    assert got["keypoint_err_px"] < 1e-9 and got["shape_coverage_2sigma"] == 1.0
    assert max(got["shape_abs_err_px"].values()) < 1e-9
    plain = _sequence_metrics(_result(m, x, silhouettes=True, extra=False), t, skip=5)
    assert not plain["mirror_labelled"] and plain["not_in_truth"] == []
    assert plain["joint_rmse_deg"] < 1e-9 and plain["keypoint_err_px"] < 1e-9


def test_a_keypoint_fit_is_scored_as_labelled(truth):
    """Keypoints name their fingers: a keypoint fit in the other labelling is wrong, and its
    errors say so (no mirror scoring without ``resampled``)."""
    m, x, t = truth
    sym = mirror_symmetry(m)
    got = _sequence_metrics(_result(m, sym.apply(x), silhouettes=False, extra=False), t, skip=5)
    assert not got["mirror_labelled"]
    assert got["joint_rmse_deg"] > 5.0 and got["keypoint_err_px"] > 5.0


def test_the_truths_parameters_must_be_in_the_result(truth):
    m, x, t = truth
    res = _result(m, x, silhouettes=True, extra=False)
    keep = [i for i, n in enumerate(res["names"]) if n != "r13"]
    res.update(mean=res["mean"][:, keep], std=res["std"][:, keep],
               names=res["names"][keep], is_shape=res["is_shape"][keep])
    with pytest.raises(ValueError, match=r"the truth's \['r13'\] are not in the result"):
        _sequence_metrics(res, t, skip=5)


def test_joint_errors_wrap(truth):
    """An estimate a full turn off on a joint is no error."""
    m, x, t = truth
    est = x.clone()
    est[:, m.layout.theta.start] += 2 * math.pi
    got = _sequence_metrics(_result(m, est, silhouettes=False, extra=False), t, skip=0)
    assert got["joint_rmse_deg"] < 1e-9
