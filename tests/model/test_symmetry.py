"""The image symmetry of a mirror-symmetric hand: x and its relabelling give one silhouette."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml

from torchhand.experiments.silhouettes import (
    SilhouetteExperiment,
    _metrics,
    experiment_motion,
)
from torchhand.model.hand import load_model
from torchhand.model.spec import builtin_model_path
from torchhand.model.symmetry import mirror_symmetry
from torchhand.synth import synthesize_motion
from torchhand.synth.silhouettes import render_masks


@pytest.fixture(scope="module")
def two():
    return load_model("two_finger")


def _states(model, B=6, T=12, seed=0):
    """The silhouette experiment's view, fingers sweeping their full range."""
    motion = replace(experiment_motion(SilhouetteExperiment()), flexion_fraction=1.0)
    shape = model.rough_shape() * torch.linspace(0.9, 1.1, B, dtype=torch.float64)[:, None]
    return synthesize_motion(model, shape, T, torch.Generator().manual_seed(seed), motion)


def test_two_finger_swaps_its_fingers_and_negates_abduction(two):
    sym = mirror_symmetry(two)
    assert sym is not None and sym.fingers == (1, 0)
    L = two.layout
    x = torch.randn(3, L.n, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    xm = sym.apply(x)
    assert torch.equal(xm[:, L.index("theta10")], -x[:, L.index("theta20")])
    assert torch.equal(xm[:, L.index("dtheta21")], x[:, L.index("dtheta11")])
    assert torch.equal(xm[:, L.index("r13")], x[:, L.index("r23")])
    assert torch.equal(xm[:, L.palm], x[:, L.palm]) and torch.equal(xm[:, L.t], x[:, L.t])
    assert torch.equal(sym.apply(xm), x)  # an involution
    # same scale |q|², another rotation
    torch.testing.assert_close(xm[:, L.q].norm(dim=-1), x[:, L.q].norm(dim=-1))


def test_the_independent_renderer_draws_both_labellings_pixel_for_pixel(two):
    """The claim the metric rests on, checked with the OpenCV renderer (not the tracker's)."""
    sym = mirror_symmetry(two)
    x = _states(two)
    a = render_masks(two, x, 240, 320, seed=3, ragged=False)
    b = render_masks(two, sym.apply(x), 240, 320, seed=3, ragged=False)
    assert a.sum() > 1000 and np.array_equal(a, b)
    # image keypoints: the same set, relabelled
    flat = x.reshape(-1, two.n)
    k1 = two.keypoints_2d(flat)
    k2 = two.keypoints_2d(sym.apply(flat))
    torch.testing.assert_close(k2[:, [0, 5, 6, 7, 8, 1, 2, 3, 4]], k1, rtol=0, atol=1e-9)


def test_the_constraints_map_onto_themselves(two):
    sym = mirror_symmetry(two)
    x = _states(two).reshape(-1, two.n)
    x = x + 0.3 * torch.randn(x.shape, dtype=x.dtype, generator=torch.Generator().manual_seed(2))
    v1 = two.constraints.violation(x.numpy())
    v2 = two.constraints.violation(sym.apply(x).numpy())
    np.testing.assert_allclose(np.sort(v1, 1), np.sort(v2, 1), atol=1e-9)
    assert (v1 > 0).any()


def test_asymmetric_hands_have_none(tmp_path: Path):
    assert mirror_symmetry(load_model("five_finger")) is None  # the thumb
    spec = yaml.safe_load(builtin_model_path("two_finger").read_text())
    spec["fingers"][1]["joints"][0]["limits"] = [0, 25]  # abduction ranges no longer mirror
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    assert mirror_symmetry(load_model(p)) is None
    spec = yaml.safe_load(builtin_model_path("two_finger").read_text())
    spec["fingers"][1]["base"] = ["0.3 rw", "rh", 0]  # bases no longer mirror
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    assert mirror_symmetry(load_model(p)) is None
    spec = yaml.safe_load(builtin_model_path("two_finger").read_text())
    spec["fingers"][1]["joints"][2]["link"]["thickness"] = 13  # not the partner's capsule
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    assert mirror_symmetry(load_model(p)) is None


def _track(mean, x):
    B, T, n = x.shape
    return SimpleNamespace(mean=mean, std=torch.ones_like(mean),
                           candidates=mean[:, :, None], fingers_seen=torch.zeros(B, T),
                           observed_rows=torch.zeros(B, T))


def test_metrics_score_each_sequence_against_its_nearer_labelling(two):
    sym = mirror_symmetry(two)
    x = _states(two, B=4, T=25)
    est = x.clone()
    est[2:] = sym.apply(x[2:])  # two sequences tracked in the other labelling
    m = _metrics(_track(est, x), x, two)
    assert m["joint_rmse_deg"] == 0.0 and m["mirror_labelled_fraction"] == 0.5
    assert m["joint_rmse_deg_labelled"] > 1.0
    assert m["r13_abs_err_median_px"] == 0.0 and m["candidate_recall"] == 1.0
    # an error shows in both; a labelling is chosen per sequence, not per frame
    est2 = est.clone()
    est2[..., two.layout.theta] += math.radians(4.0)
    m2 = _metrics(_track(est2, x), x, two)
    assert abs(m2["joint_rmse_deg"] - 4.0) < 1e-9
    flip = est.clone()
    flip[:2, 22:] = sym.apply(x[:2, 22:])  # a labelling that changes mid-sequence is an error
    m3 = _metrics(_track(flip, x), x, two)
    assert m3["joint_rmse_deg"] > 1.0
    # candidates: in the sequence's labelling only, or in either (the same silhouette)
    assert m3["candidate_recall"] < 1.0
    assert m3["candidate_recall_either_labelling"] == 1.0
    assert m["candidate_recall_either_labelling"] == 1.0
    assert _metrics(_track(est2, x), x, two)["candidate_recall_either_labelling"] == 1.0
    est3 = est.clone()
    est3[..., two.layout.theta] += math.radians(11.0)
    assert _metrics(_track(est3, x), x, two)["candidate_recall_either_labelling"] == 0.0
    # the recall curve: a candidate 11° off on every joint is a miss at 10°, a hit at 15°
    from torchhand.experiments.silhouettes import RECALL_DEG
    curve = _metrics(_track(est3, x), x, two)["candidate_recall_by_deg"]
    assert [d for d, v in zip(RECALL_DEG, curve) if v == 1.0] == [15.0, 20.0]
    assert [d for d, v in zip(RECALL_DEG, curve) if v == 0.0] == [5.0, 10.0]
    est7 = est.clone()
    est7[..., two.layout.theta] += math.radians(7.0)
    assert _metrics(_track(est7, x), x, two)["candidate_recall_by_deg"] == [0.0, 1.0, 1.0, 1.0]
