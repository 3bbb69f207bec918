"""Forward kinematics and the observation model h(x): closed forms, batching, dtypes, Jacobian,
gradients to the shape, camera symmetries, visibility and the wrapped residual.

(The torch model against the NumPy reference at 1e-9 lives in tests/test_reference_numpy.py.)
"""

from __future__ import annotations

import math

import pytest
import torch
from torch.testing import assert_close

import torchhand

F64 = torch.float64
CAMERAS = {"weak_perspective": torchhand.Camera("weak_perspective"),
           "orthographic": torchhand.Camera("orthographic", 1.5),
           "perspective": torchhand.Camera("perspective", focal_px=400.0,
                                           principal_point=(120.0, 90.0))}


_MODELS: dict = {}


def model(name: str, camera: str = "weak_perspective"):
    key = (name, camera)
    if key not in _MODELS:
        _MODELS[key] = torchhand.load_model(name, CAMERAS[camera])
    return _MODELS[key]


def random_states(m, B: int, seed: int, min_line: float = 6.0) -> torch.Tensor:
    """(B, n) float64 states: angles inside their limits, random rotation with |q|² ≈ 1,
    lengths 30-60 px, palm ~60 px; redrawn until every projected line is >= min_line px."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = m.joint_limits()
    J, S = len(m.joint_names), len(m.link_names)
    out = []
    while len(out) < B:
        u = lambda *s: torch.rand(*s, generator=g, dtype=F64)  # noqa: E731
        q = torch.randn(4, generator=g, dtype=F64)
        q = q / q.norm() * (0.9 + 0.2 * u(1))
        x = torch.cat([80 + 40 * u(2), q, lo + (hi - lo) * u(J), 0.05 * torch.randn(J, generator=g,
                       dtype=F64), 30 + 30 * u(S), 55 + 15 * u(1), 55 + 20 * u(1), 15 + 10 * u(1)])
        if m.observation.segment_lengths(x[None]).min() >= min_line:
            out.append(x)
    return torch.stack(out)


def zero_state(m, B: int = 1) -> torch.Tensor:
    """Identity rotation, all angles zero, the model's rough shape, wrist at (100, 50)."""
    L = m.layout
    x = torch.zeros(B, m.n, dtype=F64)
    x[:, L.t] = torch.tensor([100.0, 50.0], dtype=F64)
    x[:, L.q] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64)
    x[:, L.shape] = m.rough_shape()
    return x


# ------------------------------------------------------------------------------- closed forms
def test_fk_straight_fingers():
    m = model("two_finger")
    L = m.layout
    x = zero_state(m)
    x[0, L.r] = torch.tensor([60.0, 40.0, 30.0, 58.0, 38.0, 29.0], dtype=F64)
    rw, rh = 66.0, 70.0
    x[0, L.index("rw")], x[0, L.index("rh")] = rw, rh
    p = m.kinematics.points(x)[0]  # (P, 3)
    kp = list(m.keypoint_names)
    assert kp == ["wrist", "1_base", "1_r11", "1_r12", "1_r13", "2_base", "2_r21", "2_r22",
                  "2_r23"]
    assert_close(p[0], torch.zeros(3, dtype=F64), rtol=0, atol=1e-12)
    for f, bx, r in (("1", -0.25 * rw, (60.0, 40.0, 30.0)), ("2", 0.25 * rw, (58.0, 38.0, 29.0))):
        base = torch.tensor([bx, rh, 0.0], dtype=F64)
        assert_close(p[kp.index(f"{f}_base")], base, rtol=0, atol=1e-12)
        acc = 0.0
        for j, rj in enumerate(r, 1):
            acc += rj
            assert_close(p[kp.index(f"{f}_r{f}{j}")], base + torch.tensor([0.0, acc, 0.0], dtype=F64),
                         rtol=0, atol=1e-12)
    # palm outline corners follow the file's expressions
    corners = p[m.kinematics.n_keypoints:]
    expect = torch.tensor([[-0.5 * rw, 0, 0], [-0.5 * rw, rh, 0], [0.5 * rw, 0, 0], [0.5 * rw, rh, 0]],
                          dtype=F64)
    assert_close(corners, expect, rtol=0, atol=1e-12)
    # identity rotation, scale 1: the image is the palm-frame (x, y) plus t
    u = m.observation.image_points(x)[0]
    assert_close(u, p[:, :2] + x[0, L.t], rtol=0, atol=1e-12)
    assert_close(m.observation(x)[0, : 2 * len(kp)], (p[: len(kp), :2] + x[0, L.t]).reshape(-1),
                 rtol=0, atol=1e-12)


