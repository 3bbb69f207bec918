"""torchhand.fit on keypoints and masks; the first pose from the palm landmarks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from torchhand import load_model
from torchhand.fitting import fit
from torchhand.fitting.keypoints import (initial_from_keypoints, keypoint_observations,
                                         palm_affine, rotation_from_affine)
from torchhand.io.config import FitConfig
from torchhand.synth.dataset import SynthSettings, dataset_motion
from torchhand.synth import synthesize_motion
from torchhand.synth.rotation import axis_angle_to_quat
from torchhand.model.camera import quat_rotation_matrix


def _data(name: str, B: int, T: int, seed: int = 0, noise: float = 1.0):
    m = load_model(name)
    g = torch.Generator().manual_seed(seed)
    x = synthesize_motion(m, m.rough_shape().expand(B, -1), T, g, dataset_motion(SynthSettings()))
    kp = m.keypoints_2d(x.reshape(B * T, -1)).reshape(B, T, -1, 2)
    return m, x, kp + noise * torch.randn(kp.shape, generator=g, dtype=torch.float64)


def test_rotation_from_affine_recovers_both_mirror_solutions():
    g = torch.Generator().manual_seed(3)
    aa = torch.randn(64, 3, generator=g, dtype=torch.float64) * 1.2
    R = quat_rotation_matrix(axis_angle_to_quat(aa))  # unit quaternion: a rotation
    s = 0.5 + torch.rand(64, generator=g, dtype=torch.float64)
    s_hat, Rs = rotation_from_affine(s[:, None, None] * R[:, :2, :2])
    torch.testing.assert_close(s_hat, s, rtol=1e-9, atol=0)
    err = (Rs - R[:, None]).abs().flatten(2).amax(-1)  # (B, 2)
    assert (err.amin(1) < 1e-7).all()
    # the other solution projects the same and flips the depth of the palm axes
    other = Rs[torch.arange(64), err.argmax(1)]
    torch.testing.assert_close(other[:, :2, :2], R[:, :2, :2], rtol=0, atol=1e-9)
    torch.testing.assert_close(other[:, 2, :2], -R[:, 2, :2], rtol=0, atol=1e-7)
    torch.testing.assert_close(torch.linalg.det(Rs), torch.ones(64, 2, dtype=torch.float64))


def test_palm_affine_is_exact_for_a_rigid_planar_palm():
    # two_finger's wrist and finger bases lie in the palm plane: noise-free they fix M exactly
    m, x, kp = _data("two_finger", 4, 1, noise=0.0)
    M, t = palm_affine(m, kp[:, 0], torch.ones(kp.shape[:1] + kp.shape[2:3], dtype=torch.bool))
    L = m.layout
    R = quat_rotation_matrix(x[:, 0, L.q])  # |q|² R: the weak-perspective scale included
    torch.testing.assert_close(M, R[:, :2, :2], rtol=0, atol=1e-9)
    torch.testing.assert_close(t, x[:, 0, L.t], rtol=0, atol=1e-9)


def test_first_pose_from_keypoints_lands_near_the_truth():
    m, x, kp = _data("five_finger", 8, 1, seed=1)
    vis = torch.ones(kp.shape[:-1], dtype=torch.bool)
    y, v = keypoint_observations(m, kp, vis)
    cfg = FitConfig().keypoints
    _, _, start = initial_from_keypoints(m, kp[:, 0], vis[:, 0], y[:, 0], v[:, 0], cfg)
    d = m.keypoints_2d(start) - kp[:, 0]
    assert d.norm(dim=-1).mean() < 3.0  # px, against 1 px noise
    L = m.layout
    err = torch.rad2deg(start[:, L.theta] - x[:, 0, L.theta]).pow(2).mean().sqrt()
    assert err < 15.0


def test_keypoint_fit_tracks_pose_and_batches_bit_for_bit():
    m, x, kp = _data("five_finger", 3, 30, seed=2)
    out = fit(keypoints=kp, model=m, config=FitConfig(model="five_finger"))
    L = m.layout
    e = torch.remainder(out.mean[:, 10:, L.theta] - x[:, 10:, L.theta] + math.pi, 2 * math.pi) \
        - math.pi
    assert math.degrees(e.pow(2).mean().sqrt()) < 10.0
    assert (out.keypoints - kp).norm(dim=-1)[:, 10:].mean() < 2.0
    assert out.mean.shape == (3, 30, m.n) and out.flags.dtype == torch.uint8
    assert torch.isfinite(out.std).all() and (out.std[:, :, L.shape] > 0).all()
    for i in range(3):  # one at a time, and in another batch, gives the same bits
        one = fit(keypoints=kp[i], model=m, config=FitConfig(model="five_finger"))
        assert torch.equal(one.mean[0], out.mean[i]) and torch.equal(one.std[0], out.std[i])
    two = fit(keypoints=kp[1:], model=m, config=FitConfig(model="five_finger"))
    assert torch.equal(two.mean, out.mean[1:])


def test_missing_keypoints_are_flagged_and_hidden_frames_predicted():
    m, x, kp = _data("two_finger", 2, 12, seed=4)
    kp = kp.clone()
    kp[0, 5] = math.nan  # a frame with nothing seen
    kp[1, 6, 3] = math.nan  # one keypoint missing
    out = fit(keypoints=kp, model=m, config=FitConfig())
    from torchhand.io.results import PARTIAL, UNOBSERVED
    assert out.flags[0, 5] & UNOBSERVED and out.flags[1, 6] & PARTIAL
    assert not (out.flags[0, 4] & (UNOBSERVED | PARTIAL))
    assert torch.isfinite(out.mean).all()


def test_fit_refuses_bad_input_naming_it():
    m = load_model("five_finger")
    with pytest.raises(ValueError, match="expected K = 21"):
        fit(keypoints=np.zeros((5, 20, 2)), model=m)
    with pytest.raises(ValueError, match="neither"):
        fit(model=m)
    with pytest.raises(Exception, match="keypoints"):
        fit(keypoints=np.zeros((5, 21)), model=m)


def test_mask_fit_runs_end_to_end_with_covariances():
    from torchhand.synth import render_masks
    m, x, _ = _data("two_finger", 2, 3, seed=5)
    masks = render_masks(m, x, 120, 160, seed=0, scale=0.5)
    cfg = FitConfig(save_cov=True)
    cfg = dataclasses.replace(cfg, silhouettes=dataclasses.replace(cfg.silhouettes,
                                                                   offline=False))
    out = fit(masks=masks, model=m, config=cfg)
    n = m.n + 1  # the silhouette pipeline estimates the palm's corner cut: rc after rd
    assert out.names == m.layout.names + ("rc",) and out.is_shape[-4:].all()
    assert out.mean.shape == (2, 3, n) and out.cov.shape == (2, 3, n, n)
    torch.testing.assert_close(out.cov.diagonal(dim1=-2, dim2=-1).sqrt(), out.std)
    assert torch.isfinite(out.mean).all() and out.hypotheses.min() >= 1
    # the fingers' thickness the fit used: the model file's unless asked to adapt
    assert out.finger_scale.shape == (2, 3) and (out.finger_scale == 1).all()
    assert out.arrays(1)["finger_scale"].shape == (3,)
    # half-size masks: small hands, kept as they are, on a finer coarse grid than 1/4
    a = out.arrays(1)
    assert a["resampled"].shape == () and a["resampled"] == 1 and a["coarse_grid_scale"] > 0.25
    assert "backward" not in a and out.backward is None  # online: one pass
    # two_finger's two labellings: the frames reported in the other one than the filter's
    assert a["relabelled"].shape == (3,) and a["relabelled"].dtype == bool
    assert not a["relabelled"][0]  # frame 0 sets the labelling


def test_offline_mask_fit_reports_its_passes_and_one_shape():
    """``silhouettes.offline`` (the fit's default): the result files name the backward
    pass's frames, every frame carries one shape (the forward pass's last), and the
    covariance's diagonal is still the reported std."""
    from torchhand.synth import render_masks
    m, x, _ = _data("two_finger", 2, 4, seed=5)
    masks = render_masks(m, x, 120, 160, seed=0, scale=0.5)
    out = fit(masks=masks, model=m, config=FitConfig(save_cov=True))
    a = out.arrays(0)
    assert a["backward"].shape == (4,) and a["backward"].dtype == bool and not a["backward"][-1]
    assert a["relabelled"].shape == (4,) and a["relabelled"].dtype == bool
    sh = out.is_shape
    assert torch.equal(out.mean[:, :, sh], out.mean[:, -1:, sh].expand(-1, 4, -1))
    torch.testing.assert_close(out.cov.diagonal(dim1=-2, dim2=-1).sqrt(), out.std)


