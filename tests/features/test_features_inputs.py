"""Degenerate masks, batching, input checks and the result's shapes."""

from __future__ import annotations

import math
from concurrent.futures.process import BrokenProcessPool

import cv2
import numpy as np
import pytest
import torch
from features_synth_hands import draw, five_finger, two_finger

from torchhand.core import ShapeError
from torchhand.features import FeatureConfig, FeatureWorkers, HandFeatures, extract_features
from torchhand.features.cleanup import as_mask_batch
from torchhand.features.extract import _Pending

H, W = 240, 320


def _not_seen(feat: HandFeatures, n: int) -> None:
    assert not feat.valid[n].any() and (feat.confidence[n] == 0).all()
    assert torch.isnan(feat.tip[n]).all() and torch.isnan(feat.axis[n]).all()
    assert torch.isnan(feat.taper[n]).all()
    assert torch.isnan(feat.centreline[n]).all() and not feat.centreline_valid[n].any()
    assert not feat.palm_valid[n] and torch.isnan(feat.palm_center[n]).all()
    assert not feat.palm_lines_valid[n].any() and torch.isnan(feat.palm_lines[n]).all()
    assert (feat.palm_lines_confidence[n] == 0).all()
    assert not feat.wrist_valid[n] and feat.wrist_confidence[n] == 0
    assert torch.isnan(feat.wrist[n]).all() and not feat.forearm[n]


def _shapes():
    disk = np.zeros((H, W), np.uint8)
    cv2.circle(disk, (160, 120), 70, 1, -1)
    square = np.zeros((H, W), np.uint8)
    square[50:190, 90:230] = 1
    turned = np.zeros((H, W), np.uint8)
    box = cv2.boxPoints(((160, 120), (120, 100), 35)).astype(np.int32)
    cv2.fillConvexPoly(turned, box, 1)
    ellipse = np.zeros((H, W), np.uint8)
    cv2.ellipse(ellipse, (160, 120), (100, 55), 20, 0, 360, 1, -1)
    speck = np.zeros((H, W), np.uint8)
    speck[3:7, 3:7] = 1
    return [np.zeros((H, W), np.uint8), np.ones((H, W), np.uint8), disk, square, turned,
            ellipse, speck]


def test_no_protrusion_is_not_seen_without_error():
    masks = np.stack(_shapes())
    feat = extract_features(masks)
    for n in range(len(masks)):
        _not_seen(feat, n)
    assert len(feat.contours[0]) == 0 and feat.contours[2].shape[1] == 2


def test_result_shapes_and_ranges():
    cfg = FeatureConfig(max_protrusions=6, centreline_points=16, dtype=torch.float64)
    hands = [two_finger(), five_finger(30.0)]
    feat = extract_features(np.stack([draw(h) for h in hands]), cfg)
    N, P, L = 2, 6, 16
    expect = {"valid": (N, P), "confidence": (N, P), "tip": (N, P, 2), "base": (N, P, 2),
              "length": (N, P), "width": (N, P), "taper": (N, P), "axis": (N, P, 2),
              "axis_rms": (N, P),
              "centreline": (N, P, L, 2), "centreline_valid": (N, P, L), "palm_valid": (N,),
              "palm_center": (N, 2), "palm_radius": (N,), "palm_confidence": (N,),
              "direction": (N, 2), "palm_lines": (N, 2, 2), "palm_lines_valid": (N, 2),
              "palm_lines_confidence": (N, 2), "wrist": (N, 2), "wrist_valid": (N,),
              "wrist_confidence": (N,), "forearm": (N,), "masks": (N, H, W)}
    tensors = feat.tensors()
    assert set(tensors) == set(expect)
    for k, shape in expect.items():
        assert tuple(tensors[k].shape) == shape, k
        if tensors[k].is_floating_point():
            assert tensors[k].dtype == torch.float64, k
    for k in ("confidence", "palm_confidence", "palm_lines_confidence", "wrist_confidence"):
        assert ((tensors[k] >= 0) & (tensors[k] <= 1)).all(), k
    assert feat.n_fingers.tolist() == [2, 5]
    # centreline: first = base, last = tip, evenly spaced
    k = 0
    cl = feat.centreline[0, k]
    assert torch.allclose(cl[0], feat.base[0, k]) and torch.allclose(cl[-1], feat.tip[0, k])
    step = (cl[1:] - cl[:-1]).norm(dim=-1)  # even in arc length: chords a hair shorter at bends
    assert torch.allclose(step, step.mean().expand_as(step), atol=0.05)
    assert step.sum().item() == pytest.approx(feat.length[0, k].item(), rel=5e-3)
    # directions: axis from base toward tip, palm lines and direction toward the fingers
    a = feat.axis[0, k, 0]
    d = torch.stack([torch.cos(a), torch.sin(a)])
    assert (d @ (feat.tip[0, k] - feat.base[0, k])) > 0
    for s in range(2):
        a = feat.palm_lines[1, s, 0]
        assert torch.stack([torch.cos(a), torch.sin(a)]) @ feat.direction[1] > 0.9
    assert len(feat) == 2 and feat[1].valid.shape == (1, P) and len(feat[-1].contours) == 1


