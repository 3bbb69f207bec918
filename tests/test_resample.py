"""Masks resampled to the tuned hand size (torchhand.resample): the state's map against the
camera's projection and autograd, the factor's rule, and a tracker on masks twice the size
returning the same track in the input's pixels."""

from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from tests._helpers.scenes import tracked_model
from torchhand.coarse.search import CoarseConfig
from torchhand.model import load_model
from torchhand.resample import StateScaling, hand_size, resample_factors, resample_masks
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker
from torchhand.tracker import initial_belief
from torchhand.tracker.hypotheses import HypothesisSet

F64 = torch.float64


@pytest.fixture(scope="module")
def model():
    return load_model("two_finger")


@pytest.mark.parametrize("s", [0.5, 2 ** -0.75, 2 ** 0.25, 2.0])
def test_state_map_moves_every_image_point_as_the_resampling(model, s):
    """Projecting the mapped state gives each point's image position resampled,
    s (p + 1/2) - 1/2, for a weak-perspective camera."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(5, model.n, generator=g, dtype=F64)
    x[:, model.layout.t] *= 50
    p = torch.randn(5, 7, 3, generator=g, dtype=F64) * 30
    L, cam = model.layout, model.camera
    sc = StateScaling(L, s)
    w = sc.to_working(x)
    want = s * (cam.project(x[:, L.t], x[:, L.q], p) + 0.5) - 0.5
    torch.testing.assert_close(cam.project(w[:, L.t], w[:, L.q], p), want, rtol=1e-12,
                               atol=1e-10)
    torch.testing.assert_close(sc.to_input(w), x, rtol=1e-12, atol=1e-10)
    sh = L.shape
    torch.testing.assert_close(w[:, L.theta.start: sh.stop], x[:, L.theta.start: sh.stop],
                               rtol=0, atol=0)


def test_covariance_map_is_the_jacobian_sandwich(model):
    g = torch.Generator().manual_seed(1)
    A = torch.randn(2, model.n, model.n, generator=g, dtype=F64)
    cov = A @ A.mT
    x = torch.randn(model.n, dtype=F64)
    sc = StateScaling(model.layout, 2 ** 0.75)
    J = torch.autograd.functional.jacobian(sc.to_working, x)
    torch.testing.assert_close(sc.cov_to_working(cov), J @ cov @ J.T, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(sc.cov_to_input(sc.cov_to_working(cov)), cov, rtol=1e-12,
                               atol=1e-12)
    std = cov.diagonal(dim1=-2, dim2=-1).sqrt()
    torch.testing.assert_close(sc.std_to_input(sc.cov_to_working(cov).diagonal(
        dim1=-2, dim2=-1).sqrt()), std, rtol=1e-12, atol=1e-12)
    M = torch.randn(2, model.n, 4, generator=g, dtype=F64)  # rows move as the state does
    torch.testing.assert_close(sc.rows_to_working(M), J @ M, rtol=1e-12, atol=1e-12)


def test_resample_factor_rule():
    f = resample_factors(np.array([22.0, 30.0, 15.0, 8.0, np.nan, 44.0, 22 * 1.6, 22 * 1.52]),
                         22.0, 1.5)
    # within the band, small (never up), not seen: 1; 1/1.6 -> 2^-0.75, 1/1.52 -> 2^-0.5
    assert f.tolist() == [1.0, 1.0, 1.0, 1.0, 1.0, 0.5, 2 ** -0.75, 2 ** -0.5]
    assert (resample_factors(np.array([80.0]), 22.0, 0.0) == 1).all()  # never
    # beyond the band, never rounded back to 1
    assert resample_factors(np.array([22.0 * 1.05]), 22.0, 1.02).tolist() == [2 ** -0.25]


def test_hand_size_of_a_disc_with_a_hole_and_a_blob():
    m = np.zeros((200, 240), np.uint8)
    cv2.circle(m, (120, 100), 40, 1, -1)
    cv2.circle(m, (120, 100), 6, 0, -1)  # a hole: filled
    cv2.circle(m, (20, 20), 8, 1, -1)  # a small blob: not the largest
    assert abs(hand_size(m) - np.sqrt(np.pi) * 40) <= 1.5
    assert np.isnan(hand_size(np.zeros_like(m)))


@pytest.mark.parametrize("s", [0.5, 2 ** -0.75, 2 ** 0.75, 2.0])
def test_resampled_disc_lands_where_the_state_map_says(s):
    m = np.zeros((240, 320), np.uint8)
    cv2.circle(m, (130, 90), 30, 1, -1)
    r = resample_masks(m[None], s)[0]
    assert r.shape == (round(240 * s), round(320 * s)) and set(np.unique(r)) <= {0, 1}
    ys, xs = np.nonzero(m)
    yr, xr = np.nonzero(r)
    np.testing.assert_allclose([xr.mean(), yr.mean()],
                               s * (np.array([xs.mean(), ys.mean()]) + 0.5) - 0.5, atol=0.15)
    assert abs(np.sqrt(len(xr) / np.pi) - s * np.sqrt(len(xs) / np.pi)) < 0.3


def _config():
    return PipelineConfig(coarse=CoarseConfig(candidates=24, init_candidates=192, keep=4,
                                              refine_steps=1), init_block_draws=8,
                          init_starts=2, track_block_draws=6, track_refine_steps=4,
                          track_palm_turns=4, kept_candidates=6, dtype="float64")


@pytest.mark.parametrize("continuing", [False, True])
def test_tracker_on_masks_twice_the_size_returns_the_same_track_in_their_pixels(model,
                                                                                continuing):
    """Masks whose every pixel is a 2×2 block: the tracker measures hands twice the tuned
    size, resamples by exactly 1/2 (area averaging gives back the original masks) and maps
    the estimates back, so its track is the original's mapped by s = 2 — from the first-frame
    search, or continuing from a belief given in the larger masks' pixels."""
    model = tracked_model()  # the palm's corner cut a state, as the tracker has it
    g = torch.Generator().manual_seed(3)
    x = synthesize_motion(model, model.rough_shape().expand(2, -1), 4, g,
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=0, ragged=False))
    big = masks.repeat_interleave(2, 2).repeat_interleave(2, 3)
    cfg = replace(_config(), working_size_px=66.0)  # these hands: ~65 px, twice that -> 1/2
    kw, kw_big = {}, {}
    if continuing:
        L = model.layout
        mean, cov = initial_belief(model, x[:, 0, L.pose], model.rough_shape(), cfg.tracker)
        hs = HypothesisSet.from_belief(mean, cov, cfg.tracker.hypotheses)
        up = StateScaling(L, 2.0)
        kw = {"initial": hs}
        kw_big = {"initial": hs.replace(mean=up.to_working(hs.mean),
                                        cov=up.cov_to_working(hs.cov))}
        masks, big = masks[:, 1:], big[:, 1:]
    one = SilhouetteTracker(model, cfg).track(masks, keep_cov=True, **kw)
    two = SilhouetteTracker(model, cfg).track(big, keep_cov=True, **kw_big)
    assert (one.resampled == 1).all() and (two.resampled == 0.5).all()
    assert ((two.hand_size_px / one.hand_size_px - 2).abs() < 0.05).all()
    assert (one.coarse_grid_scale == 0.25).all() and (two.coarse_grid_scale == 0.25).all()
    back = StateScaling(model.layout, 2.0)  # the original's pixels -> the larger masks'
    for got, want in ((two.mean, back.to_working(one.mean)),
                      (two.candidates, back.to_working(one.candidates)),
                      (two.cov, back.cov_to_working(one.cov))):
        torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-9)
    g2 = back._gain(one.std, False)
    torch.testing.assert_close(two.std, one.std * g2, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(two.filter_std, one.filter_std * g2, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(two.coarse_energy, one.coarse_energy, rtol=1e-9, atol=1e-12)
    # resample_beyond and finer_grid_beyond <= 1: neither, no radius measured
    off = SilhouetteTracker(model, replace(cfg, resample_beyond=1.0, finer_grid_beyond=0.0)
                            ).track(big[:1, :1])
    assert (off.resampled == 1).all() and off.hand_size_px.isnan().all()


def test_each_sequence_is_sized_alone_whatever_its_batch(model):
    """A batch of a hand at the tuned size and one twice as large (the same canvas): each
    sequence is resampled by its own size, and its track is what tracking it alone gives."""
    g = torch.Generator().manual_seed(3)
    x = synthesize_motion(model, model.rough_shape().expand(2, -1), 3, g,
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    small = render_masks(model, x[:1], 480, 640, seed=0, ragged=False)  # size ~65 px
    big = render_masks(model, x[1:], 240, 320, seed=0, ragged=False).repeat(2, 2).repeat(2, 3)
    masks = torch.from_numpy(np.concatenate([small, big]))
    cfg = replace(_config(), working_size_px=66.0)
    both = SilhouetteTracker(model, cfg).track(masks, keep_cov=True)
    assert both.resampled.tolist() == [1.0, 0.5]
    for b in range(2):
        alone = SilhouetteTracker(model, cfg).track(masks[b:b + 1], keep_cov=True)
        for f in ("mean", "std", "candidates", "cov", "coarse_energy", "resampled",
                  "hand_size_px", "coarse_grid_scale", "n_live"):
            torch.testing.assert_close(getattr(both, f)[b:b + 1], getattr(alone, f),
                                       rtol=1e-6, atol=1e-6, equal_nan=True, msg=f)


def test_tracker_refuses_sequences_without_frames(model):
    with pytest.raises(ValueError, match="at least one frame"):
        SilhouetteTracker(model, _config()).track(torch.zeros(2, 0, 240, 320, dtype=torch.uint8))


def test_small_hands_take_a_finer_coarse_grid_not_resampled_masks(model):
    """Hands of ~0.4 times the tuned size: the masks stay, the coarse stage takes blocks of
    2 px instead of 4, and the track is that of a tracker configured with that grid."""
    g = torch.Generator().manual_seed(4)
    x = synthesize_motion(model, model.rough_shape().expand(2, -1), 3, g,
                          Motion(scale=0.35, wrist=(80.0, 107.0), wrist_drift_px=5.0))
    masks = torch.from_numpy(render_masks(model, x, 120, 160, seed=0, ragged=False))
    cfg = _config()
    auto = SilhouetteTracker(model, cfg).track(masks)
    assert (auto.resampled == 1).all() and (auto.coarse_grid_scale == 0.5).all()
    assert (auto.hand_size_px * cfg.finer_grid_beyond < cfg.working_size_px).all()
    fixed = SilhouetteTracker(model, replace(cfg, finer_grid_beyond=0.0, coarse=replace(
        cfg.coarse, grid_scale=0.5))).track(masks)
    assert (fixed.coarse_grid_scale == 0.5).all()
    torch.testing.assert_close(auto.mean, fixed.mean, rtol=0, atol=0)
    torch.testing.assert_close(auto.candidates, fixed.candidates, rtol=0, atol=0)
    plain = SilhouetteTracker(model, replace(cfg, finer_grid_beyond=0.0)).track(masks)
    assert (plain.coarse_grid_scale == 0.25).all()
