"""Protrusion-guided finger proposals: the table's keypoints, the picks, and the search."""

from __future__ import annotations

import math

import pytest
import torch

from torchhand.coarse.proposals import FingerProposals
from torchhand.coarse.search import CoarseConfig, CoarseMatcher, block_search
from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.features import extract_features
from torchhand.model import Camera, load_model
from torchhand.synth import render_masks, synthesize_motion

F64 = torch.float64


@pytest.fixture(scope="module")
def scene(model):
    """Three-quarter views of two_finger with visible fingers, and their masks."""
    x = synthesize_motion(model, model.rough_shape().expand(4, -1), 6,
                          torch.Generator().manual_seed(5),
                          experiment_motion(SilhouetteExperiment(yaw_deg=30.0)))[:, -1]
    masks = render_masks(model, x[:, None], 240, 320, seed=0, ragged=False)[:, 0]
    return x, masks


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_table_keypoints_equal_the_kinematics(name):
    """Keypoints are linear in the link lengths: the table's einsum equals full FK."""
    m = load_model(name)
    L = m.layout
    fp = FingerProposals(m, configs=64)
    g = torch.Generator().manual_seed(0)
    x = torch.zeros(3, L.n, dtype=F64)
    x[:, L.q] = torch.randn(3, 4, generator=g, dtype=F64)
    x[:, L.t] = 100 * torch.rand(3, 2, generator=g, dtype=F64)
    x[:, L.shape] = m.rough_shape() * (0.8 + 0.4 * torch.rand(3, L.shape.stop - L.shape.start,
                                                               generator=g, dtype=F64))
    kp = fp.keypoints(x)  # (B, F, C, S+1, 2)
    for c in (0, 17, 63):
        xc = x.clone()
        xc[:, L.theta] = fp.theta[c]
        ref = m.keypoints_2d(xc)
        for f, idx in enumerate(fp.kp):
            torch.testing.assert_close(kp[:, f, c], ref[:, idx], rtol=0, atol=1e-9)
    table = torch.zeros(64, L.n, dtype=F64)
    table[:, L.theta], table[:, L.shape] = fp.theta, m.rough_shape()
    assert m.constraints.violation(table.numpy()).max() < 1e-6  # inside the pose constraints


def test_each_finger_gets_a_proposal_on_its_protrusion(model, scene):
    x, masks = scene
    feats = extract_features(masks)
    fp = FingerProposals(model, configs=2048)
    theta, valid = fp.propose(x, feats, per_protrusion=2)
    B, F, M, J = theta.shape
    assert (B, F, J) == (4, 2, 4) and valid.shape == (B, F, M)
    P = M // 2  # the slots up to the last one any image fills; the rest are empty
    assert feats.valid[:, :P].any(0)[-1] and not feats.valid[:, P:].any()
    assert torch.equal(valid[:, 0], feats.valid[:, :P].repeat_interleave(2, 1))
    # the proposals' fingertips at the true palm pose, against the true fingertips
    tips = model.keypoints_2d(x)[:, fp.kp[:, -1]]  # (B, F, 2)
    for f in range(F):
        xs = x[:, None].expand(B, M, -1).clone()
        xs[..., fp.cols[f]] = theta[:, f]
        pt = model.keypoints_2d(xs.reshape(B * M, -1))[:, fp.kp[f][-1]].reshape(B, M, 2)
        d = (pt - tips[:, f, None]).norm(dim=-1).masked_fill(~valid[:, f], math.inf)
        seen = (feats.tip[:, :, None].to(F64) - tips[:, None]).norm(dim=-1).amin(1) < 4
        assert (d.amin(1)[seen[:, f]] < 6.0).all(), d.amin(1)
    # S starts: each start gets the proposals of its own pose
    th2, va2 = fp.propose(x[:, None].expand(-1, 2, -1), feats, per_protrusion=2)
    assert torch.equal(th2[:, 1], theta) and torch.equal(va2[:, 0], valid)


