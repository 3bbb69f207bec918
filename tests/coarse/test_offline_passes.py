"""Offline fitting (``PipelineConfig.offline``): a forward and a backward pass, combined."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from torchhand.coarse.search import CoarseConfig
from torchhand.offline import (combine_passes, reverse_belief, reverse_track, reversed_frames,
                               where_sequences)
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTrack, SilhouetteTracker
from torchhand.tracker import HypothesisSet, TrackerConfig, initial_belief
from torchhand.tracker.hypotheses import MultiHypothesisEKF
from torchhand.tracker.process import transition_matrix

F64 = torch.float64


def _small(**changes) -> PipelineConfig:
    return PipelineConfig(coarse=CoarseConfig(candidates=24, init_candidates=192, keep=4,
                                              refine_steps=1), init_block_draws=8,
                          init_starts=2, track_block_draws=6, track_refine_steps=4,
                          track_palm_turns=4, kept_candidates=6, palm_corner=None, **changes)


@pytest.fixture(scope="module")
def clip(model):
    g = torch.Generator().manual_seed(5)
    x = synthesize_motion(model, model.rough_shape().expand(3, -1), 6, g,
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    return x, torch.from_numpy(render_masks(model, x, 240, 320, seed=1))


def test_a_reversed_belief_predicts_the_frame_before(model):
    """Under constant velocity the reversed belief's prediction, reversed again, is the
    belief taken one frame back: F⁻¹ m and F⁻¹ P F⁻ᵀ (the inverse of the transition matrix,
    in float64). Reversing twice is the identity."""
    cfg = TrackerConfig(velocity_keep=1.0, hypotheses=2)
    L = model.layout
    g = torch.Generator().manual_seed(0)
    pose = torch.zeros(2, L.pose.stop, dtype=F64)
    pose[:, L.q] = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=F64)
    pose[:, L.theta] = 0.3 * torch.rand(2, 8, generator=g, dtype=F64)
    pose[:, L.dtheta] = 0.05 * torch.randn(2, 8, generator=g, dtype=F64)
    mean, cov = initial_belief(model, pose, model.rough_shape(), cfg)
    hs = HypothesisSet.from_belief(mean, cov, 2)
    twice = reverse_belief(reverse_belief(hs, L), L)
    assert torch.equal(twice.mean, hs.mean) and torch.equal(twice.cov, hs.cov)
    rev = reverse_belief(hs, L)
    assert torch.equal(rev.mean[..., L.dtheta], -hs.mean[..., L.dtheta])
    ekf = MultiHypothesisEKF(model, dataclasses.replace(cfg, accel_std_deg=0.0,
                                                        translation_std=0.0,
                                                        rotation_std_deg=0.0, scale_std=0.0))
    back = reverse_belief(ekf.predict(rev), L)
    Fi = torch.linalg.inv(transition_matrix(L, F64))
    torch.testing.assert_close(back.mean, hs.mean @ Fi.T, rtol=0, atol=1e-12)
    torch.testing.assert_close(back.cov, Fi @ hs.cov @ Fi.T, rtol=0, atol=1e-12)


def _fake_track(B, T, K, n, g, seconds) -> SilhouetteTrack:
    r = lambda *s: torch.randn(*s, generator=g, dtype=F64)  # noqa: E731
    A = r(B, T, n, n)
    e = torch.rand(B, T, K, generator=g, dtype=F64).sort(-1).values
    e[0, 0, -1] = math.inf  # a slot no candidate fills
    return SilhouetteTrack(
        mean=r(B, T, n), std=r(B, T, n).abs(), n_live=torch.randint(1, 4, (B, T), generator=g),
        spawned=torch.zeros(B, T, dtype=torch.long), rejected=torch.zeros(B, T,
                                                                          dtype=torch.long),
        candidates=r(B, T, K, n), coarse_energy=e[..., 0], observed_rows=torch.ones(B, T),
        fingers_seen=torch.ones(B, T), seconds=seconds, cov=A @ A.mT,
        filter_std=r(B, T, n).abs(), finger_scale=torch.ones(B, T, dtype=F64),
        finger_width_ratio=torch.ones(B, T, dtype=F64), candidate_energy=e,
        finger_taper=r(B, T))


@pytest.mark.parametrize("lengths", [None, (5, 3, 1)])
def test_combined_passes_follow_their_rules_entry_by_entry(model, lengths):
    """Against a loop over sequences and frames: each frame's fields from the pass with the
    lower best energy (a sequence's last frame, and the padding after it, always the
    forward's), the K lowest-energy candidates of both passes, every frame's shape the
    forward pass's at the sequence's last frame, and the covariance's pose block from the
    chosen pass beside that shape block."""
    L = model.layout
    B, T, K, n = 3, 5, 4, L.n
    g = torch.Generator().manual_seed(2)
    fwd = _fake_track(B, T, K, n, g, {"coarse": 1.0, "redetected": 2})
    bwd = _fake_track(B, T - 1, K, n, g, {"coarse": 0.5, "recovered": 1})
    out = combine_passes(fwd, bwd, L, None if lengths is None else torch.tensor(lengths))
    assert out.seconds == {"coarse": 1.5, "redetected": 2, "recovered": 1}
    sh, po = L.shape, L.pose
    for b in range(B):
        end = T - 1 if lengths is None else lengths[b] - 1
        for t in range(T):
            back = t < end and bool(bwd.coarse_energy[b, t] < fwd.coarse_energy[b, t])
            assert bool(out.backward[b, t]) == back
            src = bwd if back else fwd
            assert torch.equal(out.mean[b, t, po], src.mean[b, t, po])
            assert torch.equal(out.std[b, t, po], src.std[b, t, po])
            assert torch.equal(out.mean[b, t, sh], fwd.mean[b, end, sh])
            assert torch.equal(out.filter_std[b, t, sh], fwd.filter_std[b, end, sh])
            assert torch.equal(out.cov[b, t, po, po], src.cov[b, t, po, po])
            assert torch.equal(out.cov[b, t, sh, sh], fwd.cov[b, end, sh, sh])
            assert not out.cov[b, t, po, sh].any()
            for name in ("n_live", "finger_taper", "coarse_energy"):
                assert torch.equal(getattr(out, name)[b, t], getattr(src, name)[b, t])
            pool = [(float(e), c) for e, c in zip(fwd.candidate_energy[b, t],
                                                   fwd.candidates[b, t])]
            if t < end:
                pool += [(float(e), c) for e, c in zip(bwd.candidate_energy[b, t],
                                                        bwd.candidates[b, t])]
            best = sorted(pool, key=lambda p: p[0])[:K]  # sorted() is stable too
            assert out.candidate_energy[b, t].tolist() == [e for e, _ in best]
            assert torch.equal(out.candidates[b, t], torch.stack([c for _, c in best]))
    assert bool(out.backward.any()) and not bool(out.backward.all())
    if lengths is not None:
        assert not out.backward[2].any()  # one frame: the forward pass's alone
    with pytest.raises(ValueError, match="T - 1 = 4 frames"):
        combine_passes(fwd, fwd, L)


def test_reverse_track_flips_time_and_velocities(model):
    L = model.layout
    g = torch.Generator().manual_seed(4)
    tr = _fake_track(2, 3, 4, L.n, g, {})
    rv = reverse_track(tr, L)
    assert torch.equal(rv.std, tr.std.flip(1))
    assert torch.equal(rv.mean[..., L.theta], tr.mean.flip(1)[..., L.theta])
    assert torch.equal(rv.mean[..., L.dtheta], -tr.mean.flip(1)[..., L.dtheta])
    assert torch.equal(rv.candidates[..., L.dtheta], -tr.candidates.flip(1)[..., L.dtheta])
    th, dth = L.theta, L.dtheta
    assert torch.equal(rv.cov[..., th, dth], -tr.cov.flip(1)[..., th, dth])
    assert torch.equal(rv.cov[..., dth, dth], tr.cov.flip(1)[..., dth, dth])
    assert torch.equal(reverse_track(rv, L).cov, tr.cov)


def test_backward_frames_of_sequences_of_their_own_lengths():
    """Each sequence's frames L - 2 .. 0 in that order, then blank; the reordered backward
    track puts step L - 2 - t at frame t; ``where_sequences`` picks per sequence."""
    B, T = 3, 5
    lengths = torch.tensor([5, 3, 1])
    masks = torch.arange(1, B * T + 1, dtype=torch.uint8).view(B, T, 1, 1).expand(B, T, 2, 2)
    rev = reversed_frames(masks, lengths)
    for b in range(B):
        for k in range(T - 1):
            want = masks[b, lengths[b] - 2 - k] if k < lengths[b] - 1 else torch.zeros(2, 2)
            assert torch.equal(rev[b, k], want.to(torch.uint8)), (b, k)
    assert torch.equal(reversed_frames(masks, torch.full((B,), T)), masks[:, :-1].flip(1))
    g = torch.Generator().manual_seed(6)
    from torchhand.model import load_model
    lay = load_model("two_finger").layout
    tr = _fake_track(B, T - 1, 2, lay.n, g, {})
    on = reverse_track(tr, lay, lengths)
    for b in range(B):
        for t in range(lengths[b] - 1):
            k = lengths[b] - 2 - t
            assert torch.equal(on.std[b, t], tr.std[b, k])
            assert torch.equal(on.mean[b, t, lay.dtheta], -tr.mean[b, k, lay.dtheta])
    full = reverse_track(tr, lay, torch.full((B,), T))
    assert torch.equal(full.cov, reverse_track(tr, lay).cov)
    a = HypothesisSet.from_belief(torch.zeros(B, 4, dtype=F64), torch.eye(4, dtype=F64)
                                  .expand(B, 4, 4), 2)
    b_ = a.replace(mean=a.mean + 1)
    w = where_sequences(torch.tensor([True, False, True]), a, b_)
    assert torch.equal(w.mean[:, 0, 0], torch.tensor([0.0, 1.0, 0.0], dtype=F64))
    assert w.mean.data_ptr() != a.mean.data_ptr()


def test_offline_tracking_end_to_end(model, clip):
    """The offline track on real masks: where the forward pass is kept (the last frame
    always) its pose is the online track's bit for bit, where the backward pass is kept its
    best energy is lower, the shape is the online track's last at every frame, the kept
    candidates fit no worse slot by slot, and a sequence alone gives what it gives in its
    batch."""
    _, masks = clip
    online = SilhouetteTracker(model, _small()).track(masks)
    tr = SilhouetteTracker(model, _small(offline=True))
    seen = []
    out = tr.track(masks, progress=lambda t, T: seen.append((t, T)))
    T = masks.shape[1]
    assert seen == [(t, 2 * T - 1) for t in range(1, 2 * T)]
    back = out.backward
    assert back.shape == (3, T) and not back[:, -1].any() and back.any()
    L = model.layout
    fwd_pose = online.mean[..., L.pose]
    assert torch.equal(out.mean[..., L.pose][~back], fwd_pose[~back])
    assert (out.coarse_energy[back] < online.coarse_energy[back]).all()
    assert torch.equal(out.mean[..., L.shape], online.mean[:, -1:, L.shape].expand(-1, T, -1))
    assert (out.candidate_energy <= online.candidate_energy).all()
    assert torch.isfinite(out.mean).all() and torch.isfinite(out.std).all()
    one = tr.track(masks[1:2])
    for name in ("mean", "std", "candidates", "backward"):
        assert torch.equal(getattr(one, name)[0], getattr(out, name)[1]), name
    # sequences of their own lengths in one batch, padded with another's frames: over its
    # frames each is what it alone gives (the backward pass starts at its own last frame)
    padded = masks.clone()
    padded[1, 4:] = masks[0, 4:]
    padded[2, 2:] = masks[0, 2:]
    mixed = tr.track(padded, lengths=[T, 4, 2])
    for b, n in ((0, T), (1, 4), (2, 2)):
        alone = tr.track(masks[b:b + 1, :n])
        for name in ("mean", "std", "candidates", "backward"):
            assert torch.equal(getattr(mixed, name)[b, :n], getattr(alone, name)[0]), (b, name)
    with pytest.raises(ValueError, match=r"lengths: expected frame counts in \[1, T = 6\]"):
        tr.track(masks, lengths=[6, 7, 1])
    with pytest.raises(ValueError, match=r"lengths: expected \(B,\) = \(3,\) ints"):
        tr.track(masks, lengths=[6.0, 6.0, 6.0])
    short = tr.track(masks[:, :1])  # one frame: nothing to go back over
    assert short.backward is None and short.mean.shape[1] == 1
    with pytest.raises(ValueError, match="PipelineConfig.offline"):
        PipelineConfig(offline=1)