@pytest.mark.parametrize("angles_deg", [(30.0, 45.0, 20.0), (90.0, 0.0, 60.0), (5.0, 80.0, 85.0)])
def test_fk_planar_finger_eq7(angles_deg):
    """p_k = b + Σ_{i<=k} r_i (0, cos φ_i, sin φ_i), φ_i = a_1 + ... + a_i (abduction 0)."""
    m = model("two_finger")
    L = m.layout
    x = zero_state(m)
    a = torch.tensor(angles_deg, dtype=F64) * (math.pi / 180)
    for j in range(3):
        x[0, L.index(f"theta2{j + 1}")] = a[j]
    r = x[0, [L.index("r21"), L.index("r22"), L.index("r23")]]
    rw, rh = x[0, L.index("rw")], x[0, L.index("rh")]
    p = m.kinematics.points(x)[0]
    kp = list(m.keypoint_names)
    b = torch.stack([0.25 * rw, rh, torch.zeros((), dtype=F64)])
    phi = torch.cumsum(a, 0)
    seg = r[:, None] * torch.stack([torch.zeros(3, dtype=F64), phi.cos(), phi.sin()], -1)
    expect = b + torch.cumsum(seg, 0)
    got = p[[kp.index("2_r21"), kp.index("2_r22"), kp.index("2_r23")]]
    assert_close(got, expect, rtol=0, atol=1e-10)
    # finger 1 untouched: still straight
    assert_close(p[kp.index("1_r13")] - p[kp.index("1_base")],
                 torch.tensor([0.0, x[0, L.r][:3].sum().item(), 0.0], dtype=F64), rtol=0, atol=1e-10)


def test_fk_abduction_turns_about_palm_normal():
    m = model("two_finger")
    L = m.layout
    x = zero_state(m)
    g = math.radians(-15.0)
    x[0, L.index("theta10")] = g
    p = m.kinematics.points(x)[0]
    kp = list(m.keypoint_names)
    d = p[kp.index("1_r11")] - p[kp.index("1_base")]
    r11 = x[0, L.index("r11")].item()
    assert_close(d, torch.tensor([-math.sin(g), math.cos(g), 0.0], dtype=F64) * r11, rtol=0, atol=1e-10)


# ------------------------------------------------------------------------ batching and dtypes
@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_batched_equals_one_at_a_time(name, camera):
    m = model(name, camera)
    x = random_states(m, 5, seed=11)
    p = m.kinematics.points(x)
    h = m.observation(x)
    hv, H, ell = m.observation.value_and_jacobian(x)
    for b in range(5):
        xb = x[b:b + 1]
        assert_close(p[b:b + 1], m.kinematics.points(xb), rtol=1e-12, atol=1e-12)
        assert_close(h[b:b + 1], m.observation(xb), rtol=1e-12, atol=1e-12)
        hb, Hb, eb = m.observation.value_and_jacobian(xb)
        assert_close(hv[b:b + 1], hb, rtol=1e-12, atol=1e-12)
        assert_close(H[b:b + 1], Hb, rtol=1e-12, atol=1e-12)
        assert_close(ell[b:b + 1], eb, rtol=1e-12, atol=1e-12)
    assert_close(hv, h, rtol=1e-12, atol=1e-10)
    assert H.shape == (5, m.observation.m, m.n)


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_float32_agrees_with_float64(name, camera):
    m = model(name, camera)
    x = random_states(m, 4, seed=5)
    x32 = x.float()
    p32, p64 = m.kinematics.points(x32), m.kinematics.points(x)
    assert p32.dtype == torch.float32
    assert_close(p32.double(), p64, rtol=1e-5, atol=1e-3)
    h32, H32, _ = m.observation.value_and_jacobian(x32)
    h64, H64, _ = m.observation.value_and_jacobian(x)
    assert h32.dtype == H32.dtype == torch.float32
    obs = m.observation
    r = obs.residual(h32.double(), h64)  # α rows compared modulo 2π
    assert_close(r, torch.zeros_like(r), rtol=0, atol=1e-3)
    assert_close(obs(x32).double(), h32.double(), rtol=0, atol=1e-3)
    assert_close(H32.double(), H64, rtol=2e-4, atol=5e-4)


