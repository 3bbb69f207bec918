"""The float64 NumPy reference hand: closed forms, its analytic Jacobian, and the torch model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchhand
from torchhand.model.layout import ParameterLayout
from torchhand.model.spec import load_spec
from torchhand.reference import NumpyHand, numpy_hand
from torchhand.reference.numpy_hand import quat_matrix, rpy_matrix

MODELS = ("two_finger", "five_finger")
CAMERAS = (("weak_perspective", 1.0), ("orthographic", 1.7))
SIZES = {"two_finger": (31, 34), "five_finger": (64, 76)}


def random_state(hand: NumpyHand, rng: np.random.Generator, min_line: float = 5.0) -> np.ndarray:
    """(n,) a valid random state: angles in their limits, lengths 30-60 px, palm ~60 px,
    |q| ≈ 1, t ≈ 100 px; redrawn until every projected line is at least ``min_line`` px."""
    joints = [jt for f in hand.spec.fingers for jt in f.joints]
    lim = np.radians(np.array([jt.limits for jt in joints]))
    J, L = len(joints), sum(jt.link is not None for jt in joints)
    while True:
        q = rng.normal(size=4)
        q *= rng.uniform(0.9, 1.1) / np.linalg.norm(q)
        x = np.concatenate([rng.uniform(80, 120, 2), q, rng.uniform(lim[:, 0], lim[:, 1]),
                            rng.normal(0, 0.05, J), rng.uniform(30, 60, L),
                            [rng.uniform(55, 70), rng.uniform(55, 75), rng.uniform(15, 25)]])
        u = hand.image_points(x)
        s0, s1 = hand.segments
        if np.linalg.norm(u[s1] - u[s0], axis=-1).min() >= min_line:
            return x


@pytest.fixture(scope="module", params=MODELS)
def name(request):
    return request.param


# ------------------------------------------------------------------------------------- structure
def test_sizes_names_and_angle_rows(name):
    hand = numpy_hand(name)
    spec = load_spec(name)
    joints = [jt for f in spec.fingers for jt in f.joints]
    layout = ParameterLayout.build([j.name for j in joints],
                                   [j.link.name for j in joints if j.link is not None])
    assert hand.names == layout.names
    assert (hand.n, hand.m) == SIZES[name]
    ang = hand.angle_rows()
    K = hand.n_keypoints
    assert not ang[: 2 * K].any() and ang[2 * K::2].all() and not ang[2 * K + 1::2].any()


def test_rotation_helpers():
    q = np.array([0.3, -0.5, 0.7, 0.2])
    R = quat_matrix(q)
    np.testing.assert_allclose(R @ R.T, (q @ q) ** 2 * np.eye(3), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), (q @ q) ** 3, rtol=1e-14)
    # URDF rpy: a pure yaw turns x into y; a pure roll turns y into z
    np.testing.assert_allclose(rpy_matrix(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rpy_matrix(math.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    r, p, y = 0.3, -0.4, 0.5
    Rz = rpy_matrix(0, 0, y) @ rpy_matrix(0, p, 0) @ rpy_matrix(r, 0, 0)
    np.testing.assert_allclose(rpy_matrix(r, p, y), Rz, atol=1e-15)


def test_residual_wraps_angles_only():
    hand = numpy_hand("two_finger")
    ang = hand.angle_rows()
    y, y_hat = np.zeros(hand.m), np.zeros(hand.m)
    y[ang] = 3.0
    y_hat[ang] = -3.0
    y[~ang] = 7.0
    r = hand.residual(y, y_hat)
    np.testing.assert_allclose(r[ang], 6.0 - 2 * np.pi)
    np.testing.assert_allclose(r[~ang], 7.0)
    y[ang], y_hat[ang] = np.pi, 0.0
    assert np.all(hand.residual(y, y_hat)[ang] == np.pi)
    y[ang] = -np.pi
    np.testing.assert_allclose(hand.residual(y, y_hat)[ang], np.pi)


# ----------------------------------------------------------------------------------- closed form
def _two_finger_state(hand: NumpyHand, theta1, theta2=(0, 0, 0, 0)) -> np.ndarray:
    """q = (1, 0, 0, 0) (R = I), t = (10, -20), the file's rough lengths and palm."""
    spec = hand.spec
    r = [jt.link.length for f in spec.fingers for jt in f.joints if jt.link]
    J = len(r) + 2
    return np.concatenate([[10.0, -20.0], [1.0, 0, 0, 0], theta1, theta2, np.zeros(J), r,
                           [spec.palm.width, spec.palm.height, spec.palm.thickness]])