def test_the_search_moves_a_misplaced_finger_onto_its_protrusion(model, scene):
    """Finger 2 starts on finger 1's place; random draws around it miss, a proposal does not."""
    x, masks = scene
    feats = extract_features(masks)
    L = model.layout
    cols1 = [L.index(f"theta1{j}") for j in range(4)]
    cols2 = [L.index(f"theta2{j}") for j in range(4)]
    start = x.clone()
    start[:, cols2] = 0.0
    start[:, L.index("theta20")] = 0.0
    start[:, cols2[1:]] = x[:, cols1[1:]] + 0.8  # far off: curled
    matcher = CoarseMatcher(model, CoarseConfig())
    target = matcher.target(torch.as_tensor(masks))
    std = torch.full((4, 8), math.radians(3.0), dtype=F64)
    fp = FingerProposals(model, configs=2048)
    prop = fp.propose(start[:, None], feats)
    e0 = matcher.energy(start[:, None].float(), target)[:, 0]
    plain = block_search(matcher, start[:, None].float(), target, 8,
                         torch.Generator().manual_seed(0), rounds=1, std=std.float())
    guided = block_search(matcher, start[:, None].float(), target, 8,
                          torch.Generator().manual_seed(0), rounds=1, std=std.float(),
                          proposals=prop)
    assert (guided.energy[:, 0] <= plain.energy[:, 0]).all()
    assert (guided.energy[:, 0] < plain.energy[:, 0]).sum() >= 3
    e_true = matcher.energy(x[:, None].float(), target)[:, 0]
    err = torch.rad2deg((guided.x[:, 0, cols2].double() - x[:, cols2]).abs()).amax(-1)
    assert (guided.energy[:, 0] - e_true < 0.5 * (e0 - e_true)).all()
    assert (err < 25).float().mean() >= 0.75, err
    # proposals that are all invalid change nothing
    off = (prop[0], torch.zeros_like(prop[1]))
    same = block_search(matcher, start[:, None].float(), target, 8,
                        torch.Generator().manual_seed(0), rounds=1, std=std.float(),
                        proposals=off)
    assert torch.equal(same.x, plain.x) and torch.equal(same.energy, plain.energy)


@pytest.mark.parametrize("camera", [None, Camera("orthographic", 1.5),
                                    Camera("perspective", focal_px=250.0,
                                           principal_point=(159.5, 119.5))])
def test_starts_of_one_shape_equal_each_start_alone(model, scene, camera):
    """Starts of one hand (palm poses around one pose, its shape) take their keypoints from
    the table once per sequence and each start's camera matrix: the picks equal each start's
    own :meth:`propose` (float64; ties are measure-zero). A sequence whose starts' shapes
    differ takes the general path, and the others' are as in a batch of their own; the
    pinhole camera always takes the general path."""
    m = model if camera is None else model.with_camera(camera)
    x, masks = scene
    feats = extract_features(masks)
    fp = FingerProposals(m, configs=512)
    L = m.layout
    g = torch.Generator().manual_seed(2)
    B, S = x.shape[0], 6
    xs = x[:, None].expand(B, S, -1).clone()
    xs[..., L.t] += 4 * torch.randn(B, S, 2, generator=g, dtype=F64)
    xs[..., L.q] += 0.05 * torch.randn(B, S, 4, generator=g, dtype=F64)
    xs[..., L.theta] += 0.2 * torch.randn(B, S, 8, generator=g, dtype=F64)
    th, va = fp.propose(xs, feats)
    assert bool(fp._one_linear_shape(xs).all()) == (camera is None or not camera.is_perspective)
    for s in range(S):
        t1, v1 = fp.propose(xs[:, s], feats)
        assert torch.equal(th[:, s], t1) and torch.equal(va[:, s], v1)
    mixed = xs.clone()
    mixed[1, 3, fp.links[0, 0]] *= 1.1  # one start of sequence 1 another length
    tm, vm = fp.propose(mixed, feats)
    assert fp._one_linear_shape(mixed).tolist() == [not m.camera.is_perspective, False] + \
        [not m.camera.is_perspective] * (B - 2)
    for b in range(B):  # the slots another image fills are empty here
        tb, vb = fp.propose(mixed[b:b + 1], _rows(feats, b))
        Mb = tb.shape[3]
        assert torch.equal(tm[b, :, :, :Mb], tb[0]) and torch.equal(vm[b, :, :, :Mb], vb[0])
        assert not vm[b, :, :, Mb:].any()


def _rows(feats, b):
    """The features the proposals read, of image b alone."""
    class One:
        tip = feats.tip[b:b + 1]
        axis = feats.axis[b:b + 1]
        valid = feats.valid[b:b + 1]
    return One


def test_the_image_matrix_is_the_linear_cameras_projection():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(5, 4, generator=g, dtype=F64)
    t = torch.randn(5, 2, generator=g, dtype=F64)
    p = 30 * torch.randn(5, 7, 3, generator=g, dtype=F64)
    for cam in (Camera(), Camera("orthographic", 1.5)):
        M = cam.image_matrix(q)
        assert M.shape == (5, 2, 3)
        torch.testing.assert_close(p @ M.mT + t[:, None], cam.project(t, q, p), rtol=0,
                                   atol=1e-10)
    with pytest.raises(ValueError, match="image_matrix"):
        Camera("perspective", focal_px=250.0).image_matrix(q)
