"""The perspective camera: the exact pinhole on top of the weak-perspective state, its limit,
its Jacobians (outline samples included) and its silhouettes against OpenCV's pinhole hand.

(The observation's Jacobian under it is pinned with the other cameras in
test_kinematics_observation.py.)
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.testing import assert_close

from tests._helpers.scenes import experiment_states
from torchhand.model import Camera, load_model
from torchhand.model.camera import rotate
from torchhand.model.outline import OutlineSamples
from torchhand.render.primitives import project_primitives
from torchhand.render.soft import dense_sdf
from torchhand.synth import TaperedHand, render_tapered_masks

F64 = torch.float64
H, W = 240, 320
PP = ((W - 1) / 2, (H - 1) / 2)


def pinhole(f: float, pp=PP) -> Camera:
    return Camera("perspective", focal_px=f, principal_point=pp)


@pytest.fixture(scope="module")
def scene():
    m, x = experiment_states("r13_35", B=2, T=12, seed=4, every=4)  # x (2, 3, n)
    return m, x.reshape(-1, m.n).to(F64)


def test_it_is_the_ray_through_the_camera_centre(scene):
    """The camera's centre is f in front of the origin's depth, over the principal point; each
    point is seen where its ray meets the plane through the origin (float64, independent)."""
    m, x = scene
    f = 250.0
    cam = pinhole(f)
    L = m.layout
    q, t = x[:, L.q], x[:, L.t]
    p = m.kinematics.points(x)
    c = rotate(q, p)
    c = torch.cat([c[..., :2] + t[:, None], c[..., 2:]], -1)  # the origin at (t, 0)
    eye = torch.tensor([PP[0], PP[1], -f], dtype=F64)
    ray = c - eye
    hit = eye[:2] + ray[..., :2] * (f / ray[..., 2])[..., None]
    assert_close(cam.project(t, q, p), hit, rtol=0, atol=1e-10)
    u, g = cam.project_magnified(t, q, p)
    assert_close(u, hit, rtol=0, atol=1e-10)
    assert_close(g, f / ray[..., 2], rtol=1e-13, atol=0)
    # the origin is seen at t with the weak-perspective scale
    assert_close(cam.project(t, q, torch.zeros_like(p[:, :1])), t[:, None], rtol=0, atol=1e-12)


def test_a_long_focal_length_is_weak_perspective(scene):
    m, x = scene
    far = m.with_camera(pinhole(1e9))
    a, b = project_primitives(m, x), project_primitives(far, x)
    for name in ("a", "b", "radius", "centre", "gen"):
        assert_close(getattr(b, name), getattr(a, name), rtol=1e-6, atol=1e-5)
    pa, Ja, va = OutlineSamples(m).points_and_jacobian(x)
    pb, Jb, vb = OutlineSamples(far).points_and_jacobian(x)
    assert_close(pb, pa, rtol=0, atol=1e-5)
    assert_close(Jb, Ja, rtol=1e-6, atol=1e-5)
    assert torch.equal(va, vb)


def test_outline_samples_jacobian_matches_finite_differences(scene):
    m, x = scene
    pm = m.with_camera(pinhole(250.0))
    out = OutlineSamples(pm)
    p, J, _ = out.points_and_jacobian(x[:3])
    eps = 1e-6
    for b in range(3):
        E = torch.eye(pm.n, dtype=F64) * eps
        hi = out.points_and_jacobian(x[b:b + 1] + E)[0]  # (n, K, 2)
        lo = out.points_and_jacobian(x[b:b + 1] - E)[0]
        fd = ((hi - lo) / (2 * eps)).permute(1, 2, 0)  # (K, 2, n)
        assert_close(J[b], fd, rtol=1e-5, atol=1e-5)
    # and the nearer parts are wider, the farther narrower, than weak perspective draws them
    r_w = project_primitives(m, x).radius
    r_p = project_primitives(pm, x).radius
    assert ((r_p / r_w - 1).abs().amax(1) > 0.02).all()


def test_the_palm_zonotope_is_the_corners_least_squares_fit(scene):
    """Under perspective the box's image is no zonotope: the palm is drawn as the one whose 8
    corners are nearest (least squares) the pinhole's images of the box's corners."""
    m, x = scene
    pm = m.with_camera(pinhole(250.0))
    L = m.layout
    centre, gen = pm.palm_zonotope(x)
    rw, rh, rd = x[:, L.palm].unbind(-1)
    sign = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    for b in range(len(x)):
        corners = torch.tensor(np.c_[0.5 * sign[:, 0] * rw[b].item(),
                                     0.5 * rh[b].item() + 0.5 * sign[:, 1] * rh[b].item(),
                                     0.5 * sign[:, 2] * rd[b].item()])[None]
        u = pm.camera.project(x[b:b + 1, L.t], x[b:b + 1, L.q], corners)[0].numpy()  # (8, 2)
        A = np.c_[np.ones(8), 0.5 * sign]  # corner = c + Σ σ_i g_i / 2
        want, *_ = np.linalg.lstsq(A, u, rcond=None)
        np.testing.assert_allclose(centre[b].numpy(), want[0], atol=1e-10)
        np.testing.assert_allclose(gen[b].numpy(), want[1:], atol=1e-10)


def test_its_silhouettes_are_opencvs_pinhole_hand(scene):
    """The soft rasteriser's hand under the perspective camera against OpenCV filling the
    same joints through the same pinhole (trapezoids and discs, the box's hull): the capsule's
    one radius and the palm's zonotope are its only approximations."""
    m, x = scene
    f = 250.0
    look = TaperedHand(taper=0.0, palm_round=0.0, focal_px=f)
    ref = render_tapered_masks(m, x.float().view(2, 3, -1), H, W, seed=0, ragged=False,
                               look=look).reshape(-1, H, W).astype(bool)
    weak = render_tapered_masks(m, x.float().view(2, 3, -1), H, W, seed=0, ragged=False,
                                look=TaperedHand(taper=0.0, palm_round=0.0)
                                ).reshape(-1, H, W).astype(bool)
    with torch.no_grad():  # the soft mask's limit: inside where the sdf is negative
        soft = dense_sdf(project_primitives(m.with_camera(pinhole(f)), x), H, W).numpy() < 0
        soft_weak = dense_sdf(project_primitives(m, x), H, W).numpy() < 0
    iou = lambda a, b: (a & b).sum((1, 2)) / (a | b).sum((1, 2))  # noqa: E731
    got, before = iou(soft, ref), iou(soft_weak, ref)
    assert (got > 0.95).all(), got
    assert (got > before + 0.03).all(), (got, before)  # weak perspective misses the pinhole
    assert (iou(soft_weak, weak) > 0.95).all()


def test_a_point_at_or_behind_the_camera_stays_finite():
    """A search's draw can put a fingertip there: it is seen as at a tenth of f, with no slope
    toward the camera."""
    cam = pinhole(100.0, (0.0, 0.0))
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=F64)  # identity: c = p
    p = torch.tensor([[[10.0, 0.0, -100.0], [10.0, 0.0, -300.0], [10.0, 0.0, -90.0],
                       [10.0, 0.0, -50.0]]], dtype=F64)
    t = torch.zeros(1, 2, dtype=F64)
    dp = torch.eye(3, 9, dtype=F64).expand(1, 4, 3, 9).clone()  # p's entries as x[0:3]
    u, J, g, dg = cam.project_jacobian(t, q, p, dp, slice(3, 5), slice(5, 9),
                                       magnification=True)
    assert torch.isfinite(u).all() and torch.isfinite(J).all()
    assert_close(g[0], torch.tensor([10.0, 10.0, 10.0, 2.0], dtype=F64))
    assert (dg[0, :3] == 0).all() and dg[0, 3, 2] != 0
    assert_close(u[0, :, 0], 10.0 * g[0])


@pytest.mark.parametrize("kw, match", [
    (dict(kind="perspective"), "focal_px"),
    (dict(kind="perspective", focal_px=-3.0), "focal_px"),
    (dict(kind="perspective", focal_px=200.0, principal_point=(1.0,)), "principal_point"),
    (dict(kind="perspective", focal_px=200.0, principal_point=(1.0, float("nan"))),
     "principal_point"),
    (dict(kind="weak_perspective", focal_px=200.0), "focal_px"),
    (dict(kind="pinhole"), "kind")])
def test_bad_cameras_say_which_argument(kw, match):
    with pytest.raises(ValueError, match=match):
        Camera(**kw)


def test_a_tracker_with_the_perspective_camera_keeps_the_input_pixels():
    """Its focal length and principal point are the input's pixels: a large hand is not
    resampled under it."""
    from torchhand.track import PipelineConfig, SilhouetteTracker

    m = load_model("two_finger", pinhole(500.0))
    tr = SilhouetteTracker(m, PipelineConfig())
    s, g = tr._sizing(np.array([70.0, 200.0, 30.0]))
    np.testing.assert_array_equal(s, [1.0, 1.0, 1.0])
    assert g[2] > g[0]  # a small hand still gets the finer grid
