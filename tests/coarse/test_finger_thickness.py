"""Fingers thinner or thicker than the model file's: measured from the silhouettes, used by the
coarse energy and the outline update. The references are the same model with its links'
thickness changed in the spec, and masks of that model drawn by the OpenCV renderer."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from torchhand.coarse.correspondence import FingerTable, SilhouetteObservations, finger_scale
from tests._helpers.scenes import energy_scene
from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.features import extract_features
from torchhand.features.distance import SignedDistance
from torchhand.model import HandModel, load_model
from torchhand.model.outline import OutlineSamples
from torchhand.model.spec import load_spec
from torchhand.render import prepare_target, silhouette_energy
from torchhand.synth import Motion, render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker
from torchhand.tracker import ConstrainedEKF, TrackerConfig, initial_belief
from torchhand.tracker.outline_update import outline_update

F64 = torch.float64


def thicker(name: str, factor: float) -> HandModel:
    """The built-in model ``name`` with every finger link ``factor`` times as thick."""
    spec = load_spec(name)
    fingers = tuple(replace(f, joints=tuple(
        replace(j, link=None if j.link is None else replace(j.link,
                                                            thickness=j.link.thickness * factor))
        for j in f.joints)) for f in spec.fingers)
    return HandModel(replace(spec, fingers=fingers))


@pytest.fixture(scope="module")
def scene():
    """Two sequences of two_finger, 6 frames in the silhouette experiment's view, the first
    drawn with fingers 0.7× as thick as the model's, the second 1.4×."""
    base = load_model("two_finger")
    x = synthesize_motion(base, base.rough_shape().expand(2, -1), 6,
                          torch.Generator().manual_seed(5),
                          experiment_motion(SilhouetteExperiment()))  # the 3/4 view
    factors = (0.7, 1.4)
    masks = torch.stack([torch.from_numpy(render_masks(thicker("two_finger", f), x[i:i + 1],
                                                       240, 320, seed=i))[0]
                         for i, f in enumerate(factors)])
    return base, x, masks, torch.tensor(factors, dtype=F64)


