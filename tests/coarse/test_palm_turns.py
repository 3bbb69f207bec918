"""Turns of the whole hand (palm redrawn, fingers re-fitted) and the refinement's ``keep``."""

from __future__ import annotations

import math

import pytest
import torch

from torchhand.coarse.candidates import normal_draws, project_to_constraints
from torchhand.coarse.proposals import FingerProposals
from torchhand.coarse.search import (CoarseConfig, CoarseMatcher, CoarseResult, distinct_top,
                                     merge, palm_turns)
from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.features import extract_features
from torchhand.synth import render_masks, synthesize_motion

F64 = torch.float64
D = 12


def _turn(q: torch.Tensor, axis, deg: float) -> torch.Tensor:
    """Quaternions (w, x, y, z) ``q`` (B, 4) composed with a turn of ``deg`` about ``axis``."""
    a = torch.tensor(axis, dtype=q.dtype) / math.sqrt(sum(v * v for v in axis))
    h = math.radians(deg) / 2
    r = torch.cat([torch.tensor([math.cos(h)], dtype=q.dtype), math.sin(h) * a])
    w1, v1 = r[0], r[1:]
    w2, v2 = q[:, :1], q[:, 1:]
    return torch.cat([w1 * w2 - (v1 * v2).sum(-1, keepdim=True),
                      w1 * v2 + w2 * v1 + torch.linalg.cross(v1.expand_as(v2), v2)], -1)


@pytest.fixture(scope="module")
def scene(model):
    """Three-quarter views of two_finger; centres with the palm turned 8° out of the image
    plane and the fingers flexed 6° more (inside the constraints), as a candidate that made up
    for a turned palm."""
    x = synthesize_motion(model, model.rough_shape().expand(4, -1), 6,
                          torch.Generator().manual_seed(5),
                          experiment_motion(SilhouetteExperiment(yaw_deg=30.0)))[:, -1]
    masks = render_masks(model, x[:, None], 240, 320, seed=0, ragged=False)[:, 0]
    L = model.layout
    centre = x.clone()
    centre[:, L.q] = _turn(x[:, L.q], (1.0, 0.0, 0.0), 8.0)
    flex = [L.index(f"theta{f}{j}") for f in (1, 2) for j in (1, 2, 3)]
    centre[:, flex] += math.radians(6.0)
    centre = project_to_constraints(model, centre)
    matcher = CoarseMatcher(model, CoarseConfig())
    return x, masks, centre, matcher, matcher.target(torch.as_tensor(masks), F64)


def _std(model, centre):
    q = centre[:, model.layout.q]
    return torch.cat([torch.full((len(q), 2), 2.0, dtype=q.dtype),
                      q.norm(dim=-1, keepdim=True).expand(-1, 4) * 0.08], -1)


def test_turns_without_proposals_are_the_palm_draws(model, scene):
    """Without proposals a turn is the centre with (t, q) moved by the prior-ordered normal
    draws (the zero draw left out) times the std: fingers and shape untouched, sorted by
    their energy, which is the matcher's."""
    _, _, centre, matcher, target = scene
    L = model.layout
    std = _std(model, centre)
    out = palm_turns(matcher, centre, target, D, torch.Generator().manual_seed(3), std, None)
    z = normal_draws(D + 1, 6, torch.Generator().manual_seed(3), F64)[1:]
    ref = centre[:, None].repeat(1, D, 1)
    ref[..., L.t.start:L.q.stop] += z * std[:, None]
    e_ref = matcher.energy(ref, target)
    order = e_ref.argsort(1)
    ref, e_ref = ref.gather(1, order[..., None].expand(-1, -1, model.n)), e_ref.gather(1, order)
    torch.testing.assert_close(out.x, ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.energy, e_ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.log_score, -e_ref / matcher.config.temperature)