# ------------------------------------------------------------------------------------ jacobian
@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_analytic_jacobian_matches_autograd_and_finite_differences(name, camera):
    m = model(name, camera)
    x = random_states(m, 2, seed=3, min_line=10.0)
    H = m.observation.jacobian(x)
    for b in range(2):
        xb = x[b:b + 1]
        # torch.func's jacrev cannot trace pytorch-kinematics' autograd.Function; use autograd
        Ja = torch.autograd.functional.jacobian(lambda v: m.observation(v)[0], xb)[:, 0]  # (m, n)
        assert_close(H[b], Ja, rtol=1e-9, atol=1e-9)
        eps = 1e-6
        E = torch.eye(m.n, dtype=F64) * eps
        hp = m.observation(xb + E)  # (n, m) one perturbed state per row
        hm = m.observation(xb - E)
        fd = (m.observation.residual(hp, hm) / (2 * eps)).T  # (m, n)
        assert_close(H[b], fd, rtol=1e-5, atol=1e-5)


# ----------------------------------------------------------------------- gradients to the shape
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_gradients_reach_link_lengths_and_palm(camera):
    for name in ("two_finger", "five_finger"):
        m = model(name, camera)
        L = m.layout
        x = random_states(m, 3, seed=21).requires_grad_(True)
        m.observation(x).sum().backward()
        g = x.grad
        assert torch.isfinite(g).all()
        for nm in m.link_names + ("rw", "rh"):
            assert (g[:, L.index(nm)] != 0).all(), (name, nm)
        grd = g[:, L.index("rd")]
        if name == "two_finger":
            # every two_finger point lies in the palm plane z = 0: rd does not enter h at all
            assert (grd == 0).all()
        else:
            assert (grd != 0).all()  # five_finger's thumb base sits at 0.25 rd
        # the angles and t, q get gradients too (t: exactly the number of x- and y-rows' sums)
        assert (g[:, L.theta] != 0).all()


def test_gradient_of_observation_equals_jacobian_transpose():
    m = model("five_finger")
    x = random_states(m, 2, seed=8).requires_grad_(True)
    w = torch.randn(2, m.observation.m, generator=torch.Generator().manual_seed(0), dtype=F64)
    (m.observation(x) * w).sum().backward()
    H = m.observation.jacobian(x.detach())
    assert_close(x.grad, (w.unsqueeze(1) @ H).squeeze(1), rtol=1e-9, atol=1e-9)


def test_gradcheck_points_wrt_angles_and_lengths():
    m = model("two_finger")
    L = m.layout
    x0 = random_states(m, 2, seed=2)

    def f(theta, r, palm):
        x = torch.cat([x0[:, : L.theta.start], theta, x0[:, L.dtheta], r, palm], -1)
        return m.kinematics.points(x)

    args = tuple(x0[:, s].clone().requires_grad_(True) for s in (L.theta, L.r, L.palm))
    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6, rtol=1e-5)


# ----------------------------------------------------------------------------- camera symmetry
@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
@pytest.mark.parametrize("k", [0.5, 2.0, 3.7])
def test_weak_perspective_scale_shape_symmetry(name, k):
    m = model(name)
    L = m.layout
    x = random_states(m, 3, seed=4)
    y = x.clone()
    y[:, L.q] *= math.sqrt(k)
    y[:, L.shape] /= k
    assert_close(m.observation(y), m.observation(x), rtol=1e-10, atol=1e-9)
    # and it really is a symmetry of the scale, not a no-op: scaling q alone changes h
    z = x.clone()
    z[:, L.q] *= math.sqrt(k)
    assert (m.observation(z) - m.observation(x)).abs().max() > 1.0