def test_batched_equals_one_at_a_time():
    masks = [draw(two_finger(20.0)), _shapes()[2], draw(five_finger(-45.0)),
             np.zeros((H, W), np.uint8)]
    batch = extract_features(np.stack(masks))
    for n, m in enumerate(masks):
        one = extract_features(m[None])
        for k, v in one.tensors().items():
            b = batch.tensors()[k][n:n + 1]
            if v.is_floating_point():
                assert torch.equal(torch.isnan(v), torch.isnan(b)), k
                assert torch.allclose(v.nan_to_num(), b.nan_to_num(), atol=1e-4, rtol=1e-6), k
            else:
                assert torch.equal(v, b), k
        np.testing.assert_array_equal(one.contours[0], batch.contours[n])


def test_input_forms_agree():
    m = draw(two_finger(-30.0))
    ref = extract_features(m[None])
    for form in (m[None].astype(np.uint8), m[None].astype(np.uint8) * 255,
                 m[None].astype(np.float32), torch.from_numpy(m[None]),
                 torch.from_numpy(m[None].astype(np.float64))):
        got = extract_features(form)
        assert torch.equal(got.valid, ref.valid)
        assert torch.allclose(got.tip.nan_to_num(), ref.tip.nan_to_num())


def test_mask_batch_forms_give_the_same_0_1_array():
    """Every accepted form gives the same C-contiguous uint8 0/1 batch; a contiguous bool or
    0/1 uint8 one is passed on without a copy, and a strided one is copied."""
    m = draw(two_finger(-30.0))[None].astype(bool)
    ref = m.astype(np.uint8)
    forms = (m, ref, ref * 255, m.astype(np.float32), m.astype(np.int64), torch.from_numpy(m),
             np.repeat(ref, 2, axis=2)[:, :, ::2])
    for form in forms:
        got = as_mask_batch(form)
        assert got.dtype == np.uint8 and got.flags["C_CONTIGUOUS"]
        assert np.array_equal(got, ref)
    assert np.shares_memory(as_mask_batch(m), m) and np.shares_memory(as_mask_batch(ref), ref)
    assert not np.shares_memory(as_mask_batch(forms[-1]), forms[-1])
    assert not np.shares_memory(as_mask_batch(ref * 255), ref)


def test_soft_and_grey_masks_are_the_hand_above_half():
    """A renderer's anti-aliased mask, as uint8 grey levels 0-255 or as floats in [0, 1], is
    the hand where it is above half (> 127, > 0.5): its features are those of that threshold,
    and pure 0/255 masks are what they were."""
    hi = np.zeros((240, 320), np.uint8)
    cv2.ellipse(hi, (160, 150), (60, 40), 20, 0, 360, 255, -1, cv2.LINE_AA)
    cv2.line(hi, (170, 120), (215, 25), 255, 18, cv2.LINE_AA)
    cv2.line(hi, (140, 125), (110, 30), 255, 16, cv2.LINE_AA)
    grey = hi[None]
    assert len(np.unique(grey)) > 10  # anti-aliased: many grey levels on the edge
    want = (grey > 127).astype(np.uint8)
    assert np.array_equal(as_mask_batch(grey), want)
    soft = grey.astype(np.float32) / 255
    assert np.array_equal(as_mask_batch(soft), (soft > 0.5).astype(np.uint8))
    assert np.array_equal(as_mask_batch(soft), want)  # k/255 > 0.5 exactly where k > 127
    assert np.array_equal(as_mask_batch(want * 255), want)
    _same(extract_features(grey), extract_features(want))
    _same(extract_features(torch.from_numpy(soft)), extract_features(want))