def test_finger_scale_is_the_median_clamped_and_one_where_nothing_was_seen():
    nan = math.nan
    r = torch.tensor([[nan, nan, nan], [0.8, nan, 0.6], [0.1, 0.2, nan], [3.0, 2.5, 2.2]])
    got = finger_scale(r)
    # torch's median of an even count is the lower middle value
    torch.testing.assert_close(got, torch.tensor([1.0, 0.6, 0.5, 2.0]))


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_the_energy_with_a_finger_scale_is_the_thicker_models(name):
    """Per sequence, ``Target.with_finger_scale`` scores as the model with its links that many
    times as thick would (value and gradient), whatever the other sequences' factors."""
    base, masks, cand = energy_scene(name, seed=1, K=5)
    factors = torch.tensor([0.7, 1.3], dtype=F64)
    target = prepare_target(masks, 3.0, F64)
    kw = dict(sharpness=5.0, scale=0.25)
    xs = cand.clone().requires_grad_(True)
    got = silhouette_energy(base, xs, target.with_finger_scale(factors), **kw)
    got.sum().backward()
    for i, f in enumerate(factors.tolist()):
        one = cand[i:i + 1].clone().requires_grad_(True)
        want = silhouette_energy(thicker(name, f), one, prepare_target(masks[i:i + 1], 3.0, F64),
                                 **kw)
        want.sum().backward()
        torch.testing.assert_close(got[i:i + 1].detach(), want.detach(), rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(xs.grad[i:i + 1], one.grad, rtol=1e-8, atol=1e-10)
    with torch.no_grad():  # the ranking's fast path
        torch.testing.assert_close(silhouette_energy(base, cand, target.with_finger_scale(
            factors), **kw), got.detach(), rtol=1e-10, atol=1e-12)
    assert not torch.allclose(got.detach(), silhouette_energy(base, cand, target, **kw).detach())


def test_the_outline_with_a_finger_scale_is_the_thicker_models():
    """Outline samples, their Jacobian and visibility, per row as the thicker model's."""
    base = load_model("two_finger")
    x = synthesize_motion(base, base.rough_shape().expand(3, -1), 2,
                          torch.Generator().manual_seed(2), Motion(scale=0.8))[:, 1].to(F64)
    factors = torch.tensor([0.6, 1.0, 1.5], dtype=F64)
    p, J, vis = OutlineSamples(base).points_and_jacobian(x, factors)
    for i, f in enumerate(factors.tolist()):
        pw, Jw, vw = OutlineSamples(thicker("two_finger", f)).points_and_jacobian(x[i:i + 1])
        torch.testing.assert_close(p[i:i + 1], pw, rtol=1e-12, atol=1e-10)
        torch.testing.assert_close(J[i:i + 1], Jw, rtol=1e-12, atol=1e-10)
        assert torch.equal(vis[i:i + 1], vw)


@pytest.mark.parametrize("factor", [0.6, 1.0, 1.5])
def test_the_outlines_thickness_derivative_is_the_thicker_models_difference(factor):
    """``dp_df``: the samples' derivative with respect to the fingers' thickness (a multiple of
    the file's), against central differences of the models with their links' thickness
    changed in the spec, at any finger scale; zero on the palm box."""
    base = load_model("two_finger")
    x = synthesize_motion(base, base.rough_shape().expand(3, -1), 2,
                          torch.Generator().manual_seed(5), Motion(scale=0.8))[:, 1].to(F64)
    outline = OutlineSamples(base)
    p, J, vis, df = outline.points_and_jacobian(x, torch.full((3,), factor, dtype=F64),
                                                thickness=True)
    p0, J0, vis0 = outline.points_and_jacobian(x, torch.full((3,), factor, dtype=F64))
    assert torch.equal(p, p0) and torch.equal(J, J0) and torch.equal(vis, vis0)
    eps = 1e-5
    hi = OutlineSamples(thicker("two_finger", factor + eps)).points_and_jacobian(x)[0]
    lo = OutlineSamples(thicker("two_finger", factor - eps)).points_and_jacobian(x)[0]
    torch.testing.assert_close(df, (hi - lo) / (2 * eps), rtol=1e-6, atol=1e-6)
    n_fing = len(outline.side_capsule) + len(outline.cap_capsule)
    assert df[:, :n_fing].norm(dim=-1).amin() > 1.0  # a finger sample moves ~ its radius
    assert torch.equal(df[:, n_fing:], torch.zeros_like(df[:, n_fing:]))


def test_the_outline_updates_thickness_derivative_is_its_distances(scene):
    """``OutlineUpdate.Hf``: each sample's distance derivative with respect to the fingers'
    thickness, ``∇d · ∂p/∂f`` at the last linearisation point (the prior mean, for one
    unchecked iteration), for every belief of every mask."""
    base, x, masks, factors = scene
    L = base.layout
    xt = x[:, 3].to(F64)
    mean, cov = initial_belief(base, xt[:, L.pose], xt[:, L.shape], TrackerConfig())
    sd = SignedDistance(masks[:, 3], F64, margin=18)
    outline = OutlineSamples(base)
    up = outline_update(outline, sd, mean[:, None], cov[:, None], std=1.5, saturation=15.0,
                        iterations=1, backtracks=0, retract=ConstrainedEKF(base).retract,
                        finger_scale=factors)
    p, _, _, df = outline.points_and_jacobian(mean, factors, thickness=True)
    _, grad, _ = sd.sample(p)
    torch.testing.assert_close(up.Hf, (grad * df).sum(-1), rtol=1e-12, atol=1e-12)
    assert up.Hf.abs().amax() > 0.5


def test_the_outline_update_with_finger_scales_is_each_thicker_models_alone(scene):
    """B masks × H beliefs with a start: each mask's update equals the one of the model with
    its factor's thickness, that mask alone (the factors reach every belief of their mask)."""
    base, x, masks, factors = scene
    L = base.layout
    xt = x[:, 3].to(F64)
    mean, cov = initial_belief(base, xt[:, L.pose], xt[:, L.shape], TrackerConfig())
    mean2 = torch.stack([mean, mean + 0.02], 1)  # (B, 2, n)
    cov2 = torch.stack([cov, cov], 1)
    start = mean.clone()
    start[:, L.t] += 2.0
    sd = SignedDistance(masks[:, 3], F64, margin=18)
    retract = ConstrainedEKF(base).retract
    kw = dict(std=1.5, saturation=15.0, iterations=2, backtracks=3, retract=retract)
    best = torch.ones(2, dtype=torch.long)
    got = outline_update(OutlineSamples(base), sd, mean2, cov2, start=start, start_belief=best,
                         finger_scale=factors, **kw)
    plain = outline_update(OutlineSamples(base), sd, mean2, cov2, start=start,
                           start_belief=best, **kw)
    assert not torch.allclose(got.mean, plain.mean)
    for i, f in enumerate(factors.tolist()):
        sd_i = SignedDistance(masks[i:i + 1, 3], F64, margin=18)
        want = outline_update(OutlineSamples(thicker("two_finger", f)), sd_i, mean2[i:i + 1],
                              cov2[i:i + 1], start=start[i:i + 1], start_belief=best[:1], **kw)
        torch.testing.assert_close(got.mean[2 * i: 2 * i + 2], want.mean, rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(got.cov[2 * i: 2 * i + 2], want.cov, rtol=1e-9, atol=1e-9)


def test_protrusion_widths_measure_how_thick_the_fingers_are(scene):
    """At the true poses, the matched protrusions' width ratios give each sequence's drawn
    factor (0.7 and 1.4 of the model's) within 15 %: in these six frames the widths read 5-11 %
    wide (a bent finger's outline widens at its joints); over 168 frames of the silhouette
    experiment their median was 2 % off."""
    base, x, masks, factors = scene
    table = FingerTable(base)
    ratios = []
    for t in range(masks.shape[1]):
        feats = extract_features(masks[:, t])
        ratios.append(SilhouetteObservations.build(base, table, feats, x[:, t].float())
                      .width_ratio)
    est = finger_scale(torch.cat(ratios, 1))
    assert torch.isfinite(torch.cat(ratios, 1)).sum(1).min() >= 6  # fingers seen whole
    torch.testing.assert_close(est.double(), factors, rtol=0.15, atol=0)


def test_the_tracker_learns_each_sequences_finger_thickness(scene):
    """From the rough model and no pose, each sequence's tracked finger scale ends within 25 %
    of its drawn factor, where the model file's 1 is 30-40 % off (here 0.85 and 1.67 for 0.7
    and 1.4: this clip's widths read wide even at the true poses, and the ratio takes on the
    error of the tracked image scale, which only image scale × size pins); switched off, it
    stays 1 and the estimates differ, and the widths measured still tell each hand's
    thickness (``finger_width_ratio``)."""
    base, _, masks, factors = scene
    small = PipelineConfig(init_block_draws=8, init_starts=2, track_block_draws=6,
                           track_refine_steps=4, track_palm_turns=4, kept_candidates=6,
                           adapt_finger_thickness=True,
                           coarse=replace(PipelineConfig().coarse, candidates=24,
                                          init_candidates=192, keep=4, refine_steps=1))
    out = SilhouetteTracker(base, small).track(masks)
    assert out.finger_scale.shape == masks.shape[:2]
    assert torch.equal(out.finger_scale[:, 0] != 1, torch.tensor([True, True]))
    assert ((out.finger_scale[:, -1].double() / factors).log().abs() < math.log(1.25)).all()
    assert torch.isfinite(out.mean).all()
    # the scale used from the next frame on is the measured width ratio, clamped
    wr = out.finger_width_ratio
    torch.testing.assert_close(out.finger_scale, torch.where(
        torch.isfinite(wr), wr.clamp(0.5, 2.0), torch.ones_like(wr)), rtol=0, atol=0)
    off = SilhouetteTracker(base, replace(small, adapt_finger_thickness=False,
                                          adapt_thin_fingers_below=0.0)).track(masks)
    assert (off.finger_scale == 1).all()
    assert not torch.allclose(off.mean, out.mean)
    # measured either way; the first frame's before anything is fed back
    torch.testing.assert_close(off.finger_width_ratio[:, 0], wr[:, 0], rtol=0, atol=0)
    # with the file's thickness the ratio still reads each hand within 25 % (0.77 and 1.33)
    ratio_off = off.finger_width_ratio[:, -1].double()
    assert ((ratio_off / factors).log().abs() < math.log(1.25)).all()


def test_only_a_sequence_whose_fingers_read_thin_adapts(scene):
    """``adapt_thin_fingers_below``: once ``adapt_thin_after_frames`` frames are seen, a
    sequence whose measured width ratio is below the threshold adapts from then on (its
    finger scale the clamped ratio, as ``adapt_finger_thickness`` gives it); the other keeps
    the file's thickness, and its track is the one without adapting."""
    base, _, masks, factors = scene
    small = PipelineConfig(init_block_draws=8, init_starts=2, track_block_draws=6,
                           track_refine_steps=4, track_palm_turns=4, kept_candidates=6,
                           adapt_thin_fingers_below=0.0,
                           coarse=replace(PipelineConfig().coarse, candidates=24,
                                          init_candidates=192, keep=4, refine_steps=1))
    plain = SilhouetteTracker(base, small).track(masks)
    auto = SilhouetteTracker(base, replace(small, adapt_thin_fingers_below=0.9,
                                           adapt_thin_after_frames=2)).track(masks)
    wr = auto.finger_width_ratio
    assert wr[0, 1] < 0.9 and (plain.finger_width_ratio[1] > 0.9).all()  # 0.7× and 1.4×
    assert (auto.finger_scale[:, 0] == 1).all()  # too early
    torch.testing.assert_close(auto.finger_scale[0, 1:], wr[0, 1:].clamp(0.5, 2.0), rtol=0,
                               atol=0)
    assert (auto.finger_scale[1] == 1).all()
    torch.testing.assert_close(auto.mean[1], plain.mean[1], rtol=0, atol=0)
    torch.testing.assert_close(auto.mean[0, :2], plain.mean[0, :2], rtol=0, atol=0)
    assert not torch.allclose(auto.mean[0, 2:], plain.mean[0, 2:])
    for field, bad in (("adapt_thin_fingers_below", -0.1), ("adapt_thin_after_frames", 0),
                       ("adapt_thin_after_frames", 2.5)):
        with pytest.raises(ValueError, match=f"PipelineConfig.{field}"):
            PipelineConfig(**{field: bad})
