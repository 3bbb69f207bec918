"""The outline update: the unchecked one against an information-form Gauss–Newton written
here, and the checked one's step control against the robust cost J computed here in numpy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchhand.features.distance import SignedDistance
from torchhand.model import load_model
from torchhand.model.outline import OutlineSamples
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.synth.rotation import axis_angle_to_quat, quat_mul
from torchhand.tracker import ConstrainedEKF, TrackerConfig, initial_belief
from torchhand.tracker.outline_update import outline_update

F64 = torch.float64
STD, SAT = 1.5, 15.0


@pytest.fixture(scope="module")
def scene():
    """Three sequences' second frame: the outline, its masks' signed distance, and the beliefs
    at the true pose with the rough shape's covariance."""
    model = load_model("two_finger")
    L = model.layout
    x = synthesize_motion(model, model.rough_shape().expand(3, -1), 3,
                          torch.Generator().manual_seed(3),
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = render_masks(model, x, 240, 320, seed=0, ragged=False)
    xt = x[:, 1].to(F64)
    mean, cov = initial_belief(model, xt[:, L.pose], xt[:, L.shape], TrackerConfig())
    sd = SignedDistance(torch.from_numpy(masks[:, 1]), F64, margin=18)
    return model, OutlineSamples(model), sd, mean, cov, ConstrainedEKF(model).retract, \
        torch.from_numpy(masks[:, 1])


def _perturbed(model, mean, seed, scale):
    """``mean`` (B, n) moved off the silhouette: shifted, joints bent, palm grown."""
    L = model.layout
    g = torch.Generator().manual_seed(seed)
    m = mean.clone()
    m[:, L.t] += torch.randn(len(m), 2, generator=g, dtype=F64) * 3 * scale
    th = range(model.n)[L.theta]
    m[:, L.theta] += torch.randn(len(m), len(th), generator=g, dtype=F64) * 0.05 * scale
    m[:, L.palm] *= 1 + 0.05 * (scale - 1)
    return m


def _J(outline, sd, x, m, P, also_visible=None):
    """J (B,) at states ``x`` (B, n), in numpy: the prior's Mahalanobis² plus the Cauchy cost of
    each sample visible at ``x`` (or at the states ``also_visible``), saturated off the image
    and beyond SAT; and the visibility (B, K)."""
    p, _, vis = outline.points_and_jacobian(x)
    d, _, inside = sd.sample(p)
    d, vis, inside = d.numpy(), vis.numpy(), inside.numpy()
    if also_visible is not None:
        vis = vis | also_visible
    c = 3 * STD
    dd = np.where(inside, np.minimum(np.abs(d), SAT), SAT)
    data = np.where(vis, (c / STD) ** 2 * np.log(1 + (dd / c) ** 2), 0.0).sum(-1)
    e = (x - m).numpy()
    prior = np.einsum("bi,bi->b", e, np.linalg.solve(P.numpy(), e[..., None])[..., 0])
    return data + prior, vis


def _gauss_newton(outline, sd, m, P, x, retract, iterations):
    """The iterated EKF as Gauss–Newton in information form, one belief at a time:
    ``x ← x̄ + (P̄⁻¹ + HᵀWH)⁻¹ HᵀW (0 - d(x) - H (x̄ - x))`` with ``W = 1/(s² (1 + d²/9s²))``
    over the visible, in-image samples within the saturation."""
    means, covs = [], []
    for b in range(len(m)):
        xb = x[b:b + 1]
        for _ in range(iterations):
            p, Jp, vis = outline.points_and_jacobian(xb)
            d, grad, inside = sd.sample(
                torch.zeros(len(m), outline.K, 2, dtype=F64).index_copy(0, torch.tensor([b]), p))
            d, grad, inside = d[b:b + 1], grad[b:b + 1], inside[b:b + 1]
            rows = (vis & inside & (d.abs() < SAT))[0].numpy()
            Hm = torch.einsum("bkc,bkcn->bkn", grad, Jp)[0].numpy()[rows]
            dk = d[0].numpy()[rows]
            w = 1 / (STD ** 2 * (1 + (dk / (3 * STD)) ** 2))
            info = np.linalg.inv(P[b].numpy()) + Hm.T @ (w[:, None] * Hm)
            cov = np.linalg.inv(info)
            r = -(dk + Hm @ (m[b] - xb[0]).numpy())
            post = m[b].numpy() + cov @ (Hm.T @ (w * r))
            xb = retract(m[b:b + 1], torch.from_numpy(post)[None])
        means.append(xb[0])
        covs.append(torch.from_numpy(cov))
    return torch.stack(means), torch.stack(covs)


def test_the_unchecked_update_is_the_iterated_ekf(scene):
    """``backtracks=0``: every step taken, as information-form Gauss–Newton gives it, from the
    prior mean or from the start where one is given (the start is always used)."""
    model, outline, sd, mean, cov, retract, masks = scene
    m = _perturbed(model, mean, 1, 2.0)
    for start in (None, mean):
        up = outline_update(outline, sd, m[:, None], cov[:, None], std=STD, saturation=SAT,
                            iterations=2, backtracks=0, retract=retract,
                            start=start, start_belief=torch.zeros(len(m), dtype=torch.long))
        x_ref, c_ref = _gauss_newton(outline, sd, m, cov, m if start is None else start,
                                     retract, 2)
        torch.testing.assert_close(up.mean, x_ref, rtol=1e-9, atol=1e-8)
        torch.testing.assert_close(up.cov, c_ref, rtol=1e-8, atol=1e-9)
        assert not up.halved.any() and not up.refused.any()


def test_a_checked_step_is_the_longest_halving_that_does_not_raise_the_cost(scene):
    """One iteration from priors off the silhouette: the checked mean is the prior plus the
    unchecked step times the largest of 1, ½, ¼, ⅛ whose J (over the samples visible there or
    at the prior) is no higher than the prior's, else the prior itself. Both kinds occur."""
    model, outline, sd, mean, cov, retract, masks = scene
    kw = dict(std=STD, saturation=SAT, iterations=1, retract=retract)
    alphas = []
    for seed, scale in ((0, 1.0), (1, 2.0), (2, 4.0), (4, 4.0), (5, 6.0)):
        m = _perturbed(model, mean, seed, scale)
        free = outline_update(outline, sd, m[:, None], cov[:, None], backtracks=0, **kw)
        got = outline_update(outline, sd, m[:, None], cov[:, None], backtracks=3, **kw)
        _, vis0 = _J(outline, sd, m, m, cov)
        want, alpha = m.clone(), np.zeros(len(m))
        for a in (0.125, 0.25, 0.5, 1.0):  # the largest that passes wins
            x = m + a * (free.mean - m)
            j, vis = _J(outline, sd, x, m, cov, vis0)
            j0, _ = _J(outline, sd, m, m, cov, vis)
            ok = torch.from_numpy(j <= j0 + 1e-3)
            want = torch.where(ok[:, None], x, want)
            alpha = np.where(ok.numpy(), a, alpha)
        alphas += alpha.tolist()
        torch.testing.assert_close(got.mean, want, rtol=1e-9, atol=1e-8)
        assert torch.equal(got.halved.bool(), torch.from_numpy((0 < alpha) & (alpha < 1)))
        assert torch.equal(got.refused.bool(), torch.from_numpy(alpha == 0))
    assert 1.0 in alphas and any(0 < a < 1 for a in alphas)


def test_a_start_is_iterated_beside_the_prior_and_the_lower_end_kept(scene):
    """A belief given a start goes from its prior mean and from the start, and keeps the end
    with the lower J (over the samples visible at either). A start with the palm turned 40°
    loses for a prior at the truth; the truth as the start wins for a prior off the silhouette.
    The other belief of each mask is as without a start."""
    model, outline, sd, mean, cov, retract, masks = scene
    L = model.layout
    B, ar = len(mean), torch.arange(len(mean))
    turned = mean.clone()
    turned[:, L.q] = quat_mul(mean[:, L.q], axis_angle_to_quat(
        torch.tensor([0.0, math.radians(40.0), 0.0], dtype=F64)).expand(B, 4))
    off = _perturbed(model, mean, 1, 2.0)
    kw = dict(std=STD, saturation=SAT, iterations=2, backtracks=3, retract=retract)
    which = torch.tensor([1, 0, 1])  # the belief of each mask that is given the start
    for prior, start, wins in ((mean, turned, False), (off, mean, True)):
        pm = torch.stack([off, off], 1)  # (B, 2, n)
        pm[ar, which] = prior
        pc = torch.stack([cov, 1.5 * cov], 1)
        got = outline_update(outline, sd, pm, pc, start=start, start_belief=which, **kw)
        plain = outline_update(outline, sd, pm, pc, **kw)
        assert got.from_start.tolist() == [wins] * B
        rows, other = 2 * ar + which, 2 * ar + 1 - which
        end_g, end_p = got.mean[rows], plain.mean[rows]
        _, vis_p = _J(outline, sd, end_p, prior, pc[ar, which])
        j_g, vis_g = _J(outline, sd, end_g, prior, pc[ar, which], vis_p)
        j_p, _ = _J(outline, sd, end_p, prior, pc[ar, which], vis_g)
        if wins:
            assert (j_g < j_p).all() and ((end_g - end_p).abs().amax(-1) > 1e-3).all()
        else:
            torch.testing.assert_close(got.mean, plain.mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(got.mean[other], plain.mean[other], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(got.cov[other], plain.cov[other], rtol=1e-12, atol=1e-12)


def test_the_checked_update_batched_equals_one_at_a_time(scene):
    """Two beliefs per mask (a perturbed one beside one at the truth, one of them given a
    start), so the halvings re-sample only some rows among B × H (+1): each row as alone."""
    model, outline, sd, mean, cov, retract, masks = scene
    far = _perturbed(model, mean, 5, 6.0)
    pm = torch.stack([far, mean], 1)  # (B, 2, n)
    pc = torch.stack([cov, 2 * cov], 1)
    st, which = _perturbed(model, mean, 6, 3.0), torch.tensor([0, 1, 0])
    kw = dict(std=STD, saturation=SAT, iterations=2, backtracks=3, retract=retract)
    up = outline_update(outline, sd, pm, pc, start=st, start_belief=which, **kw)
    assert up.halved.any() or up.refused.any()
    for b in range(len(mean)):
        sdb = SignedDistance(masks[b:b + 1], F64, margin=18)
        for h in range(2):
            given = dict(start=st[b:b + 1], start_belief=torch.zeros(1, dtype=torch.long)) \
                if h == which[b] else {}
            one = outline_update(outline, sdb, pm[b:b + 1, h:h + 1], pc[b:b + 1, h:h + 1],
                                 **given, **kw)
            torch.testing.assert_close(one.mean[0], up.mean[2 * b + h], rtol=1e-10,
                                       atol=1e-10)
            torch.testing.assert_close(one.cov[0], up.cov[2 * b + h], rtol=1e-10, atol=1e-12)
            assert one.halved[0] == up.halved[2 * b + h]
            assert one.refused[0] == up.refused[2 * b + h]


def test_bad_arguments_say_which_and_what_was_expected(scene):
    model, outline, sd, mean, cov, retract, masks = scene
    kw = dict(std=STD, saturation=SAT, backtracks=3, retract=retract)
    with pytest.raises(ValueError, match="iterations: expected an int >= 1"):
        outline_update(outline, sd, mean[:, None], cov[:, None], iterations=0, **kw)
    with pytest.raises(ValueError, match="start: expected"):
        outline_update(outline, sd, mean[:, None], cov[:, None], iterations=1, start=mean,
                       **kw)
    with pytest.raises(ValueError, match="start: expected"):
        outline_update(outline, sd, mean[:, None], cov[:, None], iterations=1,
                       start=mean[:, None], start_belief=torch.zeros(3, dtype=torch.long), **kw)


@pytest.mark.parametrize("field,bad", [("contour_backtracks", -1), ("contour_backtracks", 1.5),
                                       ("contour_iterations", 0), ("contour_iterations", True)])
def test_the_pipeline_config_checks_the_outline_update_settings(field, bad):
    from torchhand.track import PipelineConfig

    with pytest.raises(ValueError, match=f"PipelineConfig.{field}: expected an int"):
        PipelineConfig(**{field: bad})