def test_filtering_only_the_keypoint_rows_equals_hiding_the_others():
    from torchhand.tracker import ConstrainedEKF, initial_belief
    m, x, kp = _data("five_finger", 3, 6, seed=6)
    vis = torch.ones(kp.shape[:-1], dtype=torch.bool)
    y, v = keypoint_observations(m, kp, vis)
    cfg = FitConfig().keypoints
    L = m.layout
    mean0, cov0 = initial_belief(m, x[:, 0, L.pose].clone(), m.rough_shape(), cfg)
    full = ConstrainedEKF(m, cfg).run(y, mean0, cov0, v)
    sub = ConstrainedEKF(m, cfg, rows=torch.arange(2 * 21)).run(y, mean0, cov0, v)
    torch.testing.assert_close(sub.mean, full.mean, rtol=0, atol=1e-9)
    torch.testing.assert_close(sub.cov, full.cov, rtol=0, atol=1e-9)
    torch.testing.assert_close(sub.log_likelihood, full.log_likelihood, rtol=1e-10, atol=1e-8)
    with pytest.raises(ValueError, match="rows"):
        ConstrainedEKF(m, cfg, rows=torch.tensor([0, 999]))


# ------------------------------------------------------------------- an unknown camera's focal
PP = (159.5, 119.5)