def test_refitted_fingers_lower_every_turn_and_open_lower_minima(model, scene):
    """Re-fitting the fingers changes only the joints and never raises a turn's energy; the
    turns refined beside the centre end no higher than the centre refined alone (its own
    refinement is among them), and with the last-iterate rule strictly lower on most of these
    centres. Batched equals one sequence at a time."""
    x, masks, centre, matcher, target = scene
    L = model.layout
    feats = extract_features(masks)
    fp = FingerProposals(model, configs=1024)
    std = _std(model, centre)
    plain = palm_turns(matcher, centre, target, D, torch.Generator().manual_seed(3), std, None)
    out = palm_turns(matcher, centre, target, D, torch.Generator().manual_seed(3), std,
                     lambda s: fp.propose(s, feats))
    assert (out.energy <= plain.energy + 1e-12).all()  # sorted, each no worse than its start
    assert (out.energy[:, :-1] <= out.energy[:, 1:]).all()
    # each turn keeps one of the drawn palm poses and the centre's shape
    palm = slice(L.t.start, L.q.stop)
    gap = (out.x[:, :, None, palm] - plain.x[:, None, :, palm]).abs().amax(-1)
    assert (gap.amin(-1) < 1e-12).all()
    torch.testing.assert_close(out.x[..., L.shape], centre[:, None, L.shape].expand(-1, D, -1))
    assert (out.x[..., L.theta] != plain.x[..., L.theta]).any()  # some fingers did move
    e0 = matcher.energy(centre[:, None], target)
    start = CoarseResult(centre[:, None], -e0 / matcher.config.temperature, e0,
                         torch.ones(len(x), dtype=torch.long))
    refined = {}  # per iterate rule: (the centre alone, the pool)
    for rule in (True, False):
        m = CoarseMatcher(model, CoarseConfig(refine_best_iterate=rule))
        refined[rule] = (m.refine(start, target, steps=16),
                         m.refine(merge(start, out), target, steps=16, keep=4))
        alone, pool = refined[rule]
        assert (pool.energy[:, 0] <= alone.energy[:, 0] + 1e-12).all()
    alone, pool = refined[False]
    # ending at the last iterate, the centre alone stays in the minimum its bent joints made
    # up for the turned palm in; ending at the best one it reaches these centres' minima too,
    # so there the turns bring diversity, not depth (whole runs: see track_palm_turns)
    assert (pool.energy[:, 0] < alone.energy[:, 0] - 1e-3).sum() >= 2, (pool.energy, alone.energy)
    for b in range(len(x)):
        tb = matcher.target(torch.as_tensor(masks[b:b + 1]), F64)
        one = palm_turns(matcher, centre[b:b + 1], tb, D, torch.Generator().manual_seed(3),
                         std[b:b + 1], lambda s: fp.propose(s, feats[b:b + 1]))
        torch.testing.assert_close(one.x[0], out.x[b], rtol=0, atol=1e-9)
        torch.testing.assert_close(one.energy[0], out.energy[b], rtol=0, atol=1e-9)


def test_refine_keeps_the_best_distinct_of_a_larger_pool(model, scene):
    """``keep`` reduces a pool (e.g. the kept candidates and the turns) to its best distinct
    ``keep``: without steps exactly :func:`distinct_top` of the pool, with steps no worse at
    the top than the best of the pool, sorted, and pairwise apart by the rule."""
    _, _, centre, matcher, target = scene
    L = model.layout
    std = _std(model, centre)
    turns = palm_turns(matcher, centre, target, D, torch.Generator().manual_seed(3), std, None)
    e0 = matcher.energy(centre[:, None], target)
    start = CoarseResult(centre[:, None], -e0 / matcher.config.temperature, e0,
                         torch.ones(len(centre), dtype=torch.long))
    pool = merge(start, turns)
    assert pool.x.shape[1] == D + 1 and torch.equal(pool.evaluated, start.evaluated
                                                     + turns.evaluated)
    radius = math.radians(matcher.config.distinct_deg)
    joints = torch.arange(L.theta.start, L.theta.stop)
    same = matcher.refine(pool, target, steps=0, keep=4)
    idx = distinct_top(pool.x, pool.log_score, 4, radius, joints)
    torch.testing.assert_close(same.x, pool.x.gather(1, idx[..., None].expand(-1, -1, model.n)))
    assert matcher.refine(pool, target, steps=0) is pool
    res = matcher.refine(pool, target, steps=4, keep=4)
    assert res.x.shape == (len(centre), 4, model.n)
    assert (res.log_score[:, :-1] >= res.log_score[:, 1:]).all()
    assert (res.energy[:, 0] <= pool.energy.amin(1) + 1e-12).all()
    th = res.x[..., L.theta]
    gap = (th[:, :, None] - th[:, None]).abs().amax(-1)[:, ~torch.eye(4, dtype=torch.bool)]
    assert (gap >= radius).all()
