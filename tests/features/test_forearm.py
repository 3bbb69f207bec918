"""A forearm is cut off at the wrist; a hand without one is left as it is."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests._helpers.scenes import experiment_states
from torchhand.features import cut_forearm, extract_features
from torchhand.synth import TaperedHand, render_masks, render_tapered_masks

H, W = 240, 320


@pytest.fixture(scope="module")
def arm_and_hand():
    """The tapered hand with and without a forearm, 2 sequences × 4 frames."""
    m, x = experiment_states("r13_40", B=2, T=16, seed=6, every=4)
    arm = render_tapered_masks(m, x, H, W, seed=0, look=TaperedHand(forearm=4.0))
    hand = render_tapered_masks(m, x, H, W, seed=0)
    return m, x, torch.from_numpy(arm.reshape(-1, H, W)), torch.from_numpy(hand.reshape(-1, H, W))


def test_the_arm_goes_and_the_hand_stays(arm_and_hand):
    _, _, arm, hand = arm_and_hand
    f = extract_features(arm)
    assert f.forearm.all() and f.wrist_valid.all()
    cut = cut_forearm(arm, f).bool()
    a, h = arm.bool(), hand.bool()
    arm_px = (a & ~h).sum((1, 2))
    left = (cut & ~h).sum((1, 2))  # arm pixels the cut kept
    lost = (h & ~cut).sum((1, 2))  # hand pixels it took
    assert (arm_px > 300).all()
    # the line across the narrowest place keeps a little arm where the palm is edge-on
    assert left.sum() < 0.25 * arm_px.sum() and (left < 0.6 * arm_px).all()
    assert (lost < 0.02 * h.sum((1, 2))).all()
    assert not (cut & ~a).any()  # it only clears
    assert not cut[:, -1].any()  # the silhouette no longer reaches the bottom border


def test_without_a_forearm_nothing_changes_and_batches_cut_alike(arm_and_hand):
    m, x, arm, hand = arm_and_hand
    f = extract_features(hand)
    assert not f.forearm.any()
    assert cut_forearm(hand, f) is hand
    prim = torch.from_numpy(render_masks(m, x, H, W, seed=1).reshape(-1, H, W))
    assert cut_forearm(prim, extract_features(prim)) is prim
    both = torch.cat([arm[:3], hand[:3]])
    fb = extract_features(both)
    out = cut_forearm(both, fb)
    for i in range(len(both)):
        one = both[i:i + 1]
        assert torch.equal(out[i:i + 1], cut_forearm(one, extract_features(one)))
    assert torch.equal(out[3:], hand[:3]) and out.dtype == both.dtype


def test_margin_keeps_a_strip_and_bad_features_are_refused(arm_and_hand):
    _, _, arm, _ = arm_and_hand
    f = extract_features(arm)
    tight, loose = cut_forearm(arm, f), cut_forearm(arm, f, margin=5.0)
    assert (loose.sum((1, 2)) > tight.sum((1, 2))).all()
    with pytest.raises(ValueError, match="N = 2"):
        cut_forearm(arm[:2], f)
    blank = torch.zeros(2, H, W, dtype=torch.uint8)
    np.testing.assert_array_equal(cut_forearm(blank, extract_features(blank)).numpy(), 0)


@pytest.mark.parametrize("angle", [0.0, 20.0, -30.0])
def test_an_arm_cut_short_is_cut_at_its_neck(angle):
    """A forearm that ends in the image (a sleeve, a crop, a wrist stub), narrower than the
    palm: the wrist is where it joins the palm, not where it ends, and the stub is cut off.
    Drawn exactly (tests/features/features_synth_hands), palm 64 wide, arm 40 wide, 45 long."""
    from tests.features.features_synth_hands import centred_wrist, draw, two_finger

    # a taller image, so that the stub ends inside it
    # the hand spans 45 px below its wrist to 190 above: its middle 72.5 above the wrist
    where = dict(shape=(300, 320), wrist=centred_wrist(angle, 145.0, centre=(160.0, 150.0)))
    hand = two_finger(angle, forearm_w=40.0, forearm_len=45.0, **where)
    drawn = draw(hand)
    assert not drawn[[0, -1]].any() and not drawn[:, [0, -1]].any()
    m = torch.from_numpy(drawn.astype(np.uint8))[None]
    f = extract_features(m)
    assert f.forearm[0] and f.wrist_valid[0]
    assert np.linalg.norm(f.wrist[0].numpy() - hand.to_img(0.0, 0.0)) <= 3.0
    plain = two_finger(angle, **where)  # the same hand without the stub
    cut = cut_forearm(m, f)[0].bool().numpy()
    want = draw(plain)
    w, _, u = hand.frame()
    iy, ix = np.nonzero(cut & ~want)  # what the cut kept of the stub: a strip at the wrist
    assert ((np.stack([ix, iy], 1) - w) @ u > -3.5).all()
    assert (cut & ~want).sum() < 0.15 * (drawn & ~want).sum()
    assert (want & ~cut).sum() < 0.01 * want.sum()  # the hand stayed
    fp = extract_features(torch.from_numpy(want.astype(np.uint8))[None])
    assert not fp.forearm[0]  # without the stub: the palm's end, no arm
    # the palm's sides as without the stub: their angles within 0.01 rad, offsets 0.5 px
    np.testing.assert_allclose(f.palm_lines[0, :, 0].numpy(), fp.palm_lines[0, :, 0].numpy(),
                               atol=0.01)
    np.testing.assert_allclose(f.palm_lines[0, :, 1].numpy(), fp.palm_lines[0, :, 1].numpy(),
                               atol=0.5)


@pytest.mark.parametrize("angle", [0.0, 20.0, -30.0])
@pytest.mark.parametrize("end", ["inside", "border"])
def test_a_stub_with_a_rounded_end_is_cut_at_its_neck(angle, end):
    """A stub whose end is rounded (a half disc: its narrowest chords lie in the end, not at
    the wrist), ending inside the image or cut by its border: the wrist is still where the
    stub joins the palm. Palm 64 wide, stub 40 wide, 30 long plus its 20 px end."""
    from tests.features.features_synth_hands import centred_wrist, draw, two_finger

    if end == "inside":  # the hand spans 50 px below its wrist to 190 above
        where = dict(shape=(300, 320), wrist=centred_wrist(angle, 140.0, centre=(160.0, 150.0)))
    else:  # the bottom border cuts the stub's rounded end halfway (where the stub is lowest)
        where = dict(shape=(240, 320), wrist=(160.0 + 60.0 * np.sin(np.radians(angle)),
                                              240.0 - 40.0 * np.cos(np.radians(angle))))
    hand = two_finger(angle, forearm_w=40.0, forearm_len=30.0, forearm_round=True, **where)
    drawn = draw(hand)
    assert drawn[-1].any() == (end == "border")
    m = torch.from_numpy(drawn.astype(np.uint8))[None]
    f = extract_features(m)
    assert f.forearm[0] and f.wrist_valid[0]
    assert np.linalg.norm(f.wrist[0].numpy() - hand.to_img(0.0, 0.0)) <= 3.0
    cut = cut_forearm(m, f)[0].bool().numpy()
    w, _, u = hand.frame()
    iy, ix = np.nonzero(cut)
    assert ((np.stack([ix, iy], 1) - w) @ u > -3.5).all()  # the stub is gone to a strip


def test_the_organic_hands_wrist_is_found_above_its_stub():
    """The organic hand's wrist stub (an elliptic cylinder from the palm, seen in the
    experiment's three-quarter view, its end in the image or at its border, ~20 px beyond the
    wrist): the wrist found is the palm's wrist end, drawn from the skeleton, within 15 px in
    92 % of the frames of both users (95 % measured; 86 % before the stub's rounded end was
    kept clear of)."""
    from torchhand.synth import render_organic_masks
    from torchhand.synth.silhouettes import camera_geometry

    err = []
    for user in ("r13_35", "r13_40"):
        m, x = experiment_states(user, B=8, T=55, seed=2, every=2)
        masks = render_organic_masks(m, x, H, W, seed=0)
        _, box, t, _ = camera_geometry(m, x.reshape(-1, x.shape[-1]))
        # the box's corners (x, y, z) -> the centre of its wrist face (y = 0)
        truth = box[:, :8, :2].reshape(-1, 2, 2, 2, 2)[:, :, 0].mean((1, 2)) + t
        f = extract_features(torch.from_numpy(masks.reshape(-1, H, W)))
        ok = f.wrist_valid.numpy()
        assert ok.mean() > 0.85 and f.forearm.float().mean() > 0.8
        err.append(np.linalg.norm(f.wrist.numpy() - truth, axis=1)[ok])
    err = np.concatenate(err)
    assert (err <= 15.0).mean() >= 0.92, np.sort(err)[-10:]


def test_a_palm_narrowing_to_its_end_is_not_an_arm():
    """The palm's own end narrows on toward the wrist (rounded corners, a trapezoid, a
    superellipsoid seen edge-on): no neck, no arm, on three foreign looks' masks."""
    from torchhand.synth import (OrganicHand, render_ellipsoid_masks, render_organic_masks)

    m, x = experiment_states("r13_35", B=4, T=55, seed=2, every=3)
    for masks in (render_tapered_masks(m, x, H, W, seed=0),
                  render_ellipsoid_masks(m, x, H, W, seed=0),
                  render_organic_masks(m, x, H, W, seed=0, look=OrganicHand(wrist_length=0.0))):
        f = extract_features(torch.from_numpy(masks.reshape(-1, H, W)))
        assert f.wrist_valid.float().mean() > 0.8
        assert not f.forearm.any()