@pytest.mark.parametrize("c", [0.3, 1.0, 2.5])
def test_orthographic_ignores_quaternion_norm(c):
    m = model("five_finger", "orthographic")
    L = m.layout
    x = random_states(m, 3, seed=6)
    y = x.clone()
    y[:, L.q] *= c
    assert_close(m.observation(y), m.observation(x), rtol=1e-10, atol=1e-9)
    # its scale is the camera's: straight fingers at identity rotation appear 1.5 times as long
    x0 = zero_state(m)
    u = m.observation.image_points(x0)[0]
    p = m.kinematics.points(x0)[0]
    assert_close(u, 1.5 * p[:, :2] + x0[0, L.t], rtol=0, atol=1e-10)


# -------------------------------------------------------------------------------- visibility
def test_rows_maps_components_to_rows():
    m = model("two_finger")
    obs = m.observation
    C = obs.n_components
    assert C == 17 and obs.m == 2 * C
    vis = torch.rand(3, C, generator=torch.Generator().manual_seed(1)) > 0.5
    rows = obs.rows(vis)
    assert rows.shape == (3, obs.m) and rows.dtype == torch.bool
    assert torch.equal(rows[:, 0::2], vis) and torch.equal(rows[:, 1::2], vis)
    c = obs.component("axis:r12")
    one = torch.ones(1, C, dtype=torch.bool)
    one[0, c] = False
    assert torch.nonzero(~obs.rows(one)[0]).flatten().tolist() == [2 * c, 2 * c + 1]
    with pytest.raises(KeyError, match="axis:r99"):
        obs.component("axis:r99")


def test_usable_hides_segments_along_the_view_direction():
    m = model("two_finger")
    L, obs = m.layout, m.observation
    x = zero_state(m, 3)  # identity rotation: the view direction is the palm-frame z axis
    # element 0: r11 and r12 point straight at the camera; r13 turns back into the image plane
    x[0, L.index("theta11")] = math.radians(90)
    x[0, L.index("theta13")] = math.radians(60)
    # elements 1, 2: r21 foreshortened to just above / below min_line_px (= 4 px)
    r21 = x[0, L.index("r21")].item()
    x[1, L.index("theta21")] = math.acos(4.2 / r21)
    x[2, L.index("theta21")] = math.acos(3.8 / r21)
    x[1:, L.index("theta22")] = -x[1:, L.index("theta21")]  # r22, r23 back along +y, in view
    ell = obs.segment_lengths(x)
    use = obs.usable(x)
    assert use.shape == (3, obs.n_components) and use.dtype == torch.bool
    hidden = [{obs.names[c] for c in torch.nonzero(~use[b]).flatten().tolist()} for b in range(3)]
    assert hidden == [{"axis:r11", "axis:r12"}, set(), {"axis:r21"}]
    assert_close(ell[1, obs.component("axis:r21") - obs.n_points],
                 torch.tensor(4.2, dtype=F64), rtol=0, atol=1e-9)
    # points are always usable; a hidden line's rows drop out through rows()
    assert use[:, : obs.n_points].all()
    assert (~obs.rows(use)).sum().item() == 2 * 3


def test_min_line_px_is_the_threshold():
    spec = model("two_finger").spec
    L = model("two_finger").layout
    x = zero_state(model("two_finger"))
    x[0, L.index("theta21")] = math.acos(8.0 / x[0, L.index("r21")].item())  # r21 ~8 px long
    c = model("two_finger").observation.component("axis:r21")
    strict = torchhand.HandModel(spec, min_line_px=10.0).observation
    loose = torchhand.HandModel(spec, min_line_px=4.0).observation
    assert not strict.usable(x)[0, c] and loose.usable(x)[0, c]


