"""How far a fingertip reaches past its last joint: the outline's derivative with respect to it
(``dp_do``) and the outline update's rows of it (``Ho``); the tracker's reported covariance
following it (``tip_overhang_std``) is checked with the other repeating errors'
(tests/coarse/test_coarse_pipeline.py). The reference for the derivative is the support function
of the tip cap drawn as a half spheroid stretched along its bone, in float64."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.features.distance import SignedDistance
from torchhand.model import load_model
from torchhand.model.outline import OutlineSamples
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.tracker import ConstrainedEKF, TrackerConfig, initial_belief
from torchhand.tracker.outline_update import outline_update

F64 = torch.float64


def _poses(model, B: int, seed: int) -> torch.Tensor:
    """(B, n) float64 poses, fingers curled limit to limit (bones often foreshortened)."""
    m = dataclasses.replace(experiment_motion(SilhouetteExperiment()), flexion_fraction=1.0)
    x = synthesize_motion(model, model.rough_shape().expand(B, -1), 12,
                          torch.Generator().manual_seed(seed), m)
    return x[:, 3::4].reshape(-1, x.shape[-1]).to(F64)


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_the_tip_caps_overhang_derivative_is_a_stretched_spheroids(name):
    """Along each cap sample's outward direction e, ``dp_do`` moves it as the support function
    ``h(e) = w·c + sqrt(a² (w·û)² + r² (|w|² - (w·û)²))`` (``w = Mᵀ e``, ``M`` the camera's
    linear map) of a spheroid about the cap's centre c with semi-axis ``a = (1 + o) r`` along
    the bone û grows with o: central differences at o = 0, where it is the capsule's own
    sample. Side and palm samples do not move; the other outputs are as without it."""
    model = load_model(name)
    outline = OutlineSamples(model)
    x = _poses(model, 3, seed=4)
    B = x.shape[0]
    fs = torch.linspace(0.8, 1.3, B, dtype=F64)
    p, J, vis, df, do = outline.points_and_jacobian(x, fs, thickness=True, overhang=True)
    p0, J0, vis0, df0 = outline.points_and_jacobian(x, fs, thickness=True)
    assert torch.equal(p, p0) and torch.equal(J, J0) and torch.equal(vis, vis0)
    assert torch.equal(df, df0)
    ns, nc = len(outline.side_capsule), len(outline.cap_capsule)
    assert torch.equal(do[:, :ns], torch.zeros_like(do[:, :ns]))
    assert torch.equal(do[:, ns + nc:], torch.zeros_like(do[:, ns + nc:]))

    L = model.layout
    pk = model.kinematics.points_and_jacobian(x)[0]  # (B, P, 3)
    M = model.camera.image_matrix(x[:, L.q])  # (B, 2, 3)
    t = x[:, L.t]
    cap = outline.cap_capsule
    st, en = outline.start[cap], outline.end[cap]
    c3, u3 = pk[:, en], pk[:, en] - pk[:, st]  # (B, Kc, 3)
    u3 = u3 / u3.norm(dim=-1, keepdim=True)
    r = outline.half_thick[cap].to(F64) * fs[:, None]  # (B, Kc) model units
    a2, b2 = M[:, None] @ c3[..., None], M[:, None] @ pk[:, st][..., None]
    dh = (a2 - b2)[..., 0]
    dh = dh / dh.norm(dim=-1, keepdim=True)
    nh = torch.stack([-dh[..., 1], dh[..., 0]], -1)
    phi = outline.cap_angle.to(F64)
    e = phi.cos()[:, None] * dh + phi.sin()[:, None] * nh  # (B, Kc, 2) outward directions
    w = (M.mT[:, None] @ e[..., None])[..., 0]  # (B, Kc, 3)
    wu = (w * u3).sum(-1)

    def support(o: float) -> torch.Tensor:  # (B, Kc) the spheroid's outline along e, px
        return (w * c3).sum(-1) + (((1 + o) * r * wu).square()
                                   + r.square() * (w.square().sum(-1) - wu.square())).sqrt()

    # at o = 0 the spheroid is the capsule's sphere: its support is the sample itself
    torch.testing.assert_close(support(0.0) + (e * t[:, None]).sum(-1),
                               (e * p[:, ns:ns + nc]).sum(-1), rtol=1e-12, atol=1e-9)
    eps = 1e-6
    want = (support(eps) - support(-eps)) / (2 * eps)
    got = (e * do[:, ns:ns + nc]).sum(-1)
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    assert want.amax() > 2.0 and (want < 0.5 * want.amax()).any()  # in plane and foreshortened


def test_the_outline_updates_overhang_rows_are_its_distances():
    """``OutlineUpdate.Ho``: each sample's distance derivative with respect to the tips'
    overhang, ``∇d · ∂p/∂o``, at the last linearisation point (the prior mean, for one
    unchecked iteration), for every belief of every mask; nonzero on the tips alone."""
    base = load_model("two_finger")
    x = synthesize_motion(base, base.rough_shape().expand(2, -1), 4,
                          torch.Generator().manual_seed(5), Motion(scale=0.8))
    masks = torch.from_numpy(render_masks(base, x, 240, 320, seed=3))
    L = base.layout
    xt = x[:, 2].to(F64)
    mean, cov = initial_belief(base, xt[:, L.pose], xt[:, L.shape], TrackerConfig())
    sd = SignedDistance(masks[:, 2], F64, margin=18)
    outline = OutlineSamples(base)
    up = outline_update(outline, sd, mean[:, None], cov[:, None], std=1.5, saturation=15.0,
                        iterations=1, backtracks=0, retract=ConstrainedEKF(base).retract)
    p, _, _, _, do = outline.points_and_jacobian(mean, thickness=True, overhang=True)
    _, grad, _ = sd.sample(p)
    torch.testing.assert_close(up.Ho, (grad * do).sum(-1), rtol=1e-12, atol=1e-12)
    ns, nc = len(outline.side_capsule), len(outline.cap_capsule)
    assert up.Ho[:, ns:ns + nc].abs().amax() > 1.0
    assert up.Ho[:, :ns].abs().amax() == 0 and up.Ho[:, ns + nc:].abs().amax() == 0
