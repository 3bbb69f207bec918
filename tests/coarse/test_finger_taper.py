"""Fingers that narrow toward their tips: the protrusions' taper, the model's tapered link radii
in the coarse energy and the outline, and the tracker's reading of it. The references are the
same model with its links' thickness changed in the spec, masks drawn with OpenCV, and a float64
re-derivation of the taper profile."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from tests._helpers.scenes import energy_scene
from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.features import extract_features
from torchhand.features.distance import SignedDistance
from torchhand.model import HandModel, load_model
from torchhand.model.outline import OutlineSamples
from torchhand.model.spec import load_spec
from torchhand.render import (hard_silhouettes, prepare_target, project_primitives,
                              silhouette_energy)
from torchhand.render.soft import dense_sdf
from torchhand.synth import Motion, TaperedHand, render_masks, render_tapered_masks, \
    synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker
from torchhand.tracker import ConstrainedEKF, TrackerConfig, initial_belief
from torchhand.tracker.outline_update import outline_update

F64 = torch.float64


def tapered(name: str, taper: float, scale: float = 1.0) -> HandModel:
    """The built-in model ``name`` with its links' thickness times ``scale`` and the factors
    of a finger tapered by ``taper`` (:meth:`HandModel.finger_taper`), in the spec."""
    base = load_model(name)
    f = (scale * base.finger_taper(torch.tensor([taper], dtype=F64))[0]).tolist()
    spec = load_spec(name)
    it = iter(f)
    fingers = tuple(replace(fg, joints=tuple(
        replace(j, link=None if j.link is None else replace(
            j.link, thickness=j.link.thickness * next(it))) for j in fg.joints))
        for fg in spec.fingers)
    return HandModel(replace(spec, fingers=fingers))


def test_the_taper_profile_is_each_links_middle_along_its_finger():
    """float64 re-derivation from the model file's link lengths, finger by finger; a length-
    weighted mean of 0 per finger (a taper keeps the finger's mean radius)."""
    for name in ("two_finger", "five_finger"):
        model = load_model(name)
        want = []
        for f in model.spec.fingers:
            lengths = [j.link.length for j in f.joints if j.link is not None]
            total, at = sum(lengths), 0.0
            for ell in lengths:
                want.append(0.5 - (at + 0.5 * ell) / total)
                at += ell
        prof = model.taper_profile
        torch.testing.assert_close(prof, torch.tensor(want, dtype=F64), rtol=0, atol=1e-15)
        lengths = torch.tensor([j.link.length for f in model.spec.fingers for j in f.joints
                                if j.link is not None], dtype=F64)
        per_finger = torch.zeros(len(model.spec.fingers), dtype=F64).index_add_(
            0, model.links.finger, prof * lengths)
        torch.testing.assert_close(per_finger, torch.zeros_like(per_finger), atol=1e-12, rtol=0)
        fac = model.finger_taper(torch.tensor([0.0, 0.4], dtype=F64))
        assert torch.equal(fac[0], torch.ones_like(fac[0]))
        assert (fac[1].diff()[model.links.finger.diff() == 0] < 0).all()  # base → tip


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_the_energy_with_link_factors_is_the_tapered_models(name):
    """Per sequence, (B, S) link radius factors in ``Target.with_finger_scale`` score as the
    model with its links' thickness changed in the spec (value, gradient, the fast path)."""
    base, masks, cand = energy_scene(name, seed=3, K=4)
    tapers, scales = [0.5, -0.3], [1.0, 1.2]
    radii = torch.stack([s * base.finger_taper(torch.tensor([t], dtype=F64))[0]
                         for t, s in zip(tapers, scales)])
    target = prepare_target(masks, 3.0, F64)
    kw = dict(sharpness=5.0, scale=0.25)
    xs = cand.clone().requires_grad_(True)
    got = silhouette_energy(base, xs, target.with_finger_scale(radii), **kw)
    got.sum().backward()
    for i, (t, s) in enumerate(zip(tapers, scales)):
        one = cand[i:i + 1].clone().requires_grad_(True)
        want = silhouette_energy(tapered(name, t, s), one,
                                 prepare_target(masks[i:i + 1], 3.0, F64), **kw)
        want.sum().backward()
        torch.testing.assert_close(got[i:i + 1].detach(), want.detach(), rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(xs.grad[i:i + 1], one.grad, rtol=1e-8, atol=1e-10)
    with torch.no_grad():
        torch.testing.assert_close(silhouette_energy(base, cand, target.with_finger_scale(
            radii), **kw), got.detach(), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="one factor per link"):
        silhouette_energy(base, cand, target.with_finger_scale(radii[:, :-1]), **kw)
    with pytest.raises(ValueError, match="finger_scale"):
        target.with_finger_scale(radii[:1])


def test_the_outline_with_link_factors_is_the_tapered_models():
    """Samples, Jacobian, visibility and the thickness derivative (central differences of the
    tapered model's thickness), per row, with a finger scale on top."""
    base = load_model("two_finger")
    x = synthesize_motion(base, base.rough_shape().expand(2, -1), 2,
                          torch.Generator().manual_seed(4), Motion(scale=0.8))[:, 1].to(F64)
    tapers, scales = [0.4, -0.2], [1.0, 1.3]
    link = base.finger_taper(torch.tensor(tapers, dtype=F64))
    fs = torch.tensor(scales, dtype=F64)
    p, J, vis, df = OutlineSamples(base).points_and_jacobian(x, fs, thickness=True,
                                                             link_factor=link)
    eps = 1e-5
    for i, (t, s) in enumerate(zip(tapers, scales)):
        pw, Jw, vw = OutlineSamples(tapered("two_finger", t, s)).points_and_jacobian(
            x[i:i + 1])
        torch.testing.assert_close(p[i:i + 1], pw, rtol=1e-12, atol=1e-10)
        torch.testing.assert_close(J[i:i + 1], Jw, rtol=1e-12, atol=1e-10)
        assert torch.equal(vis[i:i + 1], vw)
        hi = OutlineSamples(tapered("two_finger", t, s + eps)).points_and_jacobian(x[i:i + 1])
        lo = OutlineSamples(tapered("two_finger", t, s - eps)).points_and_jacobian(x[i:i + 1])
        torch.testing.assert_close(df[i:i + 1], (hi[0] - lo[0]) / (2 * eps), rtol=1e-6,
                                   atol=1e-6)


def test_the_outline_update_with_link_factors_is_each_tapered_models_alone():
    """B masks × H beliefs: each mask's update equals the tapered model's on that mask alone."""
    base = load_model("two_finger")
    L = base.layout
    x = synthesize_motion(base, base.rough_shape().expand(2, -1), 2,
                          torch.Generator().manual_seed(6),
                          experiment_motion(SilhouetteExperiment()))[:, 1]
    tapers = [0.5, -0.3]
    masks = torch.stack([torch.from_numpy(render_masks(tapered("two_finger", t), x[i:i + 1, None],
                                                       240, 320, seed=i))[0, 0]
                         for i, t in enumerate(tapers)])
    xt = x.to(F64)
    mean, cov = initial_belief(base, xt[:, L.pose], xt[:, L.shape], TrackerConfig())
    mean2, cov2 = torch.stack([mean, mean + 0.02], 1), torch.stack([cov, cov], 1)
    kw = dict(std=1.5, saturation=15.0, iterations=2, backtracks=3,
              retract=ConstrainedEKF(base).retract)
    sd = SignedDistance(masks, F64, margin=18)
    link = base.finger_taper(torch.tensor(tapers, dtype=F64))
    got = outline_update(OutlineSamples(base), sd, mean2, cov2, link_factor=link, **kw)
    plain = outline_update(OutlineSamples(base), sd, mean2, cov2, **kw)
    assert not torch.allclose(got.mean, plain.mean)
    for i, t in enumerate(tapers):
        want = outline_update(OutlineSamples(tapered("two_finger", t)),
                              SignedDistance(masks[i:i + 1], F64, margin=18), mean2[i:i + 1],
                              cov2[i:i + 1], **kw)
        torch.testing.assert_close(got.mean[2 * i: 2 * i + 2], want.mean, rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(got.cov[2 * i: 2 * i + 2], want.cov, rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(got.Hf[2 * i: 2 * i + 2], want.Hf, rtol=1e-9, atol=1e-9)


def test_hard_silhouettes_are_where_the_dense_signed_distance_is_negative():
    model = load_model("two_finger")
    x = synthesize_motion(model, model.rough_shape().expand(3, -1), 2,
                          torch.Generator().manual_seed(7), Motion(scale=0.8))[:, 1].to(F64)
    pr = project_primitives(model, x)
    # a crop whose lower edge cuts through the palm: the hand runs past the raster's edge
    pr = pr.to_grid(1.0, pr.centre - torch.tensor([75.0, 100.0], dtype=F64))
    got = hard_silhouettes(pr, 100, 150)
    want = dense_sdf(pr, 100, 150) < 0
    assert got.dtype == torch.bool and got.shape == (3, 100, 150)
    assert torch.equal(got, want) and want.sum() > 1000


def _finger_mask(w0: float, w1: float, length: float = 70.0) -> np.ndarray:
    """A palm box and one straight upward finger whose width goes from ``w0`` at the palm's
    top edge to ``w1`` where its round tip (a disc of diameter ``w1``) begins; drawn at 4× and
    area-averaged."""
    k = 4
    img = np.zeros((240 * k, 320 * k), np.uint8)
    cv2.rectangle(img, (120 * k, 130 * k), (200 * k, 210 * k), 255, -1)
    top = 130.0 - length
    poly = np.array([[160 - w0 / 2, 131], [160 + w0 / 2, 131], [160 + w1 / 2, top],
                     [160 - w1 / 2, top]]) * k
    cv2.fillPoly(img, [np.round(poly).astype(np.int32)], 255)
    cv2.circle(img, (160 * k, int(round(top * k))), int(round(w1 / 2 * k)), 255, -1)
    return cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA) > 127


@pytest.mark.parametrize("w0, w1", [(12.0, 12.0), (14.0, 9.0), (10.0, 13.0)])
def test_protrusions_read_how_much_a_finger_narrows(w0, w1):
    """A drawn trapezoid's width slope, times the protrusion's length over its width, within
    0.08 (parallel sides read about 0; a finger widening toward its tip reads negative)."""
    f = extract_features(torch.from_numpy(_finger_mask(w0, w1))[None])
    assert int(f.valid.sum()) == 1
    k = f.valid[0].nonzero()[0, 0]
    length, width, taper = (float(v[0, k]) for v in (f.length, f.width, f.taper))
    want = (w0 - w1) / 70.0 * length / width
    assert abs(taper - want) < 0.08, (taper, want)
    blank = extract_features(torch.zeros(1, 240, 320, dtype=torch.bool))
    assert torch.isnan(blank.taper).all()


@pytest.fixture(scope="module")
def tapered_scene():
    """Two sequences of two_finger, 8 frames in the silhouette experiment's view: the first
    drawn by the tapered renderer (fingers narrowing ±20 % about their mean, a sharp palm),
    the second by the model's own OpenCV renderer without ragged edges."""
    base = load_model("two_finger")
    x = synthesize_motion(base, base.rough_shape().expand(2, -1), 8,
                          torch.Generator().manual_seed(5),
                          experiment_motion(SilhouetteExperiment()))
    masks = np.concatenate([render_tapered_masks(base, x[:1], 240, 320, seed=0,
                                                 look=TaperedHand(palm_round=0.0)),
                            render_masks(base, x[1:], 240, 320, seed=1, ragged=False)])
    return base, x, torch.from_numpy(masks)


def _median_taper(f) -> torch.Tensor:
    return torch.where(f.valid, f.taper, math.nan).nanmedian(1).values


def test_a_taper_reading_compares_the_image_with_the_models_own_drawing(tapered_scene):
    """One reading at the true state: the taper moves by ``taper_gain`` of the image's
    reading less the model's own drawing's (median over the fingers of each); a sequence
    with no finger seen keeps its taper; its range bounds it."""
    base, x, masks = tapered_scene
    tr = SilhouetteTracker(base, PipelineConfig(taper_gain=0.25, taper_range=(-0.9, 0.9)))
    pad = tr.model.n - base.n  # the tracker's model also estimates the palm's corner cut
    start = torch.tensor([0.1, 0.1])
    seen = 0
    for t in range(masks.shape[1]):
        xs = torch.cat([x[:, t].float(), torch.zeros(2, pad)], 1)
        feats = extract_features(masks[:, t])
        own = extract_features(hard_silhouettes(project_primitives(tr.model, xs).to_grid(),
                                                240, 320))
        d = _median_taper(feats) - _median_taper(own)
        seen += int(torch.isfinite(d).sum())
        got = tr._taper_step(start, feats, xs, None, masks[:, t].shape)
        torch.testing.assert_close(got, torch.where(torch.isfinite(d), start + 0.25 * d, start),
                                   rtol=0, atol=1e-6)
    assert seen >= 8
    none = extract_features(torch.zeros(2, 240, 320, dtype=torch.bool))
    assert torch.equal(tr._taper_step(start, none, xs, None, (2, 240, 320)), start)
    capped = SilhouetteTracker(base, PipelineConfig(taper_range=(-0.12, 0.12)))
    got = capped._taper_step(torch.tensor([0.5, -0.5]), none, xs, None, (2, 240, 320))
    assert torch.equal(got, torch.tensor([0.12, -0.12]))
    default = SilhouetteTracker(base, PipelineConfig())  # fingers never widen toward the tips
    got = default._taper_step(torch.tensor([0.5, -0.5]), none, xs, None, (2, 240, 320))
    assert torch.equal(got, torch.tensor([0.5, 0.0]))


def test_over_many_frames_the_tapered_hand_reads_narrower_than_the_models_own_drawing():
    """At the true states, 4 sequences × 24 frames: the image's taper reading less the model's
    own drawing's is ~0 on the model's own masks (mean within 0.08; one frame's spread is
    ~0.3) and 0.1 more on the tapered hand's, whose fingers narrow by 0.4 more."""
    base = load_model("two_finger")
    x = synthesize_motion(base, base.rough_shape().expand(4, -1), 24,
                          torch.Generator().manual_seed(5),
                          experiment_motion(SilhouetteExperiment()))
    looks = {"own": render_masks(base, x, 240, 320, seed=1, ragged=False),
             "tapered": render_tapered_masks(base, x, 240, 320, seed=0,
                                             look=TaperedHand(palm_round=0.0))}
    own = extract_features(hard_silhouettes(project_primitives(base, x.reshape(-1, base.n)
                                                               .float()).to_grid(), 240, 320))
    mean = {}
    for name, m in looks.items():
        d = _median_taper(extract_features(torch.from_numpy(m).reshape(-1, 240, 320))) \
            - _median_taper(own)
        assert torch.isfinite(d).sum() >= 60
        mean[name] = float(d.nanmean())
    assert abs(mean["own"]) < 0.08 and mean["tapered"] > mean["own"] + 0.1, mean


def test_the_tracker_reads_each_sequences_taper(tapered_scene):
    """From the rough model, every ``taper_every`` frames: the taper changes on the reading
    frames only, within its range, and is used from the next frame on; switched off, it stays
    0 and the tracks differ. (Which way one short clip's taper goes is noise: a frame's
    reading has a std of ~0.4; the many-frame test above pins the direction.)"""
    base, _, masks = tapered_scene
    small = PipelineConfig(init_block_draws=8, init_starts=2, track_block_draws=6,
                           track_refine_steps=4, track_palm_turns=4, kept_candidates=6,
                           taper_every=2, taper_range=(-0.5, 0.5),
                           coarse=replace(PipelineConfig().coarse, candidates=24,
                                          init_candidates=192, keep=4, refine_steps=1))
    out = SilhouetteTracker(base, small).track(masks)
    tp = out.finger_taper
    assert tp.shape == masks.shape[:2]
    assert (tp[:, 0] == 0).all() and (tp[:, -1] != 0).all()
    assert torch.equal(tp[:, 2::2], tp[:, 1:-1:2])  # no reading on the even frames
    assert (tp.abs() <= 0.5).all()
    assert torch.isfinite(out.mean).all()
    off = SilhouetteTracker(base, replace(small, adapt_finger_taper=False)).track(masks)
    assert (off.finger_taper == 0).all()
    assert not torch.allclose(off.mean, out.mean)
    for field, bad in (("taper_every", 0), ("taper_gain", 0.0), ("taper_gain", 1.5),
                       ("taper_range", (0.2, 0.1)), ("taper_range", (0.0, 1.0)),
                       ("taper_range", 0.5), ("adapt_finger_taper", 1)):
        with pytest.raises(ValueError, match=f"PipelineConfig.{field}"):
            PipelineConfig(**{field: bad})
