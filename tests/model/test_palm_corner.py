"""The palm with its corners cut (``palm.corner``): an octagonal prism that every part of the
model draws and samples the same way, and the box left exactly as it was at ``corner`` 0."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.testing import assert_close

from tests._helpers.scenes import experiment_states
from torchhand.core.errors import ModelFileError
from torchhand.model import load_model
from torchhand.model.camera import Camera
from torchhand.model.outline import OutlineSamples
from torchhand.model.palm import PalmSolid
from torchhand.model.spec import builtin_model_path
from torchhand.render.primitives import project_primitives
from torchhand.render.soft import _palm_frames, _palm_sdf
from torchhand.synth.silhouettes import primitive_polygons

F64 = torch.float64


@pytest.fixture(scope="module")
def scene():
    m, x = experiment_states("r13_40", B=2, T=24, seed=5, every=6)  # x (2, 4, n)
    return m, x.reshape(-1, m.n).to(F64)


def _estimating(m, x):
    """The model with the cut as the state rc, and x with a different rc per state."""
    est = m.with_palm_corner(0.15, estimate=(0.0, 0.4))
    rc = torch.linspace(0.0, 0.35, len(x), dtype=F64)[:, None]
    return est, torch.cat([x, rc], -1)


def _support(points: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """max over points (M, V, 2) of u · p for directions u (D, 2): (M, D)."""
    return (points @ u.T).amax(1)


@pytest.mark.parametrize("corner", [0.0, 0.1, 0.2, 0.35, "estimated"])
def test_the_zonotope_is_the_prisms_image(scene, corner):
    """The G generators drawn (centre + Σ λ g, λ ∈ [-½, ½]) span the convex hull of the
    projected prism corners: equal support functions in 360 directions (float64)."""
    m0, x = scene
    if corner == "estimated":
        m, x = _estimating(m0, x)
        a, b = m.palm_solid.vertex_terms
        unit = a[None] + x[:, -1, None, None] * b[None]  # each state's own prism
    else:
        m = m0.with_palm_corner(corner)
        unit = m.palm_solid.vertices.to(F64)[None]
    centre, gen = m.palm_zonotope(x)
    assert gen.shape[1] == (3 if corner == 0 else 5)
    L = m.layout
    corners = unit * x[:, None, L.palm]  # (M, V, 3) palm frame
    img = m.camera.project(x[:, L.t], x[:, L.q], corners)  # (M, V, 2)
    ang = torch.linspace(0, 2 * np.pi, 361, dtype=F64)[:-1]
    u = torch.stack([ang.cos(), ang.sin()], -1)
    zono = centre @ u.T + 0.5 * (gen @ u.T).abs().sum(1)
    assert_close(zono, _support(img, u), rtol=0, atol=1e-9)


def test_the_octagon_cuts_each_corner_by_the_fraction_of_width_and_height():
    s = PalmSolid(0.2)
    o = s.vertices[:8, :2].numpy()  # the face z = -½, in order around
    assert o.shape == (8, 2)
    e = np.roll(o, -1, 0) - o  # the edges in order around
    # the four axis-aligned sides keep 1 - 2k of the width and of the height; the cuts are k
    assert np.allclose(e[[0, 4]], [[0.6, 0], [-0.6, 0]])
    assert np.allclose(e[[2, 6]], [[0, 0.6], [0, -0.6]])
    assert np.allclose(np.abs(e[[1, 3, 5, 7]]), 0.2)
    area = 0.5 * abs(np.sum(o[:, 0] * np.roll(o[:, 1], -1) - np.roll(o[:, 0], -1) * o[:, 1]))
    assert area == pytest.approx(1 - 2 * 0.2 ** 2)  # four right triangles of legs k
    assert s.vertices.shape == (16, 3) and s.edges.shape == (24, 2, 3)
    # every edge joins two corners one step apart around the octagon or through the thickness
    d = (s.edges[:, 1] - s.edges[:, 0]).norm(dim=-1)
    assert (d > 0).all()
    assert PalmSolid(0.0).vertices.shape == (8, 3) and PalmSolid(0.0).edges.shape == (12, 2, 3)


def test_corner_zero_is_the_box_bit_for_bit(scene):
    m, x = scene
    z = m.with_palm_corner(0.0)
    a, b = project_primitives(m, x), project_primitives(z, x)
    for name in ("a", "b", "radius", "centre", "gen"):
        assert torch.equal(getattr(a, name), getattr(b, name))
    pa, Ja, va = OutlineSamples(m).points_and_jacobian(x)
    pb, Jb, vb = OutlineSamples(z).points_and_jacobian(x)
    assert torch.equal(pa, pb) and torch.equal(Ja, Jb) and torch.equal(va, vb)
    sa, ca, _ = primitive_polygons(m, x)
    sb, cb, _ = primitive_polygons(z, x)
    assert np.array_equal(sa, sb) and np.array_equal(ca, cb)


@pytest.mark.parametrize("estimated", [False, True])
def test_the_opencv_hand_fills_the_prisms_corners(scene, estimated):
    m, x = scene
    cut, x = _estimating(m, x) if estimated else (m.with_palm_corner(0.2), x)
    _, corners, _ = primitive_polygons(cut, x)
    assert corners.shape == (len(x), 16, 2)
    centre, gen = cut.palm_zonotope(x)
    ang = torch.linspace(0, 2 * np.pi, 91, dtype=F64)[:-1]
    u = torch.stack([ang.cos(), ang.sin()], -1)
    want = centre @ u.T + 0.5 * (gen @ u.T).abs().sum(1)
    assert_close(_support(torch.from_numpy(corners), u), want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("estimated", [False, True])
@pytest.mark.parametrize("camera", ["weak", "perspective"])
def test_outline_samples_jacobian_matches_finite_differences(scene, camera, estimated):
    m, x = scene
    m, x = _estimating(m, x) if estimated else (m.with_palm_corner(0.2), x)
    x = x[2:]  # rc > 0 in every state where it is estimated
    if camera == "perspective":
        m = m.with_camera(Camera("perspective", focal_px=250.0, principal_point=(159.5, 119.5)))
    out = OutlineSamples(m)
    assert out.K == OutlineSamples(load_model("two_finger")).K + 12 * 3  # 24 edges, not 12
    p, J, _ = out.points_and_jacobian(x[:3])
    if estimated:  # the cut moves the samples on the cut edges
        assert (J[..., -1].abs().amax((0, 2)) > 1).sum() >= 8 * 3
    eps = 1e-6
    for b in range(3):
        E = torch.eye(m.n, dtype=F64) * eps
        hi = out.points_and_jacobian(x[b:b + 1] + E)[0]  # (n, K, 2)
        lo = out.points_and_jacobian(x[b:b + 1] - E)[0]
        assert_close(J[b], ((hi - lo) / (2 * eps)).permute(1, 2, 0), rtol=1e-5, atol=1e-5)


def test_the_palm_samples_counted_lie_on_the_drawn_outline(scene):
    """A palm sample is used only where it is on the projected prism's outline: the drawn
    palm's signed distance is ~0 there, and < 0 (inside) at every palm sample left out."""
    m, x = scene
    m = m.with_palm_corner(0.2)
    out = OutlineSamples(m)
    p, _, vis = out.points_and_jacobian(x)
    Q = len(out.box_coef)
    centre, gen = m.palm_zonotope(x)
    F, half = _palm_frames(centre, gen)
    pts = p[:, -Q:]  # (M, Q, 2)
    hom = torch.cat([torch.ones_like(pts[..., :1]), pts], -1)  # (M, Q, 3)
    v = (F[:, None] @ hom[..., None])[..., 0].movedim(-1, 0)  # (G, M, Q)
    sdf = _palm_sdf(v, half)  # (M, Q)
    assert (sdf <= 1e-9).all()  # on or in the prism's image
    on = vis[:, -Q:]
    assert on.any() and (~on).any()
    # used samples: on the outline (or hidden by a finger, which only removes some)
    assert (sdf[on].abs() < 0.5).all()


