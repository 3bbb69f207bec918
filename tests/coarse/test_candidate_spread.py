"""The kept candidates' spread about the estimate (torchhand.coarse.spread), alone and in the
tracker's reported covariance."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from torchhand.coarse.search import CoarseConfig
from torchhand.coarse.spread import candidate_spread, cover
from torchhand.model.symmetry import mirror_symmetry
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker

F64 = torch.float64


def _reference(mean, cand, energy, temperature, pose, angles, sym):
    """One sequence and one candidate at a time, in float64 NumPy."""
    B, K, n = cand.shape
    out = np.zeros((B, n, n))
    rows = np.arange(n)[pose]
    ang = np.zeros(n, dtype=bool)
    ang[angles] = True
    for b in range(B):
        e = energy[b].numpy()
        ok = np.isfinite(e)
        if not ok.any():
            continue
        w = np.where(ok, np.exp(-(np.where(ok, e, 0) - e[ok].min()) / temperature), 0.0)
        w /= w.sum()
        for k in range(K):
            options = [cand[b, k]] + ([sym.apply(cand[b, k][None])[0]] if sym else [])
            best = None
            for c in options:
                d = (c - mean[b]).numpy().copy()
                d[ang] = (d[ang] + math.pi) % (2 * math.pi) - math.pi
                if best is None or (d[rows] ** 2).sum() < (best[rows] ** 2).sum():
                    best = d
            out[b][np.ix_(rows, rows)] += w[k] * np.outer(best[rows], best[rows])
    return out


@pytest.mark.parametrize("with_symmetry", [False, True])
def test_the_spread_is_the_weighted_second_moment_of_the_offsets(model, with_symmetry):
    """Against a loop over sequences and candidates: weights exp(-E / T) over the finite
    energies, offsets in the labelling nearer the estimate, joint angles wrapped, pose entries
    alone; a sequence with no finite energy gets zeros."""
    L = model.layout
    sym = mirror_symmetry(model) if with_symmetry else None
    assert not with_symmetry or sym is not None
    g = torch.Generator().manual_seed(0)
    B, K, n = 4, 7, L.n
    mean = torch.randn(B, n, generator=g, dtype=F64)
    cand = mean[:, None] + 0.3 * torch.randn(B, K, n, generator=g, dtype=F64)
    cand[0, 1, L.theta.start] = mean[0, L.theta.start] + 2 * math.pi - 0.05  # wraps to -0.05
    if sym is not None:
        cand[1, 2] = sym.apply(mean[1][None])[0]  # the estimate in the other labelling
    energy = 0.2 + 0.05 * torch.rand(B, K, generator=g, dtype=F64)
    energy[2, 3] = math.inf  # an empty slot
    energy[3] = math.inf  # no candidate at all
    pose = slice(L.t.start, L.theta.stop)
    got = candidate_spread(mean, cand, energy, 0.02, pose, L.theta, sym)
    want = _reference(mean, cand, energy, 0.02, pose, L.theta, sym)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=1e-14)
    assert torch.equal(got[3], torch.zeros(n, n, dtype=F64))
    outside = torch.ones(n, n, dtype=torch.bool)
    outside[pose, pose] = False
    assert (got[:, outside] == 0).all()
    assert (torch.linalg.eigvalsh(got) > -1e-12).all()
    if sym is not None:  # the mirrored estimate is no offset at all: dropping it changes
        # only the weights of the others
        e2 = energy.clone()
        e2[1, 2] = math.inf
        w = torch.softmax(-energy[1] / 0.02, 0)
        np.testing.assert_allclose(
            got[1].numpy(),
            (1 - w[2].item()) * candidate_spread(mean, cand, e2, 0.02, pose, L.theta,
                                                 sym)[1].numpy(), rtol=1e-10, atol=1e-14)


def test_identical_candidates_far_worse_ones_and_the_temperature(model):
    """Candidates at the estimate add nothing; one whose energy is far above the best weighs
    nothing; a hotter temperature weighs the worse ones more."""
    L = model.layout
    pose = slice(L.t.start, L.theta.stop)
    mean = torch.zeros(1, L.n, dtype=F64)
    cand = mean[:, None].repeat(1, 3, 1)
    e = torch.tensor([[0.1, 0.2, 0.3]], dtype=F64)
    assert torch.equal(candidate_spread(mean, cand, e, 0.02, pose, L.theta),
                       torch.zeros(1, L.n, L.n, dtype=F64))
    j = L.theta.start
    cand[0, 1, j] = 0.5
    far = candidate_spread(mean, cand, torch.tensor([[0.1, 5.0, 0.3]], dtype=F64), 0.02, pose,
                           L.theta)
    assert far[0, j, j] < 1e-80
    cool = candidate_spread(mean, cand, e, 0.02, pose, L.theta)[0, j, j]
    hot = candidate_spread(mean, cand, e, 0.2, pose, L.theta)[0, j, j]
    w = torch.softmax(-e[0] / 0.02, 0)[1]
    torch.testing.assert_close(cool, w * 0.25, rtol=1e-12, atol=0)
    assert hot > cool


def test_the_tracker_reports_the_filter_covariance_plus_the_spread(model):
    """With ``candidate_spread`` every estimate is the same bit for bit; the reported
    covariance is the one without, covering the spread of the reported candidates (their
    energies out as ``candidate_energy``) about the reported estimate; shape σ unchanged."""
    g = torch.Generator().manual_seed(3)
    x = synthesize_motion(model, model.rough_shape().expand(2, -1), 3, g,
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=0))
    cfg = PipelineConfig(coarse=CoarseConfig(candidates=24, init_candidates=192, keep=4,
                                             refine_steps=1), init_block_draws=8,
                         init_starts=2, track_block_draws=6, track_refine_steps=2,
                         track_palm_turns=2, kept_candidates=6, dtype="float64",
                         palm_corner=None)
    on = SilhouetteTracker(model, cfg).track(masks, keep_cov=True)
    off = SilhouetteTracker(model, replace(cfg, candidate_spread=False)).track(masks,
                                                                                keep_cov=True)
    for name in ("mean", "filter_std", "candidates", "candidate_energy"):
        assert torch.equal(getattr(on, name), getattr(off, name)), name
    L = model.layout
    B, T, K, n = on.candidates.shape
    assert on.candidate_energy.shape == (B, T, K)
    spread = candidate_spread(on.mean.reshape(B * T, n), on.candidates.reshape(B * T, K, n),
                              on.candidate_energy.reshape(B * T, K), cfg.coarse.temperature,
                              slice(L.t.start, L.theta.stop), L.theta, mirror_symmetry(model))
    want = cover(off.cov.reshape(B * T, n, n), spread, slice(L.t.start, L.theta.stop))
    torch.testing.assert_close(on.cov, want.reshape(B, T, n, n), rtol=1e-12, atol=1e-12)
    assert torch.equal(on.std[..., L.shape], off.std[..., L.shape])
    assert (on.std[..., L.theta] > off.std[..., L.theta]).any()


def test_cover_is_at_least_either():
    """``cover(P, S)`` = P + [S - P]₊ on the block (NumPy eigh in float64 as the reference):
    P where S is 0, S where P is 0 there, ⪰ both, its diagonal at least the larger of
    theirs; untouched outside the block."""
    g = torch.Generator().manual_seed(1)
    B, n, rows = 5, 9, slice(1, 7)
    A = torch.randn(B, n, n, generator=g, dtype=F64)
    P = A @ A.transpose(-1, -2) + 0.1 * torch.eye(n, dtype=F64)
    C = torch.randn(B, 6, 3, generator=g, dtype=F64)
    S = torch.zeros(B, n, n, dtype=F64)
    S[:, rows, rows] = 2 * C @ C.transpose(-1, -2)  # rank 3: above P in some directions only
    got = cover(P, S, rows)
    for b in range(B):
        p, s_ = P[b, rows, rows].numpy(), S[b, rows, rows].numpy()
        lam, V = np.linalg.eigh(s_ - p)
        np.testing.assert_allclose(got[b, rows, rows].numpy(),
                                   p + (V * np.maximum(lam, 0)) @ V.T, rtol=1e-10, atol=1e-12)
    outside = torch.ones(n, n, dtype=torch.bool)
    outside[rows, rows] = False
    assert torch.equal(got[:, outside], P[:, outside])
    eig = lambda M: torch.linalg.eigvalsh(M[:, rows, rows])  # noqa: E731
    assert (eig(got - P) > -1e-10).all() and (eig(got - S) > -1e-10).all()
    d = got.diagonal(dim1=-2, dim2=-1)
    assert (d >= torch.maximum(P, S).diagonal(dim1=-2, dim2=-1) - 1e-10).all()
    torch.testing.assert_close(cover(P, torch.zeros_like(S), rows), P,
                               rtol=0, atol=1e-12)  # no spread: the filter's own
    Z = P.clone()
    Z[:, rows, rows] = 0
    torch.testing.assert_close(cover(Z, S, rows)[:, rows, rows], S[:, rows, rows], rtol=0,
                               atol=1e-10)


def test_cover_keeps_a_covariance_that_is_not_finite():
    """A sequence whose covariance holds NaN keeps it as it is; the others are covered."""
    P = torch.eye(4, dtype=F64).repeat(2, 1, 1)
    S = torch.zeros(2, 4, 4, dtype=F64)
    S[:, :3, :3] = 4 * torch.eye(3, dtype=F64)
    P[1, 0, 1] = P[1, 1, 0] = math.nan
    got = cover(P, S, slice(0, 3))
    assert torch.equal(got[1].isnan(), P[1].isnan())
    torch.testing.assert_close(got[1].nan_to_num(), P[1].nan_to_num(), rtol=0, atol=0)
    torch.testing.assert_close(got[0], torch.diag(torch.tensor([4.0, 4, 4, 1], dtype=F64)),
                               rtol=0, atol=1e-12)
