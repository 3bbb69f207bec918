"""The tapered hand: another look of the same joints, for judging the tracker off its primitives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests._helpers.looks import check_mirror_drawn_alike, check_seeded_ragged_and_hidden
from tests._helpers.scenes import experiment_states
from torchhand.features import extract_features
from torchhand.synth import TaperedHand, render_masks, render_tapered_masks

H, W = 240, 320


@pytest.fixture(scope="module")
def scene():
    return experiment_states("r13_35", B=2, T=12, seed=4, every=4)  # x (2, 3, n)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_without_taper_rounding_or_forearm_it_is_the_primary_renderers_hand(scene):
    """Trapezoids with a disc at each end are the stadiums; the sharp palm is the box hull:
    only the sub-pixel treatment of the outlines differs."""
    m, x = scene
    plain = TaperedHand(taper=0.0, palm_round=0.0)
    a = render_tapered_masks(m, x, H, W, seed=0, look=plain, ragged=False).astype(bool)
    b = render_masks(m, x, H, W, seed=0, ragged=False).astype(bool)
    for u, v in zip(a.reshape(-1, H, W), b.reshape(-1, H, W)):
        assert v.sum() > 1500 and _iou(u, v) > 0.97


def test_fingers_taper_and_the_palm_loses_its_corners(scene):
    m, x = scene
    plain = render_tapered_masks(m, x, H, W, seed=0, ragged=False,
                                 look=TaperedHand(taper=0.0, palm_round=0.0)).astype(bool)
    look = render_tapered_masks(m, x, H, W, seed=0, ragged=False).astype(bool)
    tips = render_tapered_masks(m, x, H, W, seed=0, ragged=False,
                                look=TaperedHand(palm_round=0.0)).astype(bool)
    # the taper adds at the finger bases and takes at the tips; the palm rounding only takes
    # (up to a few pixels where a disc and the hull's edge are rasterised apart)
    assert (tips & ~plain).any() and (plain & ~tips).any()
    assert ((look & ~tips).sum((2, 3)) <= 5).all() and ((tips & ~look).sum((2, 3)) > 20).all()


def test_a_forearm_runs_out_of_the_image_and_the_features_see_it(scene):
    m, x = scene
    arm = render_tapered_masks(m, x, H, W, seed=0, ragged=False, look=TaperedHand(forearm=4.0))
    assert arm[..., -1, :].any(axis=-1).all()  # every frame reaches the bottom border
    f = extract_features(torch.from_numpy(arm.reshape(-1, H, W)))
    assert f.forearm.all()
    no_arm = render_tapered_masks(m, x, H, W, seed=0, ragged=False)
    assert not no_arm[..., -1, :].any()


def test_seeded_ragged_and_hidden_finger(scene):
    check_seeded_ragged_and_hidden(render_tapered_masks, *scene, H, W)


def test_the_tapered_hand_keeps_the_image_symmetry(scene):
    """The experiment's metric scores two_finger up to its mirror labelling: this renderer too
    must draw both labellings alike."""
    check_mirror_drawn_alike(render_tapered_masks, *scene, H, W, look=TaperedHand(forearm=2.0))


def test_a_pinhole_camera_far_away_is_the_weak_perspective_one(scene):
    m, x = scene
    weak = render_tapered_masks(m, x, H, W, seed=0, ragged=False).astype(bool)
    far = render_tapered_masks(m, x, H, W, seed=0, ragged=False,
                               look=TaperedHand(focal_px=1e7)).astype(bool)
    assert (weak != far).mean() < 2e-5
    near = render_tapered_masks(m, x, H, W, seed=0, ragged=False,
                                look=TaperedHand(focal_px=250.0)).astype(bool)
    assert ((near != weak).sum((2, 3)) > 50).all()  # (where, the test below pins)


def test_the_pinhole_projects_through_one_centre(scene):
    """Each FK point lands where the ray from the camera's centre (f in front of the origin's
    depth, above the principal point) meets the image plane through the origin (float64, from
    the rotated points)."""
    from torchhand.model.camera import rotate
    from torchhand.synth.tapered import _pinhole

    m, x = scene
    x = x.reshape(-1, m.n).double()
    L = m.layout
    f, pp = 250.0, torch.tensor([150.0, 110.0], dtype=x.dtype)
    img, _, ppm, _, mag = _pinhole(m, x, np.zeros((1, 3)), f, tuple(pp.tolist()))
    q, t = x[:, L.q], x[:, L.t]
    p = rotate(q, m.kinematics.points(x))  # (M, P, 3) about the origin, px
    p = torch.cat([p[..., :2] + t[:, None], p[..., 2:]], -1)  # the origin at (t, 0)
    eye = torch.cat([pp, pp.new_tensor([-f])])  # the camera centre (3,)
    ray = p - eye
    hit = eye[:2] + ray[..., :2] * (-eye[2] / ray[..., 2])[..., None]  # on the plane z = 0
    np.testing.assert_allclose(img, hit.numpy(), atol=1e-9)
    np.testing.assert_allclose(mag, (f / ray[..., 2]).numpy(), rtol=1e-12)
    assert ppm.shape == (x.shape[0],) and (mag.max(1) > 1.02).all() and (mag.min(1) < 0.98).all()


@pytest.mark.parametrize("bad, match", [(dict(taper=-0.1), "taper"),
                                        (dict(focal_px=1.0), "focal_px"),
                                        (dict(forearm=True), "forearm"),
                                        (dict(palm_round="x"), "palm_round")])
def test_bad_looks_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        TaperedHand(**bad)


def test_bad_inputs_are_refused(scene):
    m, x = scene
    with pytest.raises(ValueError, match="x: expected"):
        render_tapered_masks(m, x[0], H, W, seed=0)
    with pytest.raises(ValueError, match="hide"):
        render_tapered_masks(m, x, H, W, seed=0, hide=np.zeros((1, 1), int))
    with pytest.raises(TypeError, match="look"):
        render_tapered_masks(m, x, H, W, seed=0, look=dict(taper=0.1))
