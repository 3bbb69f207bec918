"""Coarse stage and the silhouette tracker: candidates, correspondence, end to end."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from tests._helpers.scenes import tracked_model
from torchhand.coarse.candidates import (
    SearchPrior,
    normal_draws,
    pose_index,
    prior_candidates,
    project_to_constraints,
)
from torchhand.coarse.correspondence import FingerTable, SilhouetteObservations
from torchhand.coarse.search import CoarseConfig, CoarseMatcher, downsample_masks
from torchhand.features import extract_features
from torchhand.model import load_model
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker
from torchhand.tracker import initial_belief

F64 = torch.float64


@pytest.fixture(scope="module")
def clip(model):
    g = torch.Generator().manual_seed(3)
    x = synthesize_motion(model, model.rough_shape().expand(3, -1), 4, g,
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    return x, render_masks(model, x, 240, 320, seed=0, ragged=False)


def test_projection_lands_inside_the_constraints(model):
    g = torch.Generator().manual_seed(0)
    x = torch.zeros(64, model.n, dtype=F64)
    x[:, model.layout.shape] = model.rough_shape()
    x[:, model.layout.theta] = torch.randn(64, 8, generator=g, dtype=F64) * 1.5
    p = project_to_constraints(model, x, iterations=50)
    assert model.constraints.violation(p.numpy()).max() < 1e-6
    inside = project_to_constraints(model, p)
    torch.testing.assert_close(inside, p, rtol=0, atol=1e-12)  # feasible points stay put


def test_projection_of_a_batch_is_each_row_projected_alone(model):
    """Rows leave the iteration as they come inside (the rest iterate on): a batch mixing
    feasible rows, rows one step from feasible and rows that need many steps gives each row
    what projecting it alone gives, with every iteration budget."""
    g = torch.Generator().manual_seed(1)
    x = torch.zeros(48, model.n, dtype=F64)
    shape = model.rough_shape()
    x[:, model.layout.shape] = shape
    x[:, model.layout.theta] = torch.randn(48, 8, generator=g, dtype=F64) * 1.5
    # the length ratios make half the rows take 30-40 iterations (the joints alone, one)
    x[1::2, model.layout.shape] = shape * (1 + 0.3 * torch.randn(24, len(shape), generator=g,
                                                                 dtype=F64))
    x[::3] = project_to_constraints(model, x[::3], iterations=60)  # some already inside
    for its in (1, 3, 33, 40):
        batch = project_to_constraints(model, x.reshape(4, 12, -1), iterations=its)
        alone = torch.cat([project_to_constraints(model, x[i:i + 1], iterations=its)
                           for i in range(len(x))])
        torch.testing.assert_close(batch.reshape(48, -1), alone, rtol=0, atol=1e-12)
        assert not torch.equal(batch.reshape(48, -1), x)


def test_prior_candidates_are_ordered_and_start_at_the_prediction(model, clip):
    x, _ = clip
    L = model.layout
    mean, cov = initial_belief(model, x[:, 0, L.pose].clone(), model.rough_shape(),
                               PipelineConfig().tracker)
    g = torch.Generator().manual_seed(1)
    cand, prior = prior_candidates(model, mean, cov, 32, g)
    assert cand.shape == (3, 32, model.n)
    torch.testing.assert_close(cand[:, 0], project_to_constraints(model, mean))
    assert (prior[:, 1:] <= prior[:, :-1] + 1e-12).all()
    assert model.constraints.violation(cand.reshape(-1, model.n).numpy()).max() < 1e-6
    other = pose_index(model)
    rest = torch.ones(model.n, dtype=torch.bool)
    rest[other] = False
    assert torch.equal(cand[..., rest], mean[:, None, rest].expand(-1, 32, -1))
    z = normal_draws(512, 4, torch.Generator().manual_seed(2))
    assert abs(float(z[1:].mean())) < 0.05 and abs(float(z[1:].std()) - 1) < 0.05


def test_downsampling_matches_opencv_area_resize():
    rng = np.random.default_rng(0)
    m = (cv2.GaussianBlur(rng.random((40, 48)), (0, 0), 3) > 0.5).astype(np.uint8)
    ours = downsample_masks(torch.from_numpy(m)[None], 0.25)[0].numpy()
    ref = cv2.resize(m.astype(np.float32), (12, 10), interpolation=cv2.INTER_AREA) > 0.5
    assert (ours == ref).mean() >= 0.98  # ties at exactly 0.5 may round either way
    with pytest.raises(ValueError, match="integer"):
        downsample_masks(torch.from_numpy(m)[None], 0.3)


def test_the_truth_scores_best_among_its_candidates(model, clip):
    x, masks = clip
    L = model.layout
    cm = CoarseMatcher(model, CoarseConfig())
    tgt = cm.target(torch.from_numpy(masks[:, 1]), F64)
    mean, cov = initial_belief(model, x[:, 1, L.pose].clone(), model.rough_shape(),
                               PipelineConfig().tracker)
    mean[:, L.shape] = x[:, 1, L.shape]
    cand, prior = prior_candidates(model, mean, cov, 48, torch.Generator().manual_seed(4))
    res = cm.select(cand, torch.zeros_like(prior), tgt, keep=4)
    e_truth = cm.energy(x[:, 1:2], tgt)[:, 0]
    assert (e_truth <= res.energy[:, 0] + 1e-6).all()


def _perturbed_candidates(model, clip,
                          config: PipelineConfig = PipelineConfig(palm_corner=None)):
    """A default tracker, frame 2's target, 4 candidates per sequence 10° (σ per joint) off
    the truth, and their energies."""
    x, masks = clip
    L = model.layout
    tr = SilhouetteTracker(model, config)  # the default steps, the model's box palm
    tgt = tr.matcher.target(torch.from_numpy(masks[:, 2]), F64)
    g = torch.Generator().manual_seed(8)
    c = x[:, 2, None].repeat(1, 4, 1)
    c[..., L.theta] += math.radians(10) * torch.randn(c[..., L.theta].shape, generator=g,
                                                     dtype=F64)
    c = project_to_constraints(model, c)
    with torch.no_grad():
        e = tr.matcher.energy(c, tgt)
    return tr, tgt, c, e


def test_tracked_refinement_moves_candidates_towards_the_truth(model, clip):
    """The tracked frames' gradient refinement without the rule that kept candidates differ:
    every candidate ends with an energy no higher than it started (a refinement that did not
    help is dropped), the set is ordered by energy, a missing candidate (-inf) stays missing,
    and the joints come nearer the truth."""
    from dataclasses import replace

    from torchhand.coarse.search import CoarseResult

    x, _ = clip
    L = model.layout
    tr, tgt, c, e = _perturbed_candidates(model, clip)
    tr.matcher.config = replace(tr.matcher.config, distinct_deg=0.0)
    score = torch.full_like(e, -3.0)  # a prior term the refinement must ignore
    score[0, 3] = -math.inf
    res = tr._refine_tracked(CoarseResult(c, score, e, torch.full((3,), 4)), tgt, None)
    assert torch.isinf(res.log_score[0, 3]) and torch.equal(res.x[0, 3], c[0, 3])
    ok = torch.isfinite(res.log_score)
    assert (res.energy[ok].view(-1) >= 0).all()
    assert (res.energy[:, :-1] <= res.energy[:, 1:]).all()  # sorted, the missing one last
    before = torch.sort(torch.where(score > -math.inf, e, math.inf), 1).values
    assert (res.energy[ok] <= before[ok] + 1e-9).all()
    err = lambda v: (v[..., L.theta] - x[:, 2, None, L.theta]).abs()  # noqa: E731
    assert float(err(res.x)[ok].mean()) < 0.8 * float(err(c)[ok].mean())
    assert tr.matcher.refine(res, tgt, steps=0) is res


def test_refined_candidates_stay_distinct(model, clip):
    """With the default rule (``distinct_deg``) the refinement keeps the best of the refined
    candidates and their starts that differ by that much on some joint: no two kept ones are
    nearer (the pool has enough distinct ones here), the best is no worse than the best
    start, the set is ordered by score, and the best ones are nearer the truth on average
    than the starts."""
    from torchhand.coarse.search import CoarseResult

    x, _ = clip
    L = model.layout
    tr, tgt, c, e = _perturbed_candidates(model, clip)
    radius = math.radians(tr.matcher.config.distinct_deg)
    assert radius > 0
    # two copies of every start: the rule must keep only one of each pair
    c2, e2 = torch.cat([c, c], 1), torch.cat([e, e], 1)
    score = -e2 / tr.matcher.config.temperature
    res = tr.matcher.refine(CoarseResult(c2, score, e2, torch.full((3,), 8)), tgt, steps=16)
    assert res.x.shape == c2.shape
    th = res.x[..., L.theta]
    gap = (th[:, :, None] - th[:, None]).abs().amax(-1)  # (B, K, K) max |Δθ|
    # the 8 kept come from 4 starts (twice) and their 4 refinements: the best 4 are apart
    first4 = gap[:, :4, :4][:, ~torch.eye(4, dtype=torch.bool)]
    assert (first4 >= radius).all(), first4.min()
    assert (res.energy[:, 0] <= e.amin(1) + 1e-9).all()
    assert (res.log_score[:, :-1] >= res.log_score[:, 1:]).all()
    err = lambda v: (v[..., L.theta] - x[:, 2, None, L.theta]).abs()  # noqa: E731
    assert float(err(res.x[:, :4]).mean()) < float(err(c).mean())


def test_refinement_keeps_up_to_twice_its_input_from_the_refined_and_their_starts(model, clip):
    """``keep`` beyond the input: the kept come from the refined candidates and their starts
    (each kept one is a start, exactly, or has its refined energy), best first, the first
    ones apart by ``distinct_deg``; without the rule no more than the input come back."""
    from dataclasses import replace

    from torchhand.coarse.search import CoarseResult

    tr, tgt, c, e = _perturbed_candidates(model, clip)
    score = -e / tr.matcher.config.temperature
    start = CoarseResult(c, score, e, torch.full((3,), 4))
    K = c.shape[1]
    res = tr.matcher.refine(start, tgt, steps=8, keep=2 * K)
    assert res.x.shape == (3, 2 * K, model.n)
    assert (res.log_score[:, :-1] >= res.log_score[:, 1:]).all()
    is_start = (res.x[:, :, None] == c[:, None]).all(-1).any(-1)  # (B, 2K)
    assert (is_start.sum(1) >= 1).all() and (~is_start).any()
    with torch.no_grad():
        again = tr.matcher.energy(res.x, tgt)
    torch.testing.assert_close(again, res.energy, rtol=1e-5, atol=1e-6)
    th = model.layout.theta
    gap = (res.x[:, :2, None, th] - res.x[:, None, :2, th]).abs().amax(-1)[:, 0, 1]
    assert (gap >= math.radians(tr.matcher.config.distinct_deg) - 1e-6).all()
    tr.matcher.config = replace(tr.matcher.config, distinct_deg=0.0)
    assert tr.matcher.refine(start, tgt, steps=2, keep=2 * K).x.shape[1] == K


def test_coarse_result_first_trims_or_fills_with_copies_never_preferred():
    from torchhand.coarse.search import CoarseResult

    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 5, generator=g, dtype=F64)
    s = torch.tensor([[3.0, 2.0, 1.0], [0.0, -1.0, -2.0]], dtype=F64)
    e = torch.rand(2, 3, dtype=F64)
    res = CoarseResult(x, s, e, torch.tensor([7, 9]))
    two = res.first(2)
    assert torch.equal(two.x, x[:, :2]) and torch.equal(two.log_score, s[:, :2])
    five = res.first(5)
    assert five.x.shape == (2, 5, 5) and torch.equal(five.x[:, :3], x)
    assert torch.equal(five.x[:, 3:], x[:, 2:3].expand(2, 2, 5))
    assert torch.isneginf(five.log_score[:, 3:]).all() and torch.isinf(five.energy[:, 3:]).all()
    assert torch.equal(five.evaluated, res.evaluated) and res.first(3).x.shape == x.shape


def test_search_prior_log_prob_is_the_draws_gaussian(model, clip):
    """SearchPrior.log_prob is scipy's Gaussian log density over the pose entries, up to its
    constant, with the widened and floored covariance; for the (unprojected) draws it equals
    their -|z|²/2; it is differentiable."""
    from scipy.stats import multivariate_normal

    x, _ = clip
    L = model.layout
    mean, cov = initial_belief(model, x[:, 0, L.pose].clone(), model.rough_shape(),
                               PipelineConfig().tracker)
    g = torch.Generator().manual_seed(5)
    A = torch.randn(3, model.n, model.n, generator=g, dtype=F64) * 0.05
    cov = cov + A @ A.mT  # correlated, as a prediction is
    floor = torch.linspace(0.01, 0.1, pose_index(model).numel(), dtype=F64)
    prior = SearchPrior(model, mean, cov, spread=1.7, min_std=floor)
    idx = pose_index(model)
    pts = mean[:, None].repeat(1, 5, 1)
    pts[..., idx] += 0.1 * torch.randn(3, 5, idx.numel(), generator=g, dtype=F64)
    lp = prior.log_prob(pts)
    for b in range(3):
        C = (cov[b][idx][:, idx] * 1.7 ** 2 + torch.diag(floor ** 2)).numpy()
        ref = multivariate_normal(mean[b, idx].numpy(), C)
        want = ref.logpdf(pts[b][:, idx].numpy()) - ref.logpdf(mean[b, idx].numpy())
        np.testing.assert_allclose(lp[b].numpy(), want, rtol=1e-6, atol=1e-9)
    z = normal_draws(16, idx.numel(), torch.Generator().manual_seed(9), F64)
    raw = mean[:, None].repeat(1, 16, 1)
    raw[..., idx] += z @ prior.chol.mT
    torch.testing.assert_close(prior.log_prob(raw), -0.5 * (z * z).sum(-1).expand(3, -1))
    _, lp_draw = prior.draw(16, torch.Generator().manual_seed(9))
    torch.testing.assert_close(lp_draw, -0.5 * (z * z).sum(-1).expand(3, -1))
    pts.requires_grad_(True)
    prior.log_prob(pts).sum().backward()
    assert torch.isfinite(pts.grad).all() and pts.grad[..., idx].abs().sum() > 0


def test_refinement_with_the_search_prior_descends_the_posterior(model, clip):
    """With the search prior the tracked refinement ends no lower in posterior score (energy
    log-likelihood plus log prior) than it started, ordered by it; a tight prior 6° off the
    truth on every joint pulls the joints towards its mean, away from where the energy alone
    takes them."""
    from dataclasses import replace

    from torchhand.coarse.search import CoarseResult

    x, _ = clip
    L = model.layout
    tr, tgt, c, e = _perturbed_candidates(model, clip)
    # as many as start, every one taking every step; the last iterate (the prior's pull, not
    # the iterate rule, is tested)
    tr.config = replace(tr.config, kept_candidates=c.shape[1], track_refine_halvings=0,
                        coarse=replace(tr.config.coarse, refine_best_iterate=False))
    tr.matcher.config = tr.config.coarse
    cov = torch.diag_embed(torch.full((3, model.n), math.radians(1) ** 2, dtype=F64))
    centre = x[:, 2].clone()
    centre[:, L.theta] += math.radians(6)
    prior = SearchPrior(model, centre, cov, spread=1.0)
    res0 = CoarseResult(c, torch.zeros_like(e), e, torch.full((3,), 4))
    post = lambda r: -r.energy / tr.config.coarse.temperature + prior.log_prob(r.x)  # noqa
    with_prior = tr._refine_tracked(res0, tgt, prior)
    torch.testing.assert_close(with_prior.log_score, post(with_prior))
    assert (with_prior.log_score[:, :-1] >= with_prior.log_score[:, 1:]).all()
    start = torch.sort(post(res0), 1, descending=True).values
    assert (with_prior.log_score >= start - 1e-9).all()
    alone = tr._refine_tracked(res0, tgt, None)
    off = lambda v: (v[..., L.theta] - centre[:, None, L.theta]).abs().mean()  # noqa: E731
    assert float(off(with_prior.x)) < 0.5 * float(off(alone.x))


def _refinement_starts(model, clip, monkeypatch, N: int, seed: int):
    """Matchers ending at the last and at the best iterate (no distinct rule), the target of
    the clip's frame 2, and N starts per sequence about 8° off its truth on every joint, as a
    CoarseResult; the final projection into the constraints is left out (identity), so that
    a k-step run's result is its k-th iterate."""
    from dataclasses import replace

    import torchhand.coarse.search as search

    monkeypatch.setattr(search, "project_to_constraints", lambda model, x: x)
    x, masks = clip
    L = model.layout
    cfg = CoarseConfig(distinct_deg=0.0)
    last = CoarseMatcher(model, replace(cfg, refine_best_iterate=False))
    best = CoarseMatcher(model, cfg)
    tgt = last.target(torch.from_numpy(masks[:, 2]), F64)
    c = x[:, 2, None].repeat(1, N, 1)  # (3, N, n)
    c[..., L.theta] += math.radians(8) * torch.randn(
        c[..., L.theta].shape, dtype=F64, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        e0 = last.energy(c, tgt)
    return last, best, tgt, search.CoarseResult(c, -e0 / cfg.temperature, e0,
                                                torch.full((3,), N))


def test_refinement_ends_at_the_best_iterate(model, clip, monkeypatch):
    """With ``refine_best_iterate`` each candidate ends where its energy was lowest along
    Adam's path: at the best of the k-step last-iterate refinements (k = 0..S; Adam is
    deterministic, so a k-step run ends at the path's k-th iterate), and no higher than the
    S-step last iterate. The final projection into the constraints is left out (identity), so
    that a k-step run's result is the iterate itself."""
    last, best, tgt, res0 = _refinement_starts(model, clip, monkeypatch, 2, seed=2)
    e0 = res0.energy
    S = 24  # the tracked frames' steps
    # the energies along both candidates' paths, (3, S + 1, 2); a k-step run re-sorts its two
    # and falls back to a start where its k-th iterate is worse (such an iterate is never
    # the path's best, which is no worse than the start), so the pair is compared as a whole
    es = torch.stack([e0] + [last.refine(res0, tgt, steps=k).energy for k in range(1, S + 1)],
                     1)
    got = best.refine(res0, tgt, steps=S)
    final = last.refine(res0, tgt, steps=S)
    # the best candidate of each sequence: the lowest energy anywhere on the two paths
    torch.testing.assert_close(got.energy[:, 0], es.flatten(1).amin(1))
    with torch.no_grad():
        torch.testing.assert_close(got.energy, best.energy(got.x, tgt))
    assert (got.energy.sum(1) <= final.energy.sum(1) + 1e-12).all()
    assert bool((got.energy.sum(1) < final.energy.sum(1) - 1e-6).any())  # the rule does work


def test_correspondence_at_the_true_pose(model, clip):
    x, masks = clip
    obs = model.observation
    feats = extract_features(masks[:, 2])
    table = FingerTable(model)
    so = SilhouetteObservations.build(model, table, feats, x[:, 2])
    h = obs(x[:, 2])
    seen = torch.isfinite(so.y)
    has_finger = feats.valid.any(1)
    assert has_finger.any() and seen[has_finger].any(1).all()
    r = obs.residual(torch.where(seen, so.y, h), h)
    for k in table.tip_comp.tolist():  # observed tips sit near the model's
        rows = r[:, 2 * k: 2 * k + 2][so.visible[:, k]]
        assert rows.numel() == 0 or rows.norm(dim=-1).max() < 4.0
    assert ((so.match >= 0).sum(1)[has_finger] >= 1).all()
    assert torch.equal(obs.rows(so.visible), seen)


def test_a_hidden_finger_is_not_observed(model, clip):
    x, _ = clip
    hide = np.full((3, 4), -1)
    hide[:, 2] = 1
    masks = render_masks(model, x, 240, 320, seed=0, ragged=False, hide=hide)
    so = SilhouetteObservations.build(model, FingerTable(model), extract_features(masks[:, 2]),
                                      x[:, 2])
    assert not so.visible[:, model.observation.component("point:2_r23")].any()
    assert (so.match[:, 1] == -1).all()


def _small_config() -> PipelineConfig:
    """A small pipeline on the model file's box palm (``palm_corner`` None: the states are the
    model's own)."""
    return PipelineConfig(coarse=CoarseConfig(candidates=24, init_candidates=192, keep=4,
                                              refine_steps=1), init_block_draws=8,
                          init_starts=2, track_block_draws=6,
                          track_refine_steps=4, track_palm_turns=4, kept_candidates=6,
                          palm_corner=None)


def test_contour_cov_factor_widens_the_covariance_not_the_mean(model, clip):
    """``contour_cov_factor``: in a frame the outline update's mean is the same and its
    covariance that of the same gain for noisier samples, so no smaller in any direction."""
    from dataclasses import replace

    _, masks = clip
    base = replace(_small_config(), dtype="float64")  # the filter's own belief, untruncated
    base = replace(base, tracker=replace(base.tracker, report_truncated=False),
                   candidate_spread=False)
    m = torch.from_numpy(masks[:2, :1])
    one = SilhouetteTracker(model, base).track(m, keep_cov=True)
    four = SilhouetteTracker(model, replace(base, contour_cov_factor=4.0)).track(m, keep_cov=True)
    torch.testing.assert_close(four.mean, one.mean, rtol=1e-9, atol=1e-9)
    gap = torch.linalg.eigvalsh(four.cov[:, 0] - one.cov[:, 0])  # (B, n)
    assert (gap > -1e-9).all() and (gap.amax(-1) > 1e-6).all()


@pytest.mark.parametrize("field, value, grows", [
    ("persistent_outline_px", 1.0, ("r11", "r12", "r13", "r21", "r22", "r23", "rw", "rh", "rd")),
    ("finger_thickness_std", 0.1, ("r11", "r12", "r13", "r21", "r22", "r23", "rw", "rh", "rd")),
    ("persistent_palm_px", 3.0, ("rw", "rh", "rd")),
    ("tip_overhang_std", 0.5, ("r13", "r23"))])
def test_repeating_errors_widen_the_reported_covariance_not_the_estimate(model, clip, field,
                                                                         value, grows):
    """``persistent_outline_px`` and ``persistent_palm_px`` (each finger and palm outline
    sample's repeating error),
    ``finger_thickness_std`` (the file's finger thickness as an assumed value) and
    ``tip_overhang_std`` (the capsule's round tip as the fingertip's end): every frame's
    estimate is the same, its covariance the filter's plus their part (positive
    semi-definite, and larger from the first frame on on every shape entry, the tips' on the
    distal links'); batched equals one at a time."""
    from dataclasses import replace

    _, masks = clip
    base = replace(_small_config(), dtype="float64")
    base = replace(base, tracker=replace(base.tracker, report_truncated=False),
                   persistent_outline_px=0.0, persistent_palm_px=0.0,
                   finger_thickness_std=0.0, tip_overhang_std=0.0, candidate_spread=False)
    m = torch.from_numpy(masks[:, :3])
    own = SilhouetteTracker(model, base).track(m, keep_cov=True)
    wide = SilhouetteTracker(model, replace(base, **{field: value}))
    out = wide.track(m, keep_cov=True)
    torch.testing.assert_close(out.mean, own.mean, rtol=0, atol=0)
    torch.testing.assert_close(out.filter_std, own.std, rtol=0, atol=0)
    torch.testing.assert_close(own.filter_std, own.std, rtol=0, atol=0)
    gap = out.cov - own.cov  # (B, T, n, n)
    assert (torch.linalg.eigvalsh(gap) > -1e-9).all()
    idx = [model.layout.index(name) for name in grows]
    extra = gap.diagonal(dim1=-2, dim2=-1)[..., idx]  # (B, T, len(grows))
    # (a tip foreshortened in the view moves its samples little: its part is small there)
    assert (extra > (1e-5 if field == "tip_overhang_std" else 1e-3)).all()
    assert extra[:, -1].amax() > 0.1
    one = wide.track(m[1:2], keep_cov=True)
    torch.testing.assert_close(one.cov[0], out.cov[1], rtol=1e-9, atol=1e-9)
    for bad in (-0.5, math.inf, True):
        with pytest.raises(ValueError, match=f"PipelineConfig.{field}"):
            PipelineConfig(**{field: bad})


def test_each_repeating_error_has_its_own_variance(model, clip):
    """The columns ``bias_gain`` follows: the finger samples' (those the fingers' thickness
    moves) at ``persistent_outline_px``², the palm's (which it does not) at
    ``persistent_palm_px``², then the thickness and the tips' overhang."""
    from dataclasses import replace

    x, _ = clip
    cfg = replace(PipelineConfig(), persistent_outline_px=1.5, persistent_palm_px=3.0,
                  finger_thickness_std=0.1, tip_overhang_std=0.5)
    tr = SilhouetteTracker(model, cfg)
    var = tr._repeating_variances(torch.zeros((), dtype=F64))
    o = tr.outline
    assert var.shape == (o.K + 2,)
    state = torch.zeros(x.shape[0], tr.model.n, dtype=F64)
    state[:, :model.n] = x[:, 1].to(F64)
    _, _, _, df = o.points_and_jacobian(state, thickness=True)
    palm = df.norm(dim=-1).amax(0) == 0  # (K,)
    assert palm.sum() == o.K - o.palm_samples.start and palm[o.palm_samples].all()
    torch.testing.assert_close(var[:o.K][palm], torch.full((int(palm.sum()),), 9.0, dtype=F64))
    torch.testing.assert_close(var[:o.K][~palm], torch.full((int((~palm).sum()),), 2.25,
                                                             dtype=F64))
    torch.testing.assert_close(var[o.K:], torch.tensor([0.01, 0.25], dtype=F64))


def test_tracker_end_to_end_and_batched_equals_one_at_a_time(model, clip):
    """A sequence tracked with others equals it tracked alone: in float64 to round-off (MKL's
    batched products round each matrix by its memory alignment, ~1e-16), with the
    refinement's successive halving too (each sequence halves its own); in float32 (the
    default) bit for bit, refinement and all. Before the filter's matrix-vector products
    left BLAS, float32 round-off of that kind grew over frames (~1e-2 px here without the
    refinement; with it a different track)."""
    from dataclasses import replace

    _, masks = clip
    f64 = dict(rtol=1e-9, atol=1e-8)
    same = dict(rtol=0, atol=0)
    corner = PipelineConfig().palm_corner  # the default: the palm's corner cut estimated
    for cfg, tol in ((replace(_small_config(), dtype="float64"), f64),
                     (replace(_small_config(), dtype="float64", track_refine_halvings=2), f64),
                     (replace(_small_config(), dtype="float64", palm_corner=corner), f64),
                     (_small_config(), same),
                     (replace(_small_config(), palm_corner=corner), same),
                     (replace(_small_config(), track_refine_steps=0), same)):
        tr = SilhouetteTracker(model, cfg)
        n = model.n + (cfg.palm_corner is not None)  # the tracker's state gains rc
        assert tr.model.n == n
        out = tr.track(torch.from_numpy(masks))
        assert out.mean.dtype == getattr(torch, cfg.dtype)
        assert out.mean.shape == (3, 4, n) and torch.isfinite(out.mean).all()
        assert out.candidates.shape == (3, 4, 6, n)  # kept_candidates
        assert (out.n_live >= 1).all() and (out.n_live <= tr.config.tracker.hypotheses).all()
        one = tr.track(torch.from_numpy(masks[1:2]))
        torch.testing.assert_close(one.mean[0], out.mean[1], **tol)
        torch.testing.assert_close(one.candidates[0], out.candidates[1], equal_nan=True, **tol)
        torch.testing.assert_close(one.std[0], out.std[1], **tol)
        two = tr.track(torch.from_numpy(masks[[2, 1]]))  # another batch, another place in it
        torch.testing.assert_close(two.mean[1], out.mean[1], **tol)
    with pytest.raises(ValueError, match="PipelineConfig.dtype"):
        PipelineConfig(dtype="float16")
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="PipelineConfig.track_refine_steps"):
            PipelineConfig(track_refine_steps=bad)
    with pytest.raises(ValueError, match="PipelineConfig.track_refine_prior"):
        PipelineConfig(track_refine_prior=1)
    with pytest.raises(ValueError, match="PipelineConfig.track_carry"):
        PipelineConfig(track_carry="yes")
    for bad in (-1, 1.5, False):
        with pytest.raises(ValueError, match="PipelineConfig.track_palm_turns"):
            PipelineConfig(track_palm_turns=bad)
    for bad in (-0.1, math.inf, "2"):
        with pytest.raises(ValueError, match="PipelineConfig.track_turn_quat_rel"):
            PipelineConfig(track_turn_quat_rel=bad)
    for bad in (0.5, math.nan, True):
        with pytest.raises(ValueError, match="PipelineConfig.contour_cov_factor"):
            PipelineConfig(contour_cov_factor=bad)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="PipelineConfig.track_refine_halvings"):
            PipelineConfig(track_refine_halvings=bad)
    with pytest.raises(ValueError, match="track_refine_halvings needs coarse.refine_best"):
        PipelineConfig(track_refine_halvings=2,
                       coarse=CoarseConfig(refine_best_iterate=False))