# -------------------------------------------------------------------------------- residual
def test_residual_wraps_angle_rows_only():
    m = model("two_finger")
    obs = m.observation
    ang = obs.angle_rows
    assert ang.sum().item() == obs.n_lines == 8
    assert not ang[: 2 * obs.n_points].any()
    assert ang[2 * obs.n_points::2].all() and not ang[2 * obs.n_points + 1::2].any()
    y_hat = 100 * torch.randn(2, obs.m, generator=torch.Generator().manual_seed(3), dtype=F64)
    d = torch.full((2, obs.m), 7.0, dtype=F64)  # > π everywhere
    d[1] = -2 * math.pi + 0.25
    r = obs.residual(y_hat + d, y_hat)
    expect = d.clone()
    expect[0, ang] = 7.0 - 2 * math.pi
    expect[1, ang] = 0.25
    assert_close(r, expect, rtol=0, atol=1e-9)
    # an α near ±π: the short way round
    y = torch.zeros(1, obs.m, dtype=F64)
    yh = torch.zeros(1, obs.m, dtype=F64)
    y[0, ang], yh[0, ang] = math.pi - 0.1, -math.pi + 0.1
    assert_close(obs.residual(y, yh)[0, ang], torch.full((8,), -0.2, dtype=F64), rtol=0, atol=1e-12)



def test_residual_wrap_is_atan2_and_does_not_depend_on_its_batch():
    """The wrap equals ``atan2(sin, cos)`` (float64), lands in (-π, π], and an element's value
    is the same whatever tensor it is wrapped in: float32 sin/cos/atan2 round differently in
    the vectorised body and the scalar tail of a kernel, so a sequence's residual would move
    with its batch's size."""
    m = model("two_finger")
    obs = m.observation
    g = torch.Generator().manual_seed(4)
    d = 4 * math.pi * (2 * torch.rand(40, obs.m, generator=g, dtype=F64) - 1)
    r = obs.residual(d, torch.zeros_like(d))
    ang = obs.angle_rows
    ref = torch.atan2(torch.sin(d[:, ang]), torch.cos(d[:, ang]))
    assert_close(r[:, ang], ref, rtol=0, atol=1e-13)
    assert (r[:, ang] > -math.pi).all() and (r[:, ang] <= math.pi).all()
    edge = torch.tensor([[-math.pi, math.pi, 3 * math.pi]], dtype=F64)
    from torchhand.model.observation import _wrap
    assert_close(_wrap(edge), torch.full((1, 3), math.pi, dtype=F64), rtol=0, atol=1e-12)
    d32 = d.float()
    whole = obs.residual(d32, torch.zeros_like(d32))
    for rows in (slice(0, 1), slice(3, 4), slice(5, 8), slice(39, 40)):
        assert torch.equal(obs.residual(d32[rows], torch.zeros_like(d32[rows])), whole[rows])


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_anchored_positions_equal_pytorch_kinematics(name):
    """``Kinematics.points`` composes only the revolute frames; it equals pk's general FK of
    every frame (4×4 products, its analytic backward) in value and gradient, for angles
    anywhere (not only inside the limits) and any lengths."""
    m = model(name)
    kin = m.kinematics
    g = torch.Generator().manual_seed(11)
    x = 3 * torch.randn(40, m.n, generator=g, dtype=F64)
    x[:, m.layout.shape] = m.rough_shape() * (0.5 + torch.rand(40, m.layout.shape.stop
                                                               - m.layout.shape.start,
                                                               generator=g, dtype=F64))
    chain, frames, M = kin._tables(x)[:3]
    xr = x.clone().requires_grad_()
    ref = chain.forward_kinematics_tensor(xr @ M.T)[frames, :, :3, 3].transpose(0, 1)
    xa = x.clone().requires_grad_()
    got = kin.points(xa)
    assert got.shape == (40, kin.n_points, 3)
    assert_close(got, ref, rtol=0, atol=1e-11)
    w = torch.randn(ref.shape, generator=g, dtype=F64)
    (ref * w).sum().backward()
    (got * w).sum().backward()
    assert_close(xa.grad, xr.grad, rtol=1e-10, atol=1e-10)