@pytest.mark.parametrize("bad, err, match", [
    (np.zeros((H, W), bool), ShapeError, r"masks: expected \(N, H, W\).*mask\[None\]"),
    (np.zeros((1, 2, H, W), bool), ShapeError, r"masks: expected \(N, H, W\), got \(1, 2"),
    (np.full((1, 8, 8), 2, np.int64), ValueError, r"masks: expected binary values 0/1.*2"),
    (np.full((1, 8, 8), 1.5, np.float32), ValueError, r"float values in \[0, 1\].*float32.*1\.5"),
    (np.full((1, 8, 8), -0.1), ValueError, r"float values in \[0, 1\].*-0\.1"),
    (np.array([[[0, 1, 7]] * 3], np.uint8), ValueError,
     r"0/1 \(or grey levels 0-255 for uint8\).*7"),
    (np.full((1, 8, 8), math.nan), ValueError, r"float values in \[0, 1\].*nan"),
    ([[0, 1]], TypeError, "masks: expected a NumPy array or torch.Tensor"),
    (np.zeros((1, 8, 8), complex), TypeError, "bool, integer or float"),
])
def test_bad_masks_are_named(bad, err, match):
    with pytest.raises(err, match=match):
        extract_features(bad)


def test_bad_config():
    with pytest.raises(TypeError, match="config: expected a FeatureConfig"):
        extract_features(np.zeros((1, 8, 8), bool), config={"max_protrusions": 3})
    with pytest.raises(ValueError, match="palm_open_ratio"):
        FeatureConfig(palm_open_ratio=2.0)
    with pytest.raises(ValueError, match="smooth_sigma"):
        FeatureConfig(smooth_sigma=0.0)


def _same(a, b):
    for k, v in a.tensors().items():
        assert torch.equal(torch.nan_to_num(v), torch.nan_to_num(b.tensors()[k])), k
    assert torch.equal(a.masks, b.masks)
    assert all(np.array_equal(p, q) for p, q in zip(a.contours, b.contours))


def test_worker_processes_equal_this_process():
    """Two spawned workers, batches submitted ahead and split unevenly, give the features of
    extract_features, image for image; a small batch stays in this process."""
    masks = np.stack([draw(two_finger()), draw(five_finger()), draw(five_finger(60)),
                      np.zeros((H, W), np.uint8)] * 3)[:11]
    want = extract_features(masks)
    with FeatureWorkers(FeatureConfig(workers=2), min_batch=4) as pool:
        first, second = pool.submit(masks), pool.submit(masks[::-1].copy())
        assert first.parts is not None and len(first.parts) == 2
        _same(first.result(), want)
        _same(second.result(), extract_features(masks[::-1].copy()))
        small = pool.submit(masks[:3])
        assert small.parts is None
        _same(small.result(), extract_features(masks[:3]))
    with pytest.raises(ValueError, match="workers"):
        FeatureConfig(workers=-1)
    with pytest.raises(ValueError, match="workers"):
        FeatureWorkers(workers=-2)


def test_dead_workers_fall_back_to_this_process_with_a_warning():
    class Dead:
        def result(self):
            raise BrokenProcessPool("a worker died")

    masks = np.stack([draw(two_finger()), draw(five_finger())] * 2)
    pool = FeatureWorkers(FeatureConfig(workers=2), min_batch=2)
    pending = _Pending(as_mask_batch(masks), pool, [Dead()])  # what a dead worker leaves
    with pytest.warns(RuntimeWarning, match="worker processes failed"):
        got = pending.result()
    _same(got, extract_features(masks))
    assert pool.submit(masks).parts is None  # from now on in this process


def test_features_of_a_subset_of_images_by_index_tensor():
    hand = draw(two_finger()).astype(np.uint8)
    m = np.zeros((3,) + hand.shape, np.uint8)
    m[0] = hand
    m[2, 30:90, 40:100] = 1  # a blob, no fingers
    feats = extract_features(m)
    for idx in (torch.tensor([2, 0]), torch.tensor([True, False, True])):
        sub = feats[idx]
        order = [2, 0] if idx.dtype != torch.bool else [0, 2]
        assert len(sub) == 2
        for k, v in sub.tensors().items():
            torch.testing.assert_close(v, getattr(feats, k)[order], equal_nan=True, msg=k)
        assert all(a is feats.contours[j] for a, j in zip(sub.contours, order))
    with pytest.raises(IndexError, match="index tensor"):
        feats[torch.zeros(2, 2, dtype=torch.long)]