def test_first_frame_palm_turns_only_lower_its_best_energy(model, clip):
    """``init_palm_turns`` adds turns of the first frame's best candidate to its refinement's
    pool: every candidate is refined on its own, to its best iterate, so in float64 the best
    energy with the turns is no higher than without them, and lower on some sequence here.
    A sequence's first frame, turns included, is the same alone as in a batch (float32)."""
    from dataclasses import replace

    _, masks = clip
    m = torch.from_numpy(masks[:, 0])
    feats = extract_features(m)
    best = {}
    for turns in (0, 8):
        tr = SilhouetteTracker(model, replace(_small_config(), dtype="float64",
                                              init_palm_turns=turns))
        res = tr.initialise(feats, tr.matcher.target(m, F64), torch.Generator().manual_seed(0),
                            F64)
        assert res.x.shape == (3, 6, model.n) and torch.isfinite(res.energy).all()
        best[turns] = res.energy[:, 0]
    assert (best[8] <= best[0] + 1e-9).all()
    assert (best[8] < best[0] - 1e-4).any()
    # a sequence's first frame does not depend on the others in its batch
    tr = SilhouetteTracker(model, replace(_small_config(), init_palm_turns=8))
    F32 = torch.float32
    many = tr.initialise(feats, tr.matcher.target(m, F32), torch.Generator().manual_seed(0), F32)
    one = tr.initialise(extract_features(m[1:2]), tr.matcher.target(m[1:2], F32),
                        torch.Generator().manual_seed(0), F32)
    assert torch.equal(one.x[0], many.x[1]) and torch.equal(one.energy[0], many.energy[1])
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="PipelineConfig.init_palm_turns"):
            PipelineConfig(init_palm_turns=bad)


