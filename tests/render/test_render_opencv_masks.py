"""The OpenCV test-data renderer: ragged edges stay within a pixel, hide removes one finger."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from torchhand.experiments.paper import USERS
from torchhand.model.hand import load_model
from torchhand.render.primitives import project_primitives
from torchhand.render.soft import _apply, _capsule_frames, _capsule_sdf, dense_sdf
from torchhand.synth import synthesize_motion
from torchhand.synth.silhouettes import pick_occlusions, render_masks

H, W = 240, 320
CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@pytest.fixture(scope="module")
def scene():
    m = load_model("two_finger")
    x = synthesize_motion(m, torch.tensor(USERS["r13_35"], dtype=torch.float64), 30,
                          torch.Generator().manual_seed(2))[:, ::10]  # (1, 3, n)
    return m, x


def test_ragged_differs_from_clean_only_within_one_pixel_of_the_edge(scene):
    m, x = scene
    clean = render_masks(m, x, H, W, seed=0, ragged=False)
    rag = render_masks(m, x, H, W, seed=7)
    np.testing.assert_array_equal(rag, render_masks(m, x, H, W, seed=7))  # seeded
    assert (rag != render_masks(m, x, H, W, seed=8)).any()
    for c, r in zip(clean.reshape(-1, H, W), rag.reshape(-1, H, W)):
        band = cv2.dilate(c, CROSS) != cv2.erode(c, CROSS)  # the pixels ±1 px of the edge
        assert not (r != c)[~band].any()
        changed = (r != c).sum()
        assert 0.2 * band.sum() < changed < 0.8 * band.sum()  # grown here, shrunk there
        assert (r > c).any() and (r < c).any()


def test_hide_removes_exactly_that_finger(scene):
    m, x = scene
    full = render_masks(m, x, H, W, seed=0, ragged=False)[0].astype(bool)
    hide = np.array([[0, 1, -1]])
    hidden = render_masks(m, x, H, W, seed=0, ragged=False, hide=hide)[0].astype(bool)
    np.testing.assert_array_equal(hidden[2], full[2])
    # judged by the soft rasteriser's exact distances (an independent implementation)
    pr = project_primitives(m, x[0])
    ys, xs = np.mgrid[0:H, 0:W]
    pts = torch.tensor(np.stack([np.ones(H * W), xs.ravel(), ys.ravel()]), dtype=torch.float64)
    Fc, half = _capsule_frames(pr)
    caps = _capsule_sdf(_apply(Fc, pts), half, pr.radius).numpy().reshape(3, -1, H, W)
    for t, f in ((0, 0), (1, 1)):
        mine = pr.finger.numpy() == f
        rest = type(pr)(pr.a[t:t + 1, ~mine], pr.b[t:t + 1, ~mine], pr.radius[t:t + 1, ~mine],
                        pr.centre[t:t + 1], pr.gen[t:t + 1], pr.finger[~mine])
        own, others = caps[t, mine].min(0), dense_sdf(rest, H, W)[0].numpy()
        removed = full[t] & ~hidden[t]
        assert not (hidden[t] & ~full[t]).any()
        assert removed.sum() > 100
        assert (own[removed] < 1.0).all()  # removed pixels belong to the finger,
        assert not hidden[t][(own < -1.0) & (others > 1.0)].any()  # all of it goes,
        assert hidden[t][others < -1.0].all()  # and the other parts stay


def test_pick_occlusions_is_seeded_and_picks_distinct_frames():
    hide = pick_occlusions(4, 20, 2, per_sequence=3, seed=11)
    np.testing.assert_array_equal(hide, pick_occlusions(4, 20, 2, per_sequence=3, seed=11))
    assert hide.shape == (4, 20) and hide.dtype == np.int64
    assert ((hide >= 0).sum(1) == 3).all()
    assert set(np.unique(hide)) <= {-1, 0, 1}
    with pytest.raises(ValueError, match="per_sequence: expected 0..T"):
        pick_occlusions(4, 2, 2, per_sequence=3, seed=0)


def test_render_masks_bad_input(scene):
    m, x = scene
    with pytest.raises(ValueError, match=r"hide: expected a \(B, T\) = \(1, 3\) int array"):
        render_masks(m, x, 32, 32, seed=0, hide=np.zeros((3, 1), int))
    with pytest.raises(ValueError, match=r"hide: finger indices must be in \[-1, 1\]"):
        render_masks(m, x, 32, 32, seed=0, hide=np.array([[0, 2, -1]]))
    with pytest.raises(ValueError, match=r"x: expected a \(B, T, n = 31\) tensor"):
        render_masks(m, x[0], 32, 32, seed=0)