def test_closed_form_straight_finger():
    hand = numpy_hand("two_finger")
    x = _two_finger_state(hand, np.zeros(4))
    rw, rh = hand.spec.palm.width, hand.spec.palm.height
    r1 = [jt.link.length for jt in hand.spec.fingers[0].joints if jt.link]
    p = hand.points(x)
    base = np.array([-0.25 * rw, rh, 0.0])
    np.testing.assert_allclose(p[0], 0.0)
    np.testing.assert_allclose(p[1], base)
    np.testing.assert_allclose(p[4], base + [0, sum(r1), 0], atol=1e-12)
    # outline: left edge (-rw/2, 0, 0) -> (-rw/2, rh, 0) after the 2 x 4 finger points
    np.testing.assert_allclose(p[9:11], [[-0.5 * rw, 0, 0], [-0.5 * rw, rh, 0]])
    h = hand.h(x)
    np.testing.assert_allclose(h[8:10], base[:2] + sum(r1) * np.array([0, 1]) + [10, -20],
                               atol=1e-12)
    # first link of finger 1: straight up (α = π/2); ρ = -(x of the line) for an upward line
    K = hand.n_keypoints
    np.testing.assert_allclose(h[2 * K:2 * K + 2], [np.pi / 2, base[0] + 10], atol=1e-12)


def test_closed_form_planar_finger_eq7():
    """p(i, j) = b_i + R_z(θ_i0) Σ_{k≤j} r_ik (0, cos φ_ik, sin φ_ik), φ_ik = Σ_{m≤k} θ_im."""
    hand = numpy_hand("two_finger")
    th1 = np.array([-0.2, 0.4, 0.7, 0.3])
    th2 = np.array([0.15, 1.1, 0.2, 0.5])
    x = _two_finger_state(hand, th1, th2)
    p = hand.points(x)
    rw, rh = hand.spec.palm.width, hand.spec.palm.height
    for i, (th, sign) in enumerate(((th1, -1), (th2, 1))):
        r = np.array([jt.link.length for jt in hand.spec.fingers[i].joints if jt.link])
        phi = np.cumsum(th[1:])
        c, s = math.cos(th[0]), math.sin(th[0])
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        steps = r[:, None] * np.stack([np.zeros(3), np.cos(phi), np.sin(phi)], -1)  # (3, 3)
        want = np.array([sign * 0.25 * rw, rh, 0]) + np.cumsum(steps, 0) @ Rz.T
        np.testing.assert_allclose(p[2 + 4 * i:5 + 4 * i], want, atol=1e-12)


# -------------------------------------------------------------------------- Jacobian vs. numeric
@pytest.mark.parametrize("kind,scale", CAMERAS)
def test_jacobian_matches_central_differences(name, kind, scale):
    hand = numpy_hand(name, kind, scale)
    rng = np.random.default_rng(7)
    eps = 1e-6
    for _ in range(3):
        x = random_state(hand, rng)
        h0, H = hand.h_and_H(x)
        np.testing.assert_array_equal(h0, hand.h(x))
        E = np.eye(hand.n) * eps
        fd = np.stack([hand.residual(hand.h(x + e), hand.h(x - e)) for e in E], 1) / (2 * eps)
        np.testing.assert_allclose(H, fd, rtol=1e-6, atol=1e-6)
        # velocities never enter h
        J = len([jt for f in hand.spec.fingers for jt in f.joints])
        assert not H[:, 6 + J:6 + 2 * J].any()


# ------------------------------------------------------------------------------ torch agreement
# Everything at 1e-9, the thumb's rotated frame included: torchhand.model.kinematics restores the
# float64 origins and axes that pytorch_kinematics' URDF parser rounds to float32.
def _compare_with_torch(name, kind, scale, cache):
    hand = numpy_hand(name, kind, scale)
    key = (name, kind, scale)
    if key not in cache:
        cache[key] = torchhand.load_model(name, torchhand.Camera(kind, scale))
    model = cache[key]
    assert model.layout.names == hand.names
    assert model.observation.m == hand.m
    np.testing.assert_array_equal(model.observation.angle_rows.numpy(), hand.angle_rows())
    rng = np.random.default_rng(11)
    X = np.stack([random_state(hand, rng) for _ in range(4)])  # (B, n)
    xt = torch.tensor(X, dtype=torch.float64)
    with torch.no_grad():
        P_t = model.kinematics.points(xt).numpy()
        h_t = model.observation(xt).numpy()
        H_t = model.observation.jacobian(xt).numpy()
    for b, x in enumerate(X):
        p, (h, H) = hand.points(x), hand.h_and_H(x)
        dh = hand.residual(h_t[b], h)
        # values ~1e2 px, Jacobian entries up to ~1e2: 1e-9 absolute is ~1e-11 relative
        atol_H = 1e-9 * max(1.0, np.abs(H).max() / 100)
        np.testing.assert_allclose(p, P_t[b], rtol=0, atol=1e-9)
        np.testing.assert_allclose(dh, 0.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(H, H_t[b], rtol=0, atol=atol_H)


@pytest.fixture(scope="module")
def torch_models():
    return {}


@pytest.mark.parametrize("kind,scale", CAMERAS)
def test_agrees_with_torch(name, kind, scale, torch_models):
    _compare_with_torch(name, kind, scale, torch_models)