def test_every_frame_reports_kept_candidates(model, clip):
    """``kept_candidates`` sets the width of every frame's candidates: beyond the search's
    ``coarse.keep`` where the refinement's pool has them; without any refinement the search's
    own, copies of its last filling the rest; fewer than ``coarse.keep`` trims."""
    from dataclasses import replace

    _, masks = clip
    m = torch.from_numpy(masks[:2])
    bare = replace(_small_config(), track_refine_steps=0, track_palm_turns=0,
                   track_keep_predictions=False)
    out = SilhouetteTracker(model, bare).track(m)
    assert out.candidates.shape == (2, 4, 6, model.n)
    # tracked frames: 4 from the search, then copies of the 4th
    assert torch.equal(out.candidates[:, 1:, 4:], out.candidates[:, 1:, 3:4].expand(-1, -1, 2, -1))
    assert not torch.equal(out.candidates[:, 0, 4], out.candidates[:, 0, 3])  # refined there
    few = SilhouetteTracker(model, replace(_small_config(), kept_candidates=2)).track(m)
    assert few.candidates.shape == (2, 4, 2, model.n)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="PipelineConfig.kept_candidates"):
            PipelineConfig(kept_candidates=bad)


def test_carried_candidates_move_with_the_prediction(model, clip):
    """The last frame's kept candidates, carried into the next frame's search, move on the
    pose entries as the most probable hypothesis moved from its estimate to its prediction,
    take the prediction's joint velocities and shape, and stay inside the constraints."""
    x, _ = clip
    L = model.layout
    tr = SilhouetteTracker(model, PipelineConfig(palm_corner=None))
    kept = x[:, 1, None].repeat(1, 3, 1)
    kept[:, 1, L.theta] += 0.05
    kept[:, 2, L.t] += 2.0
    est, pred = x[:, 1].clone(), x[:, 2].clone()
    pred[:, L.shape] += 1.5  # the shape as the filter has it now
    moved = tr._carry((kept, est), pred)
    idx = pose_index(model)
    want = pred[:, None].repeat(1, 3, 1)  # joint velocities and shape: the prediction's
    want[..., idx] = kept[..., idx] + (pred - est)[:, None, idx]
    want = project_to_constraints(model, want)
    torch.testing.assert_close(moved, want)
    torch.testing.assert_close(moved[:, 0, L.pose], pred[:, L.pose])  # the estimate itself
    assert model.constraints.violation(moved.reshape(-1, model.n).numpy()).max() < 1e-6


