"""Signed distance to the silhouette boundary: against a disc's exact distance, and the
windowed maps against the whole-image ones."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchhand.features.distance import SignedDistance
from torchhand.model import load_model
from torchhand.synth import Motion, render_masks, synthesize_motion


def _disc(H=120, W=160, c=(70.3, 55.8), R=30.0):
    yy, xx = np.mgrid[:H, :W]
    return ((xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= R * R).astype(np.uint8)


@pytest.mark.parametrize("margin", [None, 24])
def test_a_disc_gives_its_exact_signed_distance_and_normal(margin):
    c, R = np.array([70.3, 55.8]), 30.0
    sd = SignedDistance(torch.from_numpy(_disc(c=tuple(c), R=R))[None], torch.float64,
                        smooth_sigma=0.0, margin=margin)
    g = torch.Generator().manual_seed(0)
    ang = 2 * math.pi * torch.rand(200, generator=g, dtype=torch.float64)
    rad = R + 20 * (torch.rand(200, generator=g, dtype=torch.float64) - 0.5)  # ±10 px
    p = torch.stack([c[0] + rad * torch.cos(ang), c[1] + rad * torch.sin(ang)], -1)[None]
    d, grad, ok = sd.sample(p)
    assert ok.all()
    torch.testing.assert_close(d[0], rad - R, rtol=0, atol=0.75)
    normal = torch.stack([torch.cos(ang), torch.sin(ang)], -1)
    cos = (grad[0] * normal).sum(-1)  # a pixel grid's distance map: kinked near the boundary
    assert cos.median() > 0.97 and cos.min() > 0.85


def test_the_window_equals_the_whole_image_near_the_silhouette():
    model = load_model("two_finger")
    x = synthesize_motion(model, model.rough_shape().expand(4, -1), 3,
                          torch.Generator().manual_seed(2),
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = render_masks(model, x, 240, 320, seed=1)[:, -1]  # ragged, hands of any size
    masks[1, :, :] = 0
    masks[1, 200:, 250:] = 1  # a blob cut by the image's corner
    masks[2] = 0  # blank
    full = SignedDistance(torch.from_numpy(masks), margin=None)
    win = SignedDistance(torch.from_numpy(masks), margin=24)
    assert win.maps.numel() < 0.8 * full.maps.numel(), win.maps.shape
    g = torch.Generator().manual_seed(3)
    p = torch.rand(4, 4000, 2, generator=g) * torch.tensor([319.0, 239.0])
    d0, g0, ok0 = full.sample(p)
    d1, g1, ok1 = win.sample(p)
    assert torch.equal(ok0, ok1) and not ok0[2].any()
    near = ok0 & (d0.abs() < 22)  # margin - 2
    assert near.sum() > 1000
    # equal maps near the silhouette, sampled at the same positions: the same bits
    assert torch.equal(d1[near], d0[near]) and torch.equal(g1[near], g0[near])
    assert (d1[ok0 & ~near].abs() >= 21).all()  # beyond: still far (margin - 3)


def test_bad_margin_is_named():
    with pytest.raises(ValueError, match="margin"):
        SignedDistance(torch.zeros(1, 8, 8), margin=2)


def test_a_reused_workspace_gives_the_same_maps():
    """Maps built in an earlier one's workspace (its old values overwritten, by a blank and an
    all-ones mask too) equal fresh ones bit for bit; a workspace too small is replaced, one
    large enough is reused."""
    model = load_model("two_finger")
    x = synthesize_motion(model, model.rough_shape().expand(3, -1), 2,
                          torch.Generator().manual_seed(4),
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=2))  # (3, 2, H, W)
    a = masks[:, 0].clone()
    a[2] = 1  # an all-ones mask: the window is the whole image
    first = SignedDistance(a, margin=24, workspace=torch.empty(5))
    assert first.workspace.numel() == first.maps.numel() == 3 * 3 * 240 * 320
    b = masks[:, 1].clone()
    b[0] = 0  # where a hand's maps were: blank, then all ones
    b[1] = 1
    for m in (b, masks[:2, 1]):
        again = SignedDistance(m, margin=24, workspace=first.workspace)
        assert again.workspace is first.workspace
        fresh = SignedDistance(m, margin=24)
        assert torch.equal(again.maps, fresh.maps) and torch.equal(again.empty, fresh.empty)
        assert torch.equal(again.offset, fresh.offset)
    assert SignedDistance(b, torch.float64, workspace=first.workspace).maps.dtype \
        == torch.float64


def test_samples_are_bilinear_and_do_not_depend_on_the_batch():
    """Bilinear with pixel centres at integer coordinates, clamped at the window's border (as
    ``grid_sample`` with border padding, in float64), and a mask's samples are the same bits
    in any batch, whose silhouettes set the shared window's size."""
    import torch.nn.functional as Fn

    model = load_model("two_finger")
    x = synthesize_motion(model, model.rough_shape().expand(3, -1), 2,
                          torch.Generator().manual_seed(5),
                          Motion(scale=0.8, wrist=(160.0, 215.0)))
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=2)[:, -1])
    masks[2] = 0
    masks[2, 20:200, 10:300] = 1  # a large silhouette: a larger window for any batch with it
    g = torch.Generator().manual_seed(6)
    p = torch.rand(3, 3000, 2, generator=g, dtype=torch.float64) * torch.tensor([330.0, 250.0])
    p = p - 5  # some off the image and the window: clamped to the border
    for dtype in (torch.float32, torch.float64):
        sd = SignedDistance(masks, dtype, margin=18)
        d, grad, ok = sd.sample(p)
        h, w = sd.maps.shape[-2:]
        q = p - sd.offset[:, None]
        grid = torch.stack([(2 * q[..., 0] + 1) / w - 1, (2 * q[..., 1] + 1) / h - 1], -1)
        ref = Fn.grid_sample(sd.maps.double(), grid[:, None], mode="bilinear",
                             padding_mode="border", align_corners=False)[:, :, 0]
        torch.testing.assert_close(d, ref[:, 0], rtol=0, atol=1e-12)
        torch.testing.assert_close(grad, ref[:, 1:].mT, rtol=0, atol=1e-12)
        for rows in ([0], [1], [0, 1], [1, 0]):
            alone = SignedDistance(masks[rows], dtype, margin=18)
            assert alone.maps.shape[-2:] != (h, w)  # another window size
            da, ga, oka = alone.sample(p[rows])
            assert torch.equal(oka, ok[rows])
            near = oka & (da.abs() < 15)  # margin - 3
            assert near.sum() > 100
            assert torch.equal(da[near], d[rows][near]) and torch.equal(ga[near],
                                                                         grad[rows][near])
