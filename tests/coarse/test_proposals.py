"""Protrusion-guided finger proposals: the table's keypoints, the picks, and the search."""

from __future__ import annotations

import math

import pytest
import torch

from torchhand.coarse.proposals import FingerProposals
from torchhand.coarse.search import CoarseConfig, CoarseMatcher, block_search
from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.features import extract_features
from torchhand.model import load_model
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