def _pinhole_data(f: float, B: int = 6, T: int = 30):
    """two_finger in the silhouette experiment's view, keypoints through a pinhole of focal
    length f (0: weak perspective) plus 1 px noise."""
    from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
    from torchhand.model import Camera

    m = load_model("two_finger")
    x = synthesize_motion(m, m.rough_shape().expand(B, -1), T, torch.Generator().manual_seed(5),
                          experiment_motion(SilhouetteExperiment()))
    cam = m if f == 0 else m.with_camera(Camera("perspective", focal_px=f, principal_point=PP))
    kp = cam.keypoints_2d(x.reshape(B * T, -1)).reshape(B, T, -1, 2)
    return m, x, kp + torch.randn(kp.shape, generator=torch.Generator().manual_seed(6),
                                  dtype=kp.dtype)


@pytest.mark.parametrize("f_true", [0.0, 250.0])
def test_focal_candidates_keep_the_camera_that_fits_and_its_fit(f_true):
    from torchhand.model import Camera

    m, x, kp = _pinhole_data(f_true)
    cfg = FitConfig(principal_point=PP, focal_candidates_px=(0.0, 250.0))
    out = fit(keypoints=kp, model=m, config=cfg)
    assert out.focal_px.shape == (6,) and (out.focal_px == f_true).sum() >= 5
    # each sequence's result is the fit under the camera it kept, bit for bit
    for f in (0.0, 250.0):
        cam = Camera() if f == 0 else Camera("perspective", focal_px=f, principal_point=PP)
        alone = fit(keypoints=kp, model=m.with_camera(cam), config=FitConfig())
        kept = out.focal_px == f
        assert torch.equal(out.mean[kept], alone.mean[kept])
        assert torch.equal(out.keypoints[kept], alone.keypoints[kept])
    # and does not depend on the batch
    two = fit(keypoints=kp[2:4], model=m, config=cfg)
    assert torch.equal(two.focal_px, out.focal_px[2:4]) and torch.equal(two.mean, out.mean[2:4])
    assert out.arrays(0)["focal_px"].shape == ()


def test_focal_candidates_beat_weak_perspective_on_a_near_camera():
    m, x, kp = _pinhole_data(250.0)
    L = m.layout
    err = lambda o: (o.mean[:, 10:, L.theta] - x[:, 10:, L.theta]).pow(2).mean().sqrt()  # noqa
    weak = fit(keypoints=kp, model=m, config=FitConfig())
    chosen = fit(keypoints=kp, model=m, config=FitConfig(
        principal_point=PP, focal_candidates_px=(0.0, 500.0, 250.0, 180.0)))
    assert err(chosen) < 0.8 * err(weak)


@pytest.mark.parametrize("kw, match", [
    (dict(focal_candidates_px=(0.0, 250.0)), "principal_point"),
    (dict(focal_candidates_px=(-1.0,), principal_point=PP), "focal_candidates_px"),
    (dict(focal_candidates_px=(250.0, 250.0), principal_point=PP), "distinct"),
    (dict(focal_px=-5.0), "focal_px"),
    (dict(principal_point=(1.0, float("inf"))), "principal_point")])
def test_bad_camera_settings_say_which(kw, match):
    with pytest.raises(ValueError, match=match):
        FitConfig(**kw)


def test_focal_candidates_refuse_masks():
    masks = torch.zeros(1, 2, 40, 40, dtype=torch.uint8)
    with pytest.raises(ValueError, match="keypoint input only"):
        fit(masks=masks, config=FitConfig(principal_point=PP, focal_candidates_px=(0.0, 250.0)))


def test_offline_mask_sequences_of_other_lengths_fit_as_alone(tmp_path):
    """A chunk of mask sequences of different lengths: an offline fit's backward pass starts at
    each sequence's own last frame (not at a padded one), so each equals its fit alone."""
    from torchhand.fitting.dataset import fit_chunk
    from torchhand.io.inputs import discover
    from torchhand.synth import render_masks
    m, x, _ = _data("two_finger", 2, 5, seed=5)
    masks = np.asarray(render_masks(m, x, 120, 160, seed=0, scale=0.5), np.uint8)
    np.savez(tmp_path / "long.npz", masks=masks[0])
    np.savez(tmp_path / "short.npz", masks=masks[1, :3])
    cfg = FitConfig(threads=1)
    both = fit_chunk(discover([tmp_path]), cfg)
    assert [r.name for r in both] == ["long", "short"] and all(r.error is None for r in both)
    for r in both:
        alone = fit_chunk(discover([tmp_path / f"{r.name}.npz"]), cfg)[0]
        assert r.arrays["mean"].shape[0] == (5 if r.name == "long" else 3)
        for k in ("mean", "std", "backward", "keypoints"):
            np.testing.assert_array_equal(r.arrays[k], alone.arrays[k], err_msg=k)