def _hypotheses(means, weights):
    """A HypothesisSet of (B, H, n) means, (H,) weights (0: an inactive slot), unit cov."""
    from torchhand.tracker.hypotheses import HypothesisSet

    B, H, n = means.shape
    w = torch.tensor(weights, dtype=F64).expand(B, -1)
    logw = torch.where(w > 0, w.clamp(min=1e-300).log(), -math.inf)
    return HypothesisSet(means, torch.eye(n, dtype=F64).expand(B, H, n, n).clone(), w > 0,
                         logw - logw.logsumexp(1, keepdim=True))


def test_the_prediction_takes_the_last_kept_place_where_no_candidate_is_near(model, clip):
    """``track_keep_predictions`` with one live hypothesis: where every kept candidate is
    farther than ``coarse.distinct_deg`` from its prediction, the prediction (pulled into the
    constraints) replaces the last candidate, with its own energy and score, and the set is
    sorted best first again; where one is near, nothing changes."""
    from torchhand.coarse.search import CoarseResult

    x, masks = clip
    L = model.layout
    # the hypotheses' own predictions alone (the mirror has a test of its own)
    tr = SilhouetteTracker(model, PipelineConfig(dtype="float64", track_keep_mirror=False,
                                                 palm_corner=None))
    target = tr.matcher.target(torch.from_numpy(masks[:, 1]), F64)
    truth = x[:, 1]
    kept = truth[:, None].repeat(1, 4, 1)
    kept[:, :, L.theta.start + 1] += torch.deg2rad(torch.tensor([6.0, 12.0, 18.0, 24.0],
                                                                  dtype=F64))
    e = tr.matcher.energy(kept, target)
    res = CoarseResult(kept, -e / tr.config.coarse.temperature, e, torch.zeros(3))
    pred = truth.clone()
    pred[:, L.theta.start + 2] = -0.2  # outside its joint range: pulled in
    # the live hypothesis in slot 1; slot 0 is inactive and far from everything
    far = truth + 0.5
    out = tr._keep_predictions(res, _hypotheses(torch.stack([far, pred], 1), [0.0, 1.0]),
                               target)
    p = project_to_constraints(model, pred[:, None])  # (3, 1, n)
    slot = (out.x - p).abs().amax(-1) < 1e-12  # (3, 4): where the prediction went
    assert (slot.sum(1) == 1).all()
    torch.testing.assert_close(out.energy[slot], tr.matcher.energy(p, target)[:, 0])
    assert (out.log_score[:, :-1] >= out.log_score[:, 1:]).all()  # best first
    others = out.x[~slot].reshape(3, 3, -1)  # the best three of the four, in order
    torch.testing.assert_close(others, kept[:, :3])
    near = tr._keep_predictions(res, _hypotheses((kept[:, 2] + 0.01)[:, None], [1.0]), target)
    assert torch.equal(near.x, res.x) and torch.equal(near.energy, res.energy)  # 0.6° off
    with pytest.raises(ValueError, match="PipelineConfig.track_keep_predictions"):
        PipelineConfig(track_keep_predictions=1)


