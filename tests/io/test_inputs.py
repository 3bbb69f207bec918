"""Input discovery and loading: every input kind, data-set folders and one-line errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from torchhand.io.inputs import InputError, Sequence, SequenceSource, discover, load_sequence

H, W = 48, 64


def _disc_mask(cx: int, cy: int = 24, r: int = 10) -> np.ndarray:
    """(H, W) uint8 {0, 1} filled disc."""
    m = np.zeros((H, W), np.uint8)
    cv2.circle(m, (cx, cy), r, 1, -1)
    return m


def _write_pngs(folder: Path, masks: list[np.ndarray], scale: int = 255,
                names: list[str] | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, m in enumerate(masks):
        name = names[i] if names else f"frame{i}.png"
        assert cv2.imwrite(str(folder / name), (m * scale).astype(np.uint8))


def _write_video(path: Path, masks: list[np.ndarray]) -> Path:
    """Writes masks as a real video; mp4v .mp4, or MJPG .avi where this build lacks mp4v."""
    for suffix, codec in ((".mp4", "mp4v"), (".avi", "MJPG")):
        p = path.with_suffix(suffix)
        w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*codec), 10, (W, H), isColor=True)
        if w.isOpened():
            for m in masks:
                w.write(cv2.cvtColor(m * 255, cv2.COLOR_GRAY2BGR))
            w.release()
            return p
        w.release()
    pytest.skip("no usable video codec in this OpenCV build")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.logical_and(a, b).sum() / np.logical_or(a, b).sum())


def _error(fn, *args) -> str:
    with pytest.raises(InputError) as info:
        fn(*args)
    msg = str(info.value)
    assert "\n" not in msg and msg
    return msg


# ---------------------------------------------------------------- each kind loads


def test_video_roundtrip(tmp_path):
    truth = [_disc_mask(15 + 6 * i) for i in range(6)]
    p = _write_video(tmp_path / "clip", truth)
    seq = load_sequence(p)
    assert isinstance(seq, Sequence) and seq.name == "clip" and seq.source == str(p)
    assert seq.masks.shape == (6, H, W) and seq.masks.dtype == np.uint8 and seq.T == 6
    assert set(np.unique(seq.masks)) <= {0, 1}
    assert seq.keypoints is None and seq.visible is None
    for got, want in zip(seq.masks, truth):  # lossy codec: compare overlap, not pixels
        assert _iou(got, want) >= 0.95


def test_png_folder_natural_order_and_formats(tmp_path):
    # frame2 must come before frame10: the disc moves right with the frame number
    names = [f"frame{i}.png" for i in (10, 2, 1)]
    masks = [_disc_mask(10 + 3 * i) for i in (10, 2, 1)]
    _write_pngs(tmp_path / "hand", masks, names=names)
    (tmp_path / "hand" / "notes.txt").write_text("not a frame")
    (tmp_path / "hand" / ".hidden.png").write_bytes(b"junk")
    seq = load_sequence(tmp_path / "hand")
    assert seq.name == "hand" and seq.masks.shape == (3, H, W) and seq.masks.dtype == np.uint8
    for got, i in zip(seq.masks, (1, 2, 10)):
        np.testing.assert_array_equal(got, _disc_mask(10 + 3 * i))


@pytest.mark.parametrize("kind", ["binary01", "rgba_alpha", "bgr", "uint16"])
def test_png_encodings(tmp_path, kind):
    m = _disc_mask(30)
    if kind == "binary01":
        img = m
    elif kind == "rgba_alpha":  # colour is noise, the alpha channel is the silhouette
        img = np.dstack([np.full_like(m, 200)] * 3 + [m * 255])
    elif kind == "bgr":
        img = np.dstack([m * 255] * 3)
    else:
        img = m.astype(np.uint16) * 40000
    (tmp_path / "f").mkdir()
    assert cv2.imwrite(str(tmp_path / "f" / "0.png"), img)
    seq = load_sequence(tmp_path / "f")
    np.testing.assert_array_equal(seq.masks[0], m)


def test_npz_keypoints_only_nan_invisible_extra_ignored(tmp_path):
    kp = np.arange(4 * 3 * 2, dtype=np.float32).reshape(4, 3, 2)
    kp[1, 2] = np.nan
    np.savez(tmp_path / "kp.npz", keypoints=kp, truth_mean=np.zeros((4, 5)),
             truth_names=np.array(list("abcde")))
    seq = load_sequence(tmp_path / "kp.npz")
    assert seq.name == "kp" and seq.masks is None and seq.T == 4
    assert seq.keypoints.dtype == np.float64 and seq.keypoints.shape == (4, 3, 2)
    assert np.isnan(seq.keypoints[1, 2]).all()
    want = np.ones((4, 3), bool)
    want[1, 2] = False
    assert seq.visible.dtype == np.bool_
    np.testing.assert_array_equal(seq.visible, want)


def test_npz_masks_and_keypoints_with_visible(tmp_path):
    masks = np.stack([_disc_mask(20), _disc_mask(40)]).astype(bool)
    kp = np.zeros((2, 2, 2))
    kp[0, 1] = np.nan
    vis = np.array([[1, 1], [0, 1]], np.int64)
    np.savez_compressed(tmp_path / "both.npz", masks=masks, keypoints=kp, visible=vis)
    seq = load_sequence(tmp_path / "both.npz")
    assert seq.masks.dtype == np.uint8 and seq.masks.shape == (2, H, W)
    np.testing.assert_array_equal(seq.masks, masks.astype(np.uint8))
    np.testing.assert_array_equal(seq.visible, [[True, False], [False, True]])
    # integer masks are binarised > 0
    np.savez(tmp_path / "m.npz", masks=masks.astype(np.uint8) * 7)
    np.testing.assert_array_equal(load_sequence(tmp_path / "m.npz").masks, masks)


def test_npz_soft_and_grey_masks_are_the_hand_above_half(tmp_path):
    """An anti-aliased mask, saved as uint8 grey levels 0-255 or as floats in [0, 1], is the
    hand where above half (> 127, > 0.5); floats outside [0, 1] are refused."""
    grey = np.zeros((2, H, W), np.uint8)
    for t, cx in enumerate((20, 40)):
        cv2.circle(grey[t], (cx, 24), 10, 255, -1, cv2.LINE_AA)
    assert len(np.unique(grey)) > 4
    want = (grey > 127).astype(np.uint8)
    np.savez(tmp_path / "g.npz", masks=grey)
    np.testing.assert_array_equal(load_sequence(tmp_path / "g.npz").masks, want)
    np.savez(tmp_path / "f.npz", masks=grey.astype(np.float32) / 255)
    np.testing.assert_array_equal(load_sequence(tmp_path / "f.npz").masks, want)
    np.savez(tmp_path / "b.npz", masks=grey.astype(np.float64))  # 0-255 floats
    msg = _error(load_sequence, tmp_path / "b.npz")
    assert "b.npz" in msg and "expected float values in [0, 1]" in msg and "to 255)" in msg


# ---------------------------------------------------------------- data-set folders


def test_dataset_folder_discovery(tmp_path):
    ds = tmp_path / "ds"
    ds.mkdir()
    np.savez(ds / "b_seq.npz", keypoints=np.zeros((3, 2, 2)))
    _write_pngs(ds / "a_seq", [_disc_mask(20)] * 2)
    video = _write_video(ds / "c_seq", [_disc_mask(20)] * 3)
    for junk in ("summary.json", "dataset.json", "config.yaml", "README"):
        (ds / junk).write_text("{}")
    (ds / "d_seq.npz.tmp").write_bytes(b"half written")
    (ds / ".cache").mkdir()
    _write_pngs(ds / ".cache", [_disc_mask(20)])
    (ds / "plots").mkdir()  # a subfolder without PNGs is not a sequence
    srcs = discover([ds])
    assert [s.name for s in srcs] == ["a_seq", "b_seq", "c_seq"]
    assert [s.kind for s in srcs] == ["png_folder", "npz", "video"]
    assert all(isinstance(s, SequenceSource) for s in srcs) and srcs[2].path == video
    assert [s.load().T for s in srcs] == [2, 3, 3]
    # several inputs merge, sorted by name
    np.savez(tmp_path / "0_first.npz", keypoints=np.zeros((1, 1, 2)))
    assert discover([str(ds), tmp_path / "0_first.npz"])[0].name == "0_first"
    msg = _error(load_sequence, ds)
    assert "3 sequences" in msg and "expected one" in msg


def test_dataset_bad_sequence_fails_only_on_load(tmp_path):
    np.savez(tmp_path / "good.npz", keypoints=np.zeros((2, 1, 2)))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    srcs = {s.name: s for s in discover([tmp_path])}
    assert srcs["good"].load().T == 2
    msg = _error(srcs["bad"].load)
    assert "bad.npz" in msg and "cannot read npz" in msg


def test_duplicate_names(tmp_path):
    np.savez(tmp_path / "seq.npz", keypoints=np.zeros((2, 1, 2)))
    _write_pngs(tmp_path / "seq", [_disc_mask(20)])
    msg = _error(discover, [tmp_path])
    assert "duplicate" in msg and str(tmp_path / "seq.npz") in msg
    assert str(tmp_path / "seq") + " " in msg or msg.startswith(str(tmp_path / "seq") + ":")


# ---------------------------------------------------------------- errors, one line each


def test_corrupt_video(tmp_path):
    p = tmp_path / "x.mp4"
    p.write_bytes(np.random.default_rng(0).bytes(4096))
    (src,) = discover([p])  # discovery does not decode
    msg = _error(src.load)
    assert msg.startswith(str(p)) and "cannot read video" in msg


def test_empty_mask_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    msg = _error(discover, [tmp_path / "empty"])
    assert "empty mask folder" in msg and "expected" in msg and "png" in msg
    (tmp_path / "only_junk").mkdir()
    (tmp_path / "only_junk" / "summary.json").write_text("{}")
    (tmp_path / "only_junk" / "sub").mkdir()
    msg = _error(discover, [tmp_path / "only_junk"])
    assert "no sequences found" in msg and "summary.json" in msg


def test_keypoints_wrong_shape(tmp_path):
    np.savez(tmp_path / "x.npz", keypoints=np.zeros((10, 21)))
    msg = _error(load_sequence, tmp_path / "x.npz")
    assert msg == f"{tmp_path / 'x.npz'}: keypoints has shape (10, 21); expected (T, K, 2)"


def test_npz_without_masks_or_keypoints(tmp_path):
    np.savez(tmp_path / "y.npz", poses=np.zeros(3), other=np.ones(2))
    msg = _error(load_sequence, tmp_path / "y.npz")
    assert "'masks'" in msg and "'keypoints'" in msg and "other, poses" in msg


def test_npz_other_content_errors(tmp_path):
    np.savez(tmp_path / "t.npz", masks=np.zeros((3, 4, 4), np.uint8),
             keypoints=np.zeros((2, 1, 2)))
    assert "frame count" in _error(load_sequence, tmp_path / "t.npz")
    np.savez(tmp_path / "m.npz", masks=np.zeros((4, 4), np.uint8))
    assert "expected (T, H, W)" in _error(load_sequence, tmp_path / "m.npz")
    np.savez(tmp_path / "e.npz", keypoints=np.zeros((0, 3, 2)))
    assert "T, K >= 1" in _error(load_sequence, tmp_path / "e.npz")
    np.savez(tmp_path / "v.npz", keypoints=np.zeros((2, 3, 2)), visible=np.ones((2, 4), bool))
    assert "visible has shape (2, 4)" in _error(load_sequence, tmp_path / "v.npz")


def test_missing_path_and_unknown_type(tmp_path):
    msg = _error(discover, [tmp_path / "nope.mp4"])
    assert "does not exist" in msg and "nope.mp4" in msg
    (tmp_path / "notes.txt").write_text("hi")
    msg = _error(discover, [tmp_path / "notes.txt"])
    assert "unknown input type" in msg and "'.txt'" in msg


def test_mismatched_frame_sizes(tmp_path):
    _write_pngs(tmp_path / "f", [_disc_mask(20)])
    assert cv2.imwrite(str(tmp_path / "f" / "frame1.png"), np.zeros((30, 40), np.uint8))
    msg = _error(load_sequence, tmp_path / "f")
    assert "frame1.png" in msg and "48x64" in msg and "30x40" in msg


def test_unreadable_png(tmp_path):
    _write_pngs(tmp_path / "f", [_disc_mask(20)])
    (tmp_path / "f" / "frame1.png").write_bytes(b"\x89PNG broken")
    msg = _error(load_sequence, tmp_path / "f")
    assert "frame1.png" in msg and "cannot read PNG" in msg