def test_the_model_file_takes_a_corner_and_refuses_a_bad_one(scene, tmp_path):
    text = builtin_model_path("two_finger").read_text()
    line = "  thickness: 20    # rd\n"
    assert line in text

    def with_corner(v: str):
        f = tmp_path / f"corner_{v}.yaml"
        f.write_text(text.replace(line, f"{line}  corner: {v}\n"))
        return f

    m = load_model(with_corner("0.2"))
    assert m.palm_solid.corner == 0.2 and m.palm_zonotope(scene[1])[1].shape[1] == 5
    for bad in ("0.5", "-0.1", "wide"):
        with pytest.raises(ModelFileError, match="palm.corner"):
            load_model(with_corner(bad))
    with pytest.raises(ValueError, match="corner"):
        load_model("two_finger").with_palm_corner(0.5)
    with pytest.raises(ValueError, match="corner"):
        PalmSolid(-0.01)



def test_the_estimated_cut_is_a_constrained_shape_state(scene):
    m, x = scene
    est, xe = _estimating(m, x)
    L = est.layout
    assert est.n == m.n + 1 and L.names[-1] == "rc" and L.corner == slice(m.n, m.n + 1)
    assert L.shape == slice(m.layout.r.start, m.n + 1) and L.palm == m.layout.palm
    assert est.rough_shape()[-1] == 0.15
    assert torch.equal(est.full_shape(m.rough_shape())[-1:], torch.zeros(1, dtype=F64))
    A, upper, lower = est.constraints.tensors(xe)
    row = A[:, -1] != 0  # the one row on rc: 0 <= rc <= 0.4
    assert row.sum() == 1 and (A[row, :-1] == 0).all()
    assert float(upper[row] / A[row, -1]) == pytest.approx(0.4)
    assert float(lower[row] / A[row, -1]) == pytest.approx(0.0)
    # the state rc draws what the fixed cut draws
    for k in (0.0, 0.25):
        xk = xe.clone()
        xk[:, -1] = k
        a, b = est.palm_zonotope(xk), m.with_palm_corner(k).palm_zonotope(x)
        assert_close(a[0], b[0], rtol=0, atol=1e-12)
        if k:
            assert_close(a[1], b[1], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="corner"):
        m.with_palm_corner(0.3, estimate=(0.0, 0.2))  # its start outside its range


@pytest.mark.parametrize("bad", [(0.1, 0.2, 0.4), (0.1, 0.0, 0.5), (0.1, 0.0), "0.1",
                                 (True, 0, 0.4)])
def test_the_pipeline_refuses_a_bad_palm_corner(bad):
    from torchhand.track import PipelineConfig

    with pytest.raises(ValueError, match="PipelineConfig.palm_corner"):
        PipelineConfig(palm_corner=bad)


def test_keypoints_and_lines_do_not_see_the_cut(scene):
    """The observation h(x) (keypoints and palm lines) of the model with rc is the box model's,
    its Jacobian's rc column zero; the NumPy reference names rc last too."""
    from torchhand.reference.numpy_hand import NumpyHand

    m, x = scene
    est, xe = _estimating(m, x)
    assert_close(est.observation(xe), m.observation(x), rtol=0, atol=0)
    J = est.observation.jacobian(xe)
    assert_close(J[..., :-1], m.observation.jacobian(x), rtol=0, atol=0)
    assert (J[..., -1] == 0).all()
    assert NumpyHand(est.spec).names == est.layout.names
