"""Soft silhouettes and scores against the independent OpenCV renderer, finite differences in
float64, and their own batched / chunked / dense forms."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from tests._helpers.tolerances import TOL
from torchhand.core import DTypeError, ShapeError
from torchhand.experiments.paper import USERS
from torchhand.model.hand import load_model
from torchhand.render import (
    prepare_target,
    silhouette_energy,
    silhouette_loss,
    silhouette_scores,
    soft_mask,
    soft_silhouettes,
)
from torchhand.render.soft import dense_sdf, grid_primitives
from torchhand.synth import Motion, synthesize_motion
from torchhand.synth.silhouettes import render_masks

H, W = 240, 320
F64 = torch.float64


@pytest.fixture(scope="module")
def models():
    return {name: load_model(name) for name in ("two_finger", "five_finger")}


def poses(model, seed: int, frames: int = 3, motion: Motion = Motion()) -> torch.Tensor:
    """(1, frames, n) float64 states spread over a synthetic sequence."""
    shape = (torch.tensor(USERS["r13_40"], dtype=F64) if model.name == "two_finger"
             else model.rough_shape())
    x = synthesize_motion(model, shape, 12 * frames, torch.Generator().manual_seed(seed), motion)
    return x[:, ::12]


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a & b).sum((-1, -2)) / (a | b).sum((-1, -2))


# -------------------------------------------------------------------- against OpenCV
@pytest.mark.parametrize("corner", [0.0, 0.2])
@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_soft_mask_converges_to_opencv_mask(models, name, corner):
    m = models[name].with_palm_corner(corner)  # the palm a box, or its corners cut
    x = poses(m, seed=3)
    hard = render_masks(m, x, H, W, seed=0, ragged=False)[0].astype(bool)  # (3, H, W)
    ious = []
    for k in (0.5, 4.0, 64.0):
        soft = soft_silhouettes(m, x, H, W, sharpness=k)[0].numpy()
        ious.append((soft * hard).sum((1, 2)) / (soft + hard - soft * hard).sum((1, 2)))
    assert np.all(np.diff(np.stack(ious), axis=0) > 0)  # soft IoU grows with the sharpness
    assert ious[-1].min() >= 0.99
    sharp = soft_silhouettes(m, x, H, W, sharpness=64.0)[0].numpy() > 0.5
    assert iou(sharp, hard).min() >= 0.99


def test_palm_facing_camera_degenerate_box_matches_opencv(models):
    """Palm normal along the view axis: the thickness edge projects to zero."""
    m = models["two_finger"]
    still = Motion(rotation_deg=(0.0, 0.0, 0.0), wrist_drift_px=0.0)
    x = poses(m, seed=5, frames=2, motion=still)
    pr = grid_primitives(m, x, 1.0, None)
    assert pr.gen[:, 2].abs().max() < 1e-9
    hard = render_masks(m, x, H, W, seed=0, ragged=False)[0].astype(bool)
    assert iou(soft_silhouettes(m, x, H, W, sharpness=64.0)[0].numpy() > 0.5, hard).min() >= 0.99


def test_coarse_grid_matches_opencv_at_that_scale(models):
    m = models["two_finger"]
    x = poses(m, seed=1, frames=2)
    hard = render_masks(m, x, 60, 80, seed=0, ragged=False, scale=0.25)[0].astype(bool)
    soft = soft_silhouettes(m, x, 60, 80, sharpness=64.0, scale=0.25)[0].numpy() > 0.5
    assert iou(soft, hard).min() >= 0.96  # ~400 px masks: a pixel of edge is ~1/4 %


# -------------------------------------------------------------------- self-consistency
@pytest.mark.parametrize("corner", [0.0, 0.2])
def test_tiled_equals_dense_and_chunks_do_not_matter(models, corner):
    m = models["five_finger"].with_palm_corner(corner)
    x = poses(m, seed=2).expand(2, -1, -1).clone()
    x[1, :, 0] += 37.0  # second sequence elsewhere
    for k in (1.0, 8.0):
        dense = soft_mask(dense_sdf(grid_primitives(m, x, 0.5, None), 100, 150), k)
        tiled = soft_silhouettes(m, x, 100, 150, sharpness=k, scale=0.5)
        chunked = soft_silhouettes(m, x, 100, 150, sharpness=k, scale=0.5, chunk=1)
        torch.testing.assert_close(tiled.reshape(-1, 100, 150), dense, **TOL[F64])
        torch.testing.assert_close(chunked, tiled, **TOL[F64])  # GEMM blocking: round-off
    target = torch.from_numpy(render_masks(m, x[:, :1], 100, 150, seed=1, scale=0.5)[:, 0])
    e1 = silhouette_energy(m, x, target, scale=0.5, chunk=1)
    e = silhouette_energy(m, x, target, scale=0.5)
    torch.testing.assert_close(e, e1, **TOL[F64])


def test_energy_matches_dense_formula(models):
    """The culled, fused score equals the energy written out on full images."""
    m = models["two_finger"]
    x = poses(m, seed=4)
    tau, k = 3.0, 2.0
    mask = render_masks(m, x[:, :1], 120, 160, seed=2, scale=0.5)[:, 0]
    sdf = dense_sdf(grid_primitives(m, x, 0.5, None), 120, 160)  # (3, H, W)
    soft = soft_mask(sdf, k)
    t = torch.from_numpy(mask).to(F64)
    dt = cv2.distanceTransform((1 - mask[0]).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    dt = torch.from_numpy(np.minimum(dt, tau) / tau).to(F64)
    inter = (soft * t).sum((1, 2))
    iou_ = inter / (soft.sum((1, 2)) + t.sum() - inter)
    dist = (soft * dt).sum((1, 2)) + (t * sdf.clamp(0, tau) / tau).sum((1, 2))
    want = 1 - iou_ + dist / t.sum()
    got = silhouette_energy(m, x, torch.from_numpy(mask), scale=0.5, sharpness=k, truncation=tau)
    torch.testing.assert_close(got[0], want, **TOL[F64])


def test_batched_equals_one_at_a_time(models):
    m = models["two_finger"]
    x = torch.cat([poses(m, seed=6), poses(m, seed=7)])  # (2, 3, n)
    target = torch.from_numpy(render_masks(m, x[:, :1], 120, 160, seed=3, scale=0.5)[:, 0])
    e = silhouette_energy(m, x, target, scale=0.5)
    sil = soft_silhouettes(m, x, 120, 160, scale=0.5)
    for b in range(2):
        for i in range(3):
            one = x[b:b + 1, i:i + 1]
            torch.testing.assert_close(e[b, i], silhouette_energy(m, one, target[b:b + 1],
                                                                  scale=0.5)[0, 0], **TOL[F64])
            torch.testing.assert_close(sil[b, i], soft_silhouettes(m, one, 120, 160,
                                                                   scale=0.5)[0, 0], **TOL[F64])


def test_origin_is_a_crop(models):
    m = models["two_finger"]
    x = poses(m, seed=8, frames=1)
    o = torch.tensor([[24.0, 40.0]], dtype=F64)
    moved = x.clone()
    moved[..., m.layout.t] -= o
    torch.testing.assert_close(soft_silhouettes(m, x, 96, 128, scale=0.5, origin=o),
                               soft_silhouettes(m, moved, 96, 128, scale=0.5), **TOL[F64])


# -------------------------------------------------------------------- gradients
@pytest.mark.parametrize("corner", [0.0, 0.2])
def test_loss_gradient_matches_finite_differences(models, corner):
    m = models["two_finger"].with_palm_corner(corner)
    L = m.layout
    x = poses(m, seed=9, frames=1)  # (1, 1, n), the palm turned so its thickness shows
    target = torch.from_numpy(render_masks(m, x, 120, 160, seed=4, scale=0.5)[:, 0])
    tgt = prepare_target(target, 3.0, F64)
    x = x.clone()
    x[..., L.theta] += 0.05  # off the truth: the loss has a slope
    x[..., L.r] += 2.0
    x[..., L.palm] += torch.tensor([3.0, -2.0, 2.0], dtype=F64)
    names = ["tx", "q1", "q3", "theta10", "theta11", "theta12", "theta21", "theta23", "r11",
             "r21", "r22", "r23", "rw", "rh", "rd"]
    idx = L.indices(names)

    def loss(v):
        return silhouette_loss(m, v, tgt, scale=0.5, sharpness=1.0)

    xg = x.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(loss(xg), xg)
    h = 1e-7  # small: a pixel crossing a kink (min of parts, clamps) within ±h is unlikely
    fd = []
    for i in idx:
        e = torch.zeros_like(x)
        e[..., i] = h
        fd.append((loss(x + e) - loss(x - e)) / (2 * h))
    fd = torch.stack(fd)
    assert (fd.abs() > 1e-4).all()  # every parameter moves the loss
    torch.testing.assert_close(grad[0, 0, idx], fd, rtol=1e-5, atol=1e-8)


# -------------------------------------------------------------------- ranking
@pytest.mark.parametrize("hidden", [False, True])
def test_scores_rank_the_true_pose_first_on_a_ragged_mask(models, hidden):
    """Against a ragged mask (finger 2 optionally hidden), the truth beats every one-parameter
    perturbation of the visible parts that changes the clean silhouette by >= 20 grid px."""
    m = models["two_finger"]
    L = m.layout
    x = poses(m, seed=10, frames=1)
    target = render_masks(m, x, 120, 160, seed=5, scale=0.5,
                          hide=np.array([[1 if hidden else -1]]))[:, 0]
    steps = {"tx": 3.0, "ty": 3.0, "q1": 0.05, "q3": 0.05, "theta10": 0.15, "theta11": 0.15,
             "theta12": 0.15, "theta13": 0.15, "r11": 5.0, "r12": 5.0, "r13": 5.0, "rw": 5.0,
             "rh": 5.0, "rd": 5.0}
    if not hidden:
        steps.update({"theta21": 0.15, "theta22": 0.15, "r21": 5.0, "r22": 5.0})
    d = torch.zeros(2 * len(steps), m.n, dtype=F64)
    for j, (name, step) in enumerate(steps.items()):
        d[2 * j, L.index(name)], d[2 * j + 1, L.index(name)] = step, -step
    cands = torch.cat([x, x + d[None]], 1)  # (1, 1 + P, n)
    clean = render_masks(m, cands, 120, 160, seed=0, ragged=False, scale=0.5)[0].astype(bool)
    visible = (clean[1:] ^ clean[0]).sum((1, 2)) >= 20
    assert visible.sum() >= len(steps)  # most perturbations do show
    s = silhouette_scores(m, cands, torch.from_numpy(target), scale=0.5)
    assert s.shape == (1, 1 + len(d)) and not s.requires_grad
    assert s[0, 0] > s[0, 1:][torch.from_numpy(visible)].max()


# -------------------------------------------------------------------- bad input
def test_bad_inputs_give_clear_errors(models):
    m = models["two_finger"]
    x = poses(m, seed=0, frames=1)
    tgt = torch.zeros(1, 16, 16)
    with pytest.raises(ShapeError, match=r"(?s)x: expected \(B, N, n\), got \(1, 1, 30\).*n = 31"):
        soft_silhouettes(m, x[..., :-1], 16, 16)
    with pytest.raises(ShapeError, match=r"x: expected"):
        soft_silhouettes(m, x[0], 16, 16)
    with pytest.raises(DTypeError, match="x: expected float32 or float64"):
        soft_silhouettes(m, x.long(), 16, 16)
    with pytest.raises(ValueError, match="sharpness: expected a positive"):
        soft_silhouettes(m, x, 16, 16, sharpness=0.0)
    with pytest.raises(ValueError, match="scale: expected a positive"):
        soft_silhouettes(m, x, 16, 16, scale=-1.0)
    with pytest.raises(ValueError, match="height: expected a positive int"):
        soft_silhouettes(m, x, 0, 16)
    with pytest.raises(ValueError, match="chunk: expected a positive int"):
        soft_silhouettes(m, x, 16, 16, chunk=0)
    with pytest.raises(ShapeError, match="origin: expected"):
        soft_silhouettes(m, x, 16, 16, origin=torch.zeros(2))
    with pytest.raises(ShapeError, match=r"target: expected \(B, H, W\)"):
        silhouette_scores(m, x, tgt[0])
    with pytest.raises(ValueError, match="target: expected B = 1 masks"):
        silhouette_scores(m, x, tgt.expand(2, -1, -1))
    with pytest.raises(ValueError, match="target: prepared as torch.float32"):
        silhouette_scores(m, x, prepare_target(tgt))
    with pytest.raises(ValueError, match="truncation: expected a positive"):
        prepare_target(tgt, truncation=0.0)
