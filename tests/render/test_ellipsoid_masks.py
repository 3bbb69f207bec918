"""The ellipsoid hand: a second look of the same joints, drawn by another construction."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from tests._helpers.looks import check_mirror_drawn_alike, check_seeded_ragged_and_hidden
from tests._helpers.scenes import experiment_states
from torchhand.features import extract_features
from torchhand.model.camera import Camera
from torchhand.synth import EllipsoidHand, render_ellipsoid_masks, render_masks
from torchhand.synth.ellipsoids import spheroid_ellipses, superellipsoid_points
from torchhand.synth.silhouettes import camera_geometry

H, W = 240, 320
CLEAN = EllipsoidHand(blur_px=0.0)


@pytest.fixture(scope="module")
def scene():
    return experiment_states("r13_35", B=2, T=12, seed=4, every=4)  # x (2, 3, n)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def _sampled_spheroid_mask(a3, b3, r, overlap, f=4):
    """A reference that never forms the ellipse: dense points of the spheroid's surface in 3-D,
    projected by dropping depth, their convex hull filled at f× and area-averaged."""
    d = b3 - a3
    L = np.linalg.norm(d)
    u = d / L
    v = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    v /= np.linalg.norm(v)
    w = np.cross(u, v)
    s = superellipsoid_points(2.0, 64)  # the unit sphere
    p = 0.5 * (a3 + b3) + (0.5 * (1 + overlap) * L * s[:, :1]) * u + (r * s[:, 1:2]) * v \
        + (r * s[:, 2:]) * w
    hull = cv2.convexHull(((p[:, :2] + 0.5) * f - 0.5).astype(np.float32))
    canvas = np.zeros((H * f, W * f), np.uint8)
    cv2.fillConvexPoly(canvas, np.round(hull * 256).astype(np.int32), 1, cv2.LINE_8, 8)
    cover = cv2.resize(canvas.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
    return cover > 0.5


def _ellipse_mask(centre, axes, angle):
    """Pixel centres inside the ellipse, by its quadratic form."""
    a = np.radians(angle)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    Minv = R @ np.diag(1.0 / np.asarray(axes) ** 2) @ R.T
    yy, xx = np.mgrid[:H, :W]
    d = np.stack([xx, yy], -1) - centre
    return np.einsum("...i,ij,...j->...", d, Minv, d) <= 1.0


@pytest.mark.parametrize("tilt", [0.0, 0.6, 1.2, 1.5])
def test_a_spheroids_image_is_the_ellipse_its_sampled_surface_fills(tilt):
    """The closed-form ellipse against the hull of the spheroid's projected surface points,
    from a link lying in the image plane to one pointing nearly at the camera."""
    a3 = np.array([150.0, 120.0, 0.0])
    b3 = a3 + 60.0 * np.array([np.cos(tilt) * 0.8, np.cos(tilt) * 0.6, np.sin(tilt)])
    centre, axes, angle = spheroid_ellipses(a3, b3, np.array(12.0), 0.3)
    got = _ellipse_mask(centre, axes, angle)
    ref = _sampled_spheroid_mask(a3, b3, 12.0, 0.3)
    assert ref.sum() > 440 and _iou(got, ref) > 0.98


def test_the_palm_is_the_superellipsoid_inscribed_in_its_box():
    p = superellipsoid_points(3.0)
    np.testing.assert_allclose((np.abs(p) ** 3).sum(-1), 1.0, rtol=1e-12)
    assert np.abs(p).max() <= 1 + 1e-12 and np.abs(p).max(0).min() > 0.99  # touches each face


def test_it_is_another_hand_than_the_primary_renderers(scene):
    """Same joints, same place, not the same pixels: the spheroids pinch at the joints and the
    palm loses its corners, so the hand is smaller, but it overlaps the primary one mostly."""
    m, x = scene
    a = render_ellipsoid_masks(m, x, H, W, seed=0, look=CLEAN, ragged=False).astype(bool)
    b = render_masks(m, x, H, W, seed=0, ragged=False).astype(bool)
    for u, v in zip(a.reshape(-1, H, W), b.reshape(-1, H, W)):
        assert 0.7 < _iou(u, v) < 0.93 and (u & ~v).sum() < 0.05 * u.sum()


def test_the_features_see_its_fingers_and_drop_its_specks(scene):
    """Specks and holes change nothing the features see; they see a finger and the palm in
    all frames but one (both fingers in one line with a palm seen edge-on: "not seen")."""
    m, x = scene
    seen = []
    for look in (EllipsoidHand(blobs=6, holes=4), EllipsoidHand(blobs=0, holes=0)):
        masks = render_ellipsoid_masks(m, x, H, W, seed=3, look=look)
        seen.append(extract_features(torch.from_numpy(masks.reshape(-1, H, W))))
    f, plain = seen
    assert (f.valid.any(1) == plain.valid.any(1)).all() and f.valid.any(1).sum() >= 5
    assert (f.palm_valid == plain.palm_valid).all() and f.palm_valid.sum() >= 5
    for cleaned in f.masks.numpy().astype(np.uint8):
        assert cv2.connectedComponents(cleaned)[0] == 2  # the hand alone


def test_seeded_edges_specks_and_a_hidden_finger(scene):
    m, x = scene
    a = check_seeded_ragged_and_hidden(render_ellipsoid_masks, m, x, H, W)
    n_parts = [cv2.connectedComponents(v)[0] - 1 for v in a.reshape(-1, H, W)]
    assert max(n_parts) > 1  # a speck apart from the hand


def test_the_ellipsoid_hand_keeps_the_image_symmetry(scene):
    """The experiment scores two_finger up to its mirror labelling: both labellings must be
    drawn alike."""
    check_mirror_drawn_alike(render_ellipsoid_masks, *scene, H, W)


def test_the_ellipses_sit_on_the_links(scene):
    """Each link's ellipse is centred on its projected midpoint, its first axis along it."""
    m, x = scene
    pts, _, t, ppm = camera_geometry(m, x.reshape(-1, m.n))
    lk = m.links
    a3, b3 = pts[:, lk.start.numpy()], pts[:, lk.end.numpy()]
    r = 0.5 * lk.thickness.numpy() * ppm[:, None]
    c, axes, ang = spheroid_ellipses(a3, b3, r, 0.3)
    np.testing.assert_allclose(c, 0.5 * (a3 + b3)[..., :2], atol=1e-12)
    d = (b3 - a3)[..., :2]
    np.testing.assert_allclose(np.degrees(np.arctan2(d[..., 1], d[..., 0])), ang, atol=1e-9)
    assert (axes[..., 1] == r).all() and (axes[..., 0] <= 0.65 * np.linalg.norm(
        b3 - a3, axis=-1) + 1e-9).all()


@pytest.mark.parametrize("bad, match", [(dict(overlap=-0.1), "overlap"),
                                        (dict(thickness=0.0), "thickness"),
                                        (dict(palm_power=1.0), "palm_power"),
                                        (dict(blobs=-1), "blobs"),
                                        (dict(holes=1.5), "holes")])
def test_bad_looks_say_which_field(bad, match):
    with pytest.raises(ValueError, match=match):
        EllipsoidHand(**bad)


def test_bad_inputs_say_which_argument(scene):
    m, x = scene
    with pytest.raises(TypeError, match="look"):
        render_ellipsoid_masks(m, x, seed=0, look="tapered")
    with pytest.raises(ValueError, match="x: expected"):
        render_ellipsoid_masks(m, x[0], seed=0)
    with pytest.raises(ValueError, match="perspective"):
        render_ellipsoid_masks(m.with_camera(Camera("perspective", focal_px=250.0)), x, seed=0)
