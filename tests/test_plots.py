"""Pictures of a sequence: skeleton edges, parameter panels, overlays, strip, video, report."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from torchhand.model.hand import load_model
from torchhand.plots import (eval_report, overlay_frames, plot_calibration, plot_parameters,
                             plot_sequence, skeleton_edges, write_strip, write_video)
from torchhand.synth.sequences import synthesize

T = 12


@pytest.fixture(scope="module")
def model():
    return load_model("two_finger")


@pytest.fixture(scope="module")
def fake(model):
    """A result dict shaped like a result file, plus matching synthetic truth."""
    x = synthesize(model, model.rough_shape(), T, seed=3).x[0]  # (T, n)
    kp = model.keypoints_2d(x).detach().numpy()  # (T, K, 2)
    names = np.array(model.layout.names)
    rng = np.random.default_rng(0)
    mean = x.numpy() + rng.normal(0, 0.01, x.shape)
    result = {
        "mean": mean, "std": np.abs(rng.normal(0.02, 0.01, x.shape)), "names": names,
        "is_shape": np.array([n.startswith("r") for n in names]),
        "keypoints": kp, "keypoint_names": np.array(model.keypoint_names),
        "hypotheses": np.ones(T, np.int32), "flags": np.zeros(T, np.uint8),
        "model": np.array(model.name),
    }
    truth = {"truth_mean": x.numpy(), "truth_names": names,
             "truth_keypoints": kp + rng.normal(0, 1.0, kp.shape)}
    return result, truth


def _read(path) -> np.ndarray:
    img = cv2.imread(str(path))
    assert img is not None, f"{path} does not open"
    return img


def _nonblank(img: np.ndarray) -> bool:
    return img.std() > 5


def test_skeleton_edges_cover_and_connect(model):
    edges = skeleton_edges(model)
    K = len(model.keypoint_names)
    assert len(edges) == K - 1  # a tree over all keypoints
    assert {i for e in edges for i in e} == set(range(K))
    reach, frontier = {model.keypoint_names.index(model.spec.wrist_keypoint)}, True
    while frontier:
        new = {b for a, b in edges if a in reach} | {a for a, b in edges if b in reach}
        frontier = bool(new - reach)
        reach |= new
    assert reach == set(range(K))
    tip = model.keypoint_names.index(model.spec.fingers[0].keypoints[-1])
    assert any(b == tip for _, b in edges)


def test_plot_parameters(fake, tmp_path, model):
    result, truth = fake
    p = plot_parameters(result, tmp_path / "sub" / "p.png", truth=truth, title="t")
    img = _read(p)
    assert _nonblank(img)
    # default: 9 shape parameters + 8 joint angles = 17 panels in 4 columns, 5 rows
    h, w = img.shape[:2]
    assert w > 1000 and h > 1000
    assert not list((tmp_path / "sub").glob(".*"))  # no temporary left behind
    p2 = plot_parameters(result, tmp_path / "few.png", names=["theta13", "r13"])
    assert _read(p2).shape[1] < w
    with pytest.raises(ValueError, match="nope"):
        plot_parameters(result, tmp_path / "bad.png", names=["nope"])


def test_overlay_draws_skeleton(fake, model):
    result, truth = fake
    kp = result["keypoints"]
    edges = skeleton_edges(model)
    H, W = 300, 340
    masks = np.zeros((T, H, W), np.uint8)
    masks[:, 100:200, 100:200] = 1
    frames = overlay_frames(masks, kp, edges, truth_keypoints=truth["truth_keypoints"])
    assert frames.shape == (T, H, W, 3) and frames.dtype == np.uint8
    bg = np.array([0, 0, 0])
    for t in (0, T - 1):
        for k in range(kp.shape[1]):
            x, y = np.round(kp[t, k]).astype(int)
            if 0 <= x < W and 0 <= y < H:
                assert (frames[t, y, x] != bg).any()
                assert frames[t, y, x].tolist() != [110, 110, 110]  # not the silhouette grey
    # a corner far from the hand is untouched background
    assert (frames[:, :5, :5] == 0).all()


def test_overlay_without_masks_skips_nan(fake, model):
    kp = fake[0]["keypoints"].copy()
    kp[0, 3] = np.nan
    f = overlay_frames(None, kp, skeleton_edges(model))
    H, W = f.shape[1:3]
    assert H > np.nanmax(kp[..., 1]) and W > np.nanmax(kp[..., 0])
    assert f.any()
    f2 = overlay_frames(None, kp, skeleton_edges(model), size=(50, 60))
    assert f2.shape == (T, 50, 60, 3)
    empty = overlay_frames(None, np.full((2, 3, 2), np.nan), [(0, 1)])
    assert empty.shape[0] == 2 and not empty.any()


def test_write_strip(fake, model, tmp_path):
    frames = overlay_frames(None, fake[0]["keypoints"], skeleton_edges(model), size=(120, 100))
    p = write_strip(frames, tmp_path / "s.png", n=4)
    img = _read(p)
    assert img.shape[0] == 120 and img.shape[1] == 4 * 100 + 3 * 4
    assert _nonblank(img)


def test_write_video(fake, model, tmp_path):
    frames = overlay_frames(None, fake[0]["keypoints"], skeleton_edges(model), size=(121, 99))
    try:
        p = write_video(frames, tmp_path / "v.mp4", fps=10)
    except OSError as e:
        pytest.skip(f"no mp4v writer in this OpenCV build: {e}")
    cap = cv2.VideoCapture(str(p))
    try:
        assert cap.isOpened()
        n = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            n += 1
            assert img.shape[:2] == (122, 100)  # padded to even sides
    finally:
        cap.release()
    assert n == T
    assert not list(tmp_path.glob(".*"))


def test_plot_sequence_png_and_mp4(fake, tmp_path):
    result, truth = fake
    rp = tmp_path / "seq_0000.npz"
    np.savez(rp, **result)
    paths = plot_sequence(rp, tmp_path / "out" / "seq.png", truth=truth)
    assert [p.name for p in paths] == ["seq_params.png", "seq.png"]
    for p in paths:
        assert _nonblank(_read(p))
    try:
        paths = plot_sequence(rp, tmp_path / "seq.mp4", masks=np.ones((T, 300, 320), np.uint8))
    except OSError as e:
        pytest.skip(f"no mp4v writer in this OpenCV build: {e}")
    assert [p.name for p in paths] == ["seq_params.png", "seq.mp4"]
    assert all(p.exists() for p in paths)
    with pytest.raises(ValueError, match="png or .mp4"):
        plot_sequence(rp, tmp_path / "seq.gif")


def test_eval_report(tmp_path):
    rng = np.random.default_rng(1)
    errors = {"joint error (deg)": np.abs(rng.normal(0, 5, 200)),
              "|r13 error| (px)": np.append(np.abs(rng.normal(0, 2, 50)), np.nan),
              "keypoint error (px)": np.abs(rng.normal(0, 3, (10, 9)))}
    p = eval_report(errors, tmp_path / "e.png", title="eval")
    img = _read(p)
    assert _nonblank(img) and img.shape[1] > img.shape[0]


def test_plot_calibration(tmp_path):
    k = (0.5, 1.0, 2.0, 3.0)
    p = plot_calibration({"reported": (k, (0.4, 0.7, 0.96, 1.0)),
                          "filter's own": (k, (0.3, 0.5, 0.8, 0.9))}, tmp_path / "c.png",
                         title="joints")
    assert _nonblank(_read(p))
    with pytest.raises(ValueError, match="at least one"):
        plot_calibration({}, tmp_path / "d.png")
    with pytest.raises(ValueError, match="as many fractions"):
        plot_calibration({"x": (k, (0.5,))}, tmp_path / "d.png")
    assert not (tmp_path / "d.png").exists()


def test_each_parameter_panel_names_its_unit():
    from torchhand.plots import _unit

    assert _unit("theta13") == ("deg", pytest.approx(180 / np.pi))
    assert _unit("r13")[0] == "px" and _unit("rw")[0] == "px"
    assert _unit("rc") == ("fraction", 1.0)  # the palm's corner cut is no length


def test_a_mask_fit_is_drawn_against_the_truth_in_the_labelling_it_is_scored_in(
        fake, tmp_path, monkeypatch, model):
    """A silhouette fit of two_finger in the other labelling of its fingers: the panels'
    truth is the mirrored one (as ``torchhand eval`` scores it), and the title says so."""
    import torch

    import torchhand.plots as P
    from torchhand.model.symmetry import mirror_symmetry
    result, truth = fake
    sym = mirror_symmetry(model)
    x = torch.from_numpy(truth["truth_mean"])
    mirrored = dict(result, mean=sym.apply(x).numpy(), resampled=np.array(1.0),
                    keypoints=model.keypoints_2d(sym.apply(x)).numpy())
    rp = tmp_path / "seq_0001.npz"
    np.savez(rp, **mirrored)
    seen = {}
    monkeypatch.setattr(P, "plot_parameters",
                        lambda res, out, truth=None, title="": seen.update(truth=truth,
                                                                          title=title))
    P.plot_sequence(rp, tmp_path / "seq.png", truth=truth)
    np.testing.assert_allclose(seen["truth"]["truth_mean"], sym.apply(x).numpy(), atol=1e-12)
    assert "other labelling" in seen["title"]
    np.savez(rp, **dict(result, resampled=np.array(1.0)))  # in the labelling drawn
    P.plot_sequence(rp, tmp_path / "seq.png", truth=truth)
    assert seen["truth"]["truth_mean"] is truth["truth_mean"]
    assert "other labelling" not in seen["title"]