def test_every_live_hypothesis_prediction_is_kept_most_probable_last(model, clip):
    """With several live hypotheses, each far prediction takes a place from the end, the most
    probable the very last (so that, with more predictions than places, it is the least
    probable that is left out); a prediction near a more probable one's is not kept twice;
    the result equals placing them one at a time, and one sequence at a time."""
    from torchhand.coarse.search import CoarseResult

    x, masks = clip
    L = model.layout
    # the hypotheses' own predictions alone (the mirror has a test of its own)
    tr = SilhouetteTracker(model, PipelineConfig(dtype="float64", track_keep_mirror=False,
                                                 palm_corner=None))
    target = tr.matcher.target(torch.from_numpy(masks[:, 1]), F64)
    truth = project_to_constraints(model, x[:, 1, None])[:, 0]
    kept = truth[:, None].repeat(1, 5, 1)
    kept[:, :, L.theta.start + 1] += torch.deg2rad(torch.arange(5, dtype=F64) * 6.0 + 6.0)
    e = tr.matcher.energy(kept, target)
    res = CoarseResult(kept, -e / tr.config.coarse.temperature, e, torch.zeros(3))
    j = L.theta.start + 5  # far from every kept candidate on another joint
    a, b, c = truth.clone(), truth.clone(), truth.clone()
    a[:, j] += math.radians(-12.0)
    b[:, j] += math.radians(-24.0)
    c[:, j] += math.radians(-24.5)  # a copy of b, less probable
    preds = project_to_constraints(model, torch.stack([c, a, b], 1))
    hs = _hypotheses(preds, [0.1, 0.5, 0.3])  # most probable: a, then b, then c
    out = tr._keep_predictions(res, hs, target)
    # by hand: a in the last place, b in the one before, c (b's copy) dropped
    want_x = kept.clone()
    want_x[:, 4], want_x[:, 3] = preds[:, 1], preds[:, 2]
    want_e = tr.matcher.energy(want_x, target)
    order = want_e.argsort(dim=1, stable=True)  # best (lowest energy) first
    torch.testing.assert_close(out.x, want_x.gather(1, order[..., None].expand_as(want_x)))
    torch.testing.assert_close(out.energy, want_e.gather(1, order))
    for i in range(3):  # one sequence at a time
        rows = slice(i, i + 1)
        one = tr._keep_predictions(
            CoarseResult(res.x[rows], res.log_score[rows], res.energy[rows],
                         res.evaluated[rows]),
            _hypotheses(preds[rows], [0.1, 0.5, 0.3]),
            tr.matcher.target(torch.from_numpy(masks[rows, 1]), F64))
        torch.testing.assert_close(one.x[0], out.x[i])
        torch.testing.assert_close(one.energy[0], out.energy[i])
    # one place only: the most probable prediction takes it
    first = CoarseResult(kept[:, :1], res.log_score[:, :1], res.energy[:, :1], res.evaluated)
    top = tr._keep_predictions(first, hs, target)
    torch.testing.assert_close(top.x, preds[:, 1:2])


