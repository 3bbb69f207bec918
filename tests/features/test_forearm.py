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