def test_the_mirror_of_the_most_probable_prediction_is_kept_last(model, clip):
    """``track_keep_mirror`` (the default): the most probable prediction's other labelling (the
    same silhouette) joins the kept set after every hypothesis' own, pulled into the
    constraints, with its energy; off, it does not; a model without the symmetry keeps
    nothing more."""
    from dataclasses import replace

    from torchhand.coarse.search import CoarseResult
    from torchhand.model.symmetry import mirror_symmetry

    x, masks = clip
    L = model.layout
    cfg = PipelineConfig(dtype="float64", palm_corner=None)
    on = SilhouetteTracker(model, cfg)  # on by default
    off = SilhouetteTracker(model, replace(cfg, track_keep_mirror=False))
    target = on.matcher.target(torch.from_numpy(masks[:, 1]), F64)
    truth = project_to_constraints(model, x[:, 1, None])[:, 0]
    kept = truth[:, None].repeat(1, 4, 1)
    kept[:, :, L.theta.start + 1] += torch.deg2rad(torch.arange(4, dtype=F64) * 6.0 + 6.0)
    e = on.matcher.energy(kept, target)
    res = CoarseResult(kept, -e / cfg.coarse.temperature, e, torch.zeros(3))
    pred = truth.clone()
    pred[:, L.theta.start + 5] += math.radians(-15.0)  # far from every kept candidate
    hs = _hypotheses(pred[:, None], [1.0])
    mirror = project_to_constraints(model, mirror_symmetry(model).apply(pred)[:, None])
    own = project_to_constraints(model, pred[:, None])
    out = on._keep_predictions(res, hs, target)
    at = lambda r, p: (r.x - p).abs().amax(-1) < 1e-12  # noqa: E731  (3, K): where p is
    assert (at(out, mirror).sum(1) == 1).all() and (at(out, own).sum(1) == 1).all()
    torch.testing.assert_close(out.energy[at(out, mirror)], on.matcher.energy(mirror,
                                                                           target)[:, 0])
    # the same silhouette: the mirror takes its original's energy, so the two tie exactly
    # and their order does not depend on the batch's round-off
    assert torch.equal(out.energy[at(out, mirror)], out.energy[at(out, own)])
    # the two take the last two places, the prediction the very last: the best two stay
    others = out.x[~(at(out, mirror) | at(out, own))].reshape(3, 2, -1)
    torch.testing.assert_close(others, kept[:, :2])
    assert not at(off._keep_predictions(res, hs, target), mirror).any()
    assert SilhouetteTracker(load_model("five_finger"),
                             replace(cfg, track_keep_mirror=True)).symmetry is None
    with pytest.raises(ValueError, match="PipelineConfig.track_keep_mirror"):
        PipelineConfig(track_keep_mirror="yes")


def test_a_continued_track_keeps_the_prediction_from_its_first_frame(model, clip):
    """Continuing from a belief (``initial``), the first frame is a tracked frame: one of its
    kept candidates is within ``coarse.distinct_deg`` of the most probable hypothesis'
    prediction, every frame on."""
    from torchhand.coarse.search import joint_distance
    from torchhand.tracker.hypotheses import HypothesisSet

    x, masks = clip
    L = model.layout
    cfg = _small_config()
    tr = SilhouetteTracker(model, cfg)
    pose = x[:, 0, L.pose].float().clone()
    pose[:, L.theta.start + 1] += math.radians(25)  # a belief the silhouette disagrees with
    mean, cov = initial_belief(model, pose, model.rough_shape().float(), cfg.tracker)
    hs = HypothesisSet.from_belief(mean, cov, cfg.tracker.hypotheses)
    out = tr.track(torch.from_numpy(masks[:, 1:]), initial=hs)
    pred = tr.filter.predict(hs)
    pm = pred.mean[torch.arange(3), pred.best]
    pm = project_to_constraints(model, pm[:, None])
    d = joint_distance(out.candidates[:, 0], pm, torch.arange(L.theta.start, L.theta.stop))
    assert (d.amin(1) < math.radians(cfg.coarse.distinct_deg)).all()


def test_blank_and_bad_masks(model):
    tr = SilhouetteTracker(model, _small_config())
    blank = torch.zeros(2, 2, 60, 80, dtype=torch.uint8)
    out = tr.track(blank)  # nothing seen: no exception, finite estimates
    assert torch.isfinite(out.mean).all() and (out.fingers_seen == 0).all()
    with pytest.raises(Exception, match="masks"):
        tr.track(torch.zeros(60, 80, dtype=torch.uint8))
    with pytest.raises(ValueError, match="grid_scale"):
        CoarseConfig(grid_scale=2.0)



def test_injection_of_a_far_better_coarse_candidate(model, clip):
    """With injection on, a coarse candidate far from every hypothesis and fitting better
    takes a free slot with the best hypothesis' weight; a near one does not."""
    from dataclasses import replace

    from torchhand.tracker.hypotheses import HypothesisSet

    x, masks = clip
    L = model.layout
    cfg = replace(_small_config(), inject_below_energy=0.01)
    tr = SilhouetteTracker(model, cfg)
    target = tr.matcher.target(torch.from_numpy(masks[:, 1]), torch.float64)
    mean, cov = initial_belief(model, x[:, 1, L.pose].clone(), model.rough_shape(),
                               cfg.tracker)
    mean[:, L.shape] = x[:, 1, L.shape]
    wrong = mean.clone()
    wrong[:, L.theta] = project_to_constraints(model, wrong + 0.6)[:, L.theta]
    hs = HypothesisSet.from_belief(wrong, cov, 4)
    truth = x[:, 1:2].clone()
    e = tr.matcher.energy(truth, target)
    out, go = tr._inject(hs, truth[:, 0], e[:, 0], target, 0.01)
    assert go.all() and (out.n_live == 2).all()
    torch.testing.assert_close(out.mean[:, 1, L.theta], x[:, 1, L.theta])
    torch.testing.assert_close(out.log_weight[:, :2].exp(), torch.full((3, 2), 0.5,
                                                                       dtype=torch.float64))
    near = HypothesisSet.from_belief(x[:, 1], cov, 4)
    out2, go2 = tr._inject(near, truth[:, 0], e[:, 0], target, 0.01)
    assert not go2.any() and (out2.n_live == 1).all()


def _foreign_masks(T: int, seed: int) -> np.ndarray:
    """Hand-like silhouettes that are not made of the model's primitives: an elliptical palm,
    tapered fingers as polygons, a forearm leaving the image, drifting and turning."""
    rng = np.random.default_rng(seed)
    out = np.zeros((T, 240, 320), np.uint8)
    for t in range(T):
        m = np.zeros((240, 320), np.uint8)
        ang = math.radians(10 * math.sin(0.3 * t) + rng.normal(0, 1))
        cx, cy = 160 + 3 * t, 150
        u = np.array([math.sin(ang), -math.cos(ang)])
        ex = np.array([-u[1], u[0]])
        cv2.ellipse(m, (int(cx), int(cy)), (30, 38), math.degrees(ang), 0, 360, 1, -1)
        arm = [np.array([cx, cy]) + s * 22 * ex - 30 * u for s in (-1, 1)]
        arm += [a - 200 * u for a in arm[::-1]]
        cv2.fillConvexPoly(m, np.round(np.array(arm)).astype(np.int32), 1)
        for k, (dx, ln) in enumerate(((-22, 55), (-7, 70), (8, 66), (22, 52))):
            bend = math.radians(25 * math.sin(0.4 * t + k))
            d = math.cos(bend) * u + math.sin(bend) * ex
            b = np.array([cx, cy]) + dx * ex + 25 * u
            n = np.array([-d[1], d[0]])
            poly = [b + 7 * n, b - 7 * n, b + ln * d - 4 * n, b + ln * d + 4 * n]
            cv2.fillConvexPoly(m, np.round(np.array(poly)).astype(np.int32), 1)
        out[t] = m
    return out


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_tracker_survives_silhouettes_of_another_hand(name):
    """Masks from another renderer and hand (forearm, tapered fingers, elliptical palm): the
    pipeline runs, stays finite and keeps at least one hypothesis; the forearm is cut off at
    the wrist. The constraints truncate the prediction, and the update may then move the mean
    past a bound where the data ask for it (this hand's fingers are longer than the model's
    ranges allow: link lengths end past theirs): within the row's own 3σ. (A bound of 1
    in state units, as this test had, let angles stray by up to a radian.) The reported
    estimate (``report_truncated``, the pipeline's default) is that belief truncated, and its
    covariance the one with the repeating outline errors' part truncated, covering the kept
    candidates' spread; all are taken from
    one run, since two runs differ in the last bits (BLAS) and a tracker's discrete
    choices can grow that."""
    from torchhand.coarse.spread import candidate_spread, cover
    from torchhand.filter import truncate
    from torchhand.model.symmetry import mirror_symmetry

    model = tracked_model(name)
    masks = torch.from_numpy(np.stack([_foreign_masks(4, s) for s in (0, 1)]))
    cfg = _small_config()
    assert cfg.tracker.report_truncated
    tracker = SilhouetteTracker(model, cfg)
    ekf = tracker.filter.ekf
    seen = []  # per frame: the belief before reporting, and the report

    def reported(mean, cov, _inner=ekf.reported):
        got = _inner(mean, cov)
        seen.append((mean, cov, *got))
        return got

    ekf.reported = reported
    rep = tracker.track(masks, keep_cov=True)
    # per frame: the estimate from the filter's own belief, then its covariance from the one
    # with the repeating outline errors' part (persistent_outline_px), at the same mean
    assert cfg.persistent_outline_px > 0 and len(seen) == 2 * masks.shape[1]
    own, wide = seen[0::2], seen[1::2]
    assert all(torch.equal(a[0], b[0]) for a, b in zip(own, wide))
    assert (torch.linalg.eigvalsh(torch.stack([b[1] - a[1] for a, b in zip(own, wide)]).double())
            > -1e-4).all()
    assert torch.isfinite(rep.mean).all() and torch.isfinite(rep.std).all()
    assert (rep.n_live >= 1).all()
    n = model.n
    # (B, T, ...) per quantity, flattened over frames: means (B T, n), covariances (B T, n, n)
    plain_m, plain_c, rep_m, _ = (torch.stack(q, 1).flatten(0, 1) for q in zip(*own))
    _, wide_c, _, rep_c = (torch.stack(q, 1).flatten(0, 1) for q in zip(*wide))
    A, upper, lower = model.constraints.tensors(torch.zeros((), dtype=torch.float64))
    x, P = plain_m.double(), plain_c.double()
    row_sd = torch.einsum("kn,bnm,km->bk", A, P, A).clamp(min=0).sqrt()
    v = torch.as_tensor(model.constraints.violation(x.numpy()))
    assert (v <= 3 * row_sd).all()
    f = extract_features(masks.reshape(-1, *masks.shape[2:]))
    assert f.forearm.all()
    bounds = (A.float(), upper.float(), lower.float(), cfg.tracker.skip_above)
    m, _ = truncate(plain_m, plain_c, *bounds)
    _, c = truncate(plain_m, wide_c, *bounds)
    torch.testing.assert_close(rep_m, m, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(rep_c, c, rtol=1e-5, atol=1e-4)
    assert torch.equal(rep.mean.reshape(-1, n), rep_m)
    # plus the kept candidates' spread about the estimate (candidate_spread; tested alone in
    # test_candidate_spread.py)
    assert cfg.candidate_spread
    L = model.layout
    K = rep.candidates.shape[2]
    spread = candidate_spread(rep_m, rep.candidates.reshape(-1, K, n),
                              rep.candidate_energy.reshape(-1, K), cfg.coarse.temperature,
                              slice(L.t.start, L.theta.stop), L.theta, mirror_symmetry(model))
    torch.testing.assert_close(rep.cov.reshape(-1, n, n),
                               cover(rep_c, spread, slice(L.t.start, L.theta.stop)),
                               rtol=1e-5, atol=1e-5)
    v_rep = model.constraints.violation(rep_m.double().numpy())
    assert v_rep.max() < 1e-3  # the report is inside the constraints
    if name == "five_finger":  # here the update's estimate leaves them (two_finger: seldom)
        assert v.max() > 1e-2


def test_a_lost_track_is_found_again_by_the_global_search(model):
    """A belief far off the silhouette (palm turned 70°, fingers curled): with re-detection
    the global search finds the hand again and its find joins the hypotheses; without it the
    track stays lost. A sequence's result does not depend on the other, lost, one beside it.
    The tracked frames' gradient refinement is off, to see re-detection alone (by itself it
    brings this track back to ~13° RMS)."""
    from dataclasses import replace

    from torchhand.experiments.silhouettes import (
        SilhouetteExperiment,
        experiment_motion,
    )
    from torchhand.synth.rotation import axis_angle_to_quat, quat_mul
    from torchhand.tracker.hypotheses import HypothesisSet

    L = model.layout
    x = synthesize_motion(model, model.rough_shape().expand(2, -1), 5,
                          torch.Generator().manual_seed(4),
                          experiment_motion(SilhouetteExperiment(yaw_deg=30.0)))
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=0, ragged=False))
    cfg = replace(_small_config(), redetect_energy=0.25, redetect_candidates=768,
                  redetect_every=1, track_refine_steps=0)
    mean, cov = initial_belief(model, x[:, 0, L.pose].clone(), model.rough_shape(), cfg.tracker)
    mean[:, L.shape] = x[:, 0, L.shape]
    off = axis_angle_to_quat(torch.tensor([0.0, math.radians(70.0), 0.0], dtype=F64))
    mean[0, L.q] = quat_mul(mean[0, L.q], off)  # sequence 0 starts lost
    mean[0, L.theta] = project_to_constraints(model, mean[:1] + 0.9)[0, L.theta]
    hs = HypothesisSet.from_belief(mean.float(), cov.float(), cfg.tracker.hypotheses)

    def err(track, b):
        e = track.mean[b, -2:, L.theta].double() - x[b, -2:, L.theta]
        return float(torch.rad2deg(e).pow(2).mean().sqrt())  # RMS, last two frames

    found = SilhouetteTracker(model, cfg).track(masks[:, 1:], initial=hs)
    lost = SilhouetteTracker(model, replace(cfg, redetect_energy=0.0)).track(masks[:, 1:],
                                                                            initial=hs)
    assert found.seconds.get("recovered", 0) >= 1 and "redetected" not in lost.seconds
    assert err(found, 0) < 15 < err(lost, 0)
    assert found.coarse_energy[0, -1] < lost.coarse_energy[0, -1] - 0.05
    alone = SilhouetteTracker(model, cfg).track(
        masks[1:, 1:], initial=HypothesisSet(hs.mean[1:], hs.cov[1:], hs.active[1:],
                                              hs.log_weight[1:]))
    torch.testing.assert_close(alone.mean[0], found.mean[1], rtol=1e-4, atol=1e-3)


def test_re_detection_waits_redetect_every_frames(model, clip):
    """A sequence whose match stays poor is searched again once in redetect_every frames."""
    from dataclasses import replace

    _, masks = clip
    cfg = replace(_small_config(), redetect_energy=1e-6, redetect_candidates=96)
    counts = {k: SilhouetteTracker(model, replace(cfg, redetect_every=k)).track(
        torch.from_numpy(masks)).seconds["redetected"] for k in (1, 2)}
    assert counts == {1: 3 * 3, 2: 3 * 2}  # 3 sequences, tracked frames 2..4


def test_successive_halving_is_each_candidate_stepped_alone(model, clip, monkeypatch):
    """``refine(halvings=)``: at each cut the worse half of a sequence's still-stepping
    candidates (by the lowest energy each has reached) stop and end at their best iterate.
    Adam is elementwise and each candidate's energy its own, so a candidate's path is the one
    it takes refined alone; the reference re-derives the halving from those paths (k-step
    last-iterate runs of each candidate by itself, as in the test above) and must give the
    batched result's energies and states. Projection into the constraints left out."""
    import torchhand.coarse.search as search

    B, N, S = 3, 5, 9  # cuts before steps 3 and 6: 5 -> 3 -> 2 candidates step on
    last, halving, tgt, res0 = _refinement_starts(model, clip, monkeypatch, N, seed=5)
    c, e0 = res0.x, res0.energy
    sizes = []  # candidates per energy call
    energy = halving.energy
    halving.energy = lambda v, t: sizes.append(v.shape[1]) or energy(v, t)
    got = halving.refine(res0, tgt, steps=S, halvings=2)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="refine: halvings: expected an int >= 0"):
            halving.refine(res0, tgt, steps=S, halvings=bad)
    with pytest.raises(ValueError, match="halvings need CoarseConfig.refine_best_iterate"):
        last.refine(res0, tgt, steps=S, halvings=1)
    assert sizes[:S] == [5, 5, 5, 3, 3, 3, 2, 2, 2]  # the steps, then the survivors' last
    # each candidate alone: its path's iterates (k-step runs end at the k-th; where that is
    # worse than the start the run returns the start, which is then not the best anyway)
    its = torch.empty(B, N, S + 1, model.n, dtype=F64)
    es = torch.empty(B, N, S + 1, dtype=F64)
    for b in range(B):
        one = search.subset_target(tgt, torch.tensor([b]))
        for k in range(N):
            r = search.CoarseResult(c[b:b + 1, k:k + 1], res0.log_score[b:b + 1, k:k + 1],
                                    e0[b:b + 1, k:k + 1], torch.ones(1, dtype=torch.long))
            for s in range(S + 1):
                step = r if s == 0 else last.refine(r, one, steps=s)
                its[b, k, s], es[b, k, s] = step.x[0, 0], step.energy[0, 0]
    # the halving re-derived: who steps to where, and each one's best iterate
    reach = torch.full((B, N), S, dtype=torch.long)  # the last iterate each one evaluates
    for b in range(B):
        alive = list(range(N))
        for cut in (3, 6):
            best = {k: float(es[b, k, :cut].min()) for k in alive}
            alive = sorted(alive, key=lambda k: (best[k], k))[: (len(alive) + 1) // 2]
            for k in range(N):
                if k not in alive and reach[b, k] == S:
                    reach[b, k] = cut - 1
    span = torch.arange(S + 1) <= reach[..., None]  # (B, N, S + 1)
    arg = torch.where(span, es, math.inf).argmin(-1)
    want_e = es.gather(2, arg[..., None])[..., 0]
    want_x = its.gather(2, arg[..., None, None].expand(-1, -1, 1, model.n))[:, :, 0]
    order = want_e.argsort(dim=1, stable=True)
    torch.testing.assert_close(got.energy, want_e.gather(1, order), rtol=0, atol=1e-10)
    torch.testing.assert_close(got.x, want_x.gather(1, order[..., None].expand(-1, -1, model.n)),
                               rtol=0, atol=1e-8)
    assert bool((reach < S).any()) and bool((arg < reach).any())  # cuts and best iterates bite


def test_grey_level_and_soft_masks_track_as_their_threshold(model, clip):
    """Masks with an anti-aliased edge, as uint8 grey levels or floats in [0, 1], are the hand
    above half at every stage: the track equals that of the thresholded masks bit for bit."""
    from dataclasses import replace

    _, masks = clip
    binary = masks[:2, :2].astype(np.uint8)
    # a grey edge: the binary mask blurred, so boundary pixels take levels on both sides of half
    grey = np.stack([cv2.GaussianBlur(f * 255, (5, 5), 1.0)
                     for f in binary.reshape(-1, *binary.shape[2:])]).reshape(binary.shape)
    assert ((grey > 0) & (grey < 255)).mean() > 0.005
    want = (grey > 127).astype(np.uint8)
    cfg = replace(_small_config(), offline=False)
    ref = SilhouetteTracker(model, cfg).track(torch.from_numpy(want))
    for form in (grey, grey.astype(np.float32) / 255):
        got = SilhouetteTracker(model, cfg).track(torch.from_numpy(form))
        assert torch.equal(got.mean, ref.mean) and torch.equal(got.candidates, ref.candidates)
    with pytest.raises(ValueError, match=r"masks: expected float values in \[0, 1\]"):
        SilhouetteTracker(model, cfg).track(torch.from_numpy(grey.astype(np.float32)))
