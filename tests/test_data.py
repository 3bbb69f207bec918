"""FitResults: a torch Dataset over a result folder of fitted sequences."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from torchhand import load_model
from torchhand.data import FitResults
from torchhand.io.results import save_npz

LENGTHS = {"seq_a": 5, "seq_b": 12, "seq_c": 8, "seq_d": 7}


@pytest.fixture(scope="module")
def model():
    return load_model("two_finger")


def _arrays(model, T: int, rng: np.random.Generator, *, cov: bool = False,
            keypoints: np.ndarray | None = None, shape: np.ndarray | None = None,
            dtype=np.float64) -> dict[str, np.ndarray]:
    """One result file's arrays, following the result format (mean (T, n), ...)."""
    lay = model.layout
    n, K = lay.n, len(model.keypoint_names)
    is_shape = np.zeros(n, bool)
    is_shape[lay.shape] = True
    mean = rng.normal(size=(T, n))
    if shape is not None:
        mean[-1, is_shape] = shape
    a = {"mean": mean.astype(dtype), "std": rng.uniform(0.1, 1, (T, n)).astype(dtype),
         "names": np.array(lay.names), "is_shape": is_shape,
         "keypoints": (rng.normal(size=(T, K, 2)) if keypoints is None
                       else keypoints).astype(dtype),
         "keypoint_names": np.array(model.keypoint_names),
         "hypotheses": rng.integers(1, 5, T).astype(np.int32),
         "flags": rng.integers(0, 32, T).astype(np.uint8), "model": np.array(model.name)}
    if cov:
        L = rng.normal(size=(T, n, n))
        a["cov"] = (L @ L.transpose(0, 2, 1)).astype(dtype)
    return a


def _write(folder: Path, model, lengths=LENGTHS, *, cov=False, seed=0, summary=None):
    """Write one ``<name>.npz`` per sequence (plain np.savez) and return the arrays written."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, T in lengths.items():
        written[name] = _arrays(model, T, rng, cov=cov)
        np.savez(folder / f"{name}.npz", **written[name])
    if summary is not None:
        (folder / "summary.json").write_text(json.dumps(summary))
    return written


@pytest.fixture
def results(tmp_path, model):
    return tmp_path, _write(tmp_path, model)


def _check_frame(item, a, t, dtype=torch.float32):
    for k in ("mean", "std", "keypoints"):
        assert item[k].dtype == dtype
        np.testing.assert_allclose(item[k].numpy(), a[k][t], rtol=1e-6)
    assert item["hypotheses"].dtype == torch.int32 and item["flags"].dtype == torch.uint8
    np.testing.assert_array_equal(item["hypotheses"].numpy(), a["hypotheses"][t])
    np.testing.assert_array_equal(item["flags"].numpy(), a["flags"][t])
    np.testing.assert_allclose(item["shape"].numpy(), a["mean"][-1][a["is_shape"]], rtol=1e-6)
    np.testing.assert_allclose(item["shape_std"].numpy(), a["std"][-1][a["is_shape"]],
                               rtol=1e-6)


def test_per_frame_items_equal_the_arrays(results, model):
    folder, written = results
    ds = FitResults(folder)
    assert len(ds) == sum(LENGTHS.values())
    assert ds.sequence_names == tuple(sorted(LENGTHS))
    assert ds.names == model.layout.names
    assert ds.shape_names == model.layout.names[model.layout.shape]
    assert ds.keypoint_names == tuple(model.keypoint_names)
    seen = []
    for i in range(len(ds)):
        item = ds[i]
        _check_frame(item, written[item["name"]], item["frame"])
        seen.append((item["name"], item["frame"]))
    assert seen == [(s, t) for s in sorted(LENGTHS) for t in range(LENGTHS[s])]
    assert ds[-1]["name"] == "seq_d" and ds[-1]["frame"] == LENGTHS["seq_d"] - 1
    with pytest.raises(IndexError, match="out of range"):
        ds[len(ds)]


def test_personalised_shape_is_the_last_frame(results, model):
    folder, written = results
    ds = FitResults(folder, dtype=torch.float64)
    S = model.layout.shape
    for name, a in written.items():
        seq = ds.sequence(name)
        assert seq["mean"].shape == (LENGTHS[name], model.layout.n)
        assert seq["mean"].dtype == torch.float64
        np.testing.assert_array_equal(seq["shape"].numpy(), a["mean"][-1, S])
        np.testing.assert_array_equal(seq["shape_std"].numpy(), a["std"][-1, S])
        np.testing.assert_array_equal(seq["keypoints"].numpy(), a["keypoints"])
        # every frame of the sequence carries the same (final) shape
        assert all(torch.equal(ds[i]["shape"], seq["shape"]) for i in range(len(ds))
                   if ds[i]["name"] == name)


@pytest.mark.parametrize("window,stride", [(4, None), (6, 2), (5, 3), (1, 1), (12, 1)])
def test_windows(results, window, stride):
    folder, written = results
    ds = FitResults(folder, window=window, stride=stride)
    step = stride or window
    expect = [(s, f) for s in sorted(LENGTHS) for f in range(0, LENGTHS[s] - window + 1, step)]
    assert len(ds) == len(expect)
    got = []
    for i in range(len(ds)):
        item = ds[i]
        a, f = written[item["name"]], item["frame"]
        assert f + window <= LENGTHS[item["name"]]  # never crosses into the next sequence
        assert item["mean"].shape == (window, a["mean"].shape[1])
        assert item["keypoints"].shape == (window,) + a["keypoints"].shape[1:]
        assert item["hypotheses"].shape == (window,)
        _check_frame(item, a, slice(f, f + window))
        got.append((item["name"], f))
    assert got == expect


def test_short_sequences_give_no_windows(results):
    folder, _ = results
    ds = FitResults(folder, window=8)  # seq_a (5) and seq_d (7) too short, partial ends dropped
    assert [(it["name"], it["frame"]) for it in ds] == [("seq_b", 0), ("seq_c", 0)]
    assert len(FitResults(folder, window=13)) == 0


def test_summary_keeps_only_done(tmp_path, model):
    seqs = {"seq_a": {"status": "done", "frames": 5}, "seq_b": {"status": "failed",
                                                                 "error": "no hand"},
            "seq_c": {"status": "done", "frames": 8}}
    _write(tmp_path, model, {"seq_a": 5, "seq_b": 12, "seq_c": 8, "extra": 6},
           summary={"format": 1, "model": "two_finger", "sequences": seqs})
    ds = FitResults(tmp_path)
    assert ds.sequence_names == ("seq_a", "seq_c") and len(ds) == 13
    seqs["seq_e"] = {"status": "done", "frames": 3}
    (tmp_path / "summary.json").write_text(json.dumps({"format": 1, "sequences": seqs}))
    with pytest.raises(FileNotFoundError, match="seq_e") as e:
        FitResults(tmp_path)
    assert "\n" not in str(e.value)


def test_hidden_and_tmp_files_are_ignored(results):
    folder, written = results
    np.savez(folder / ".seq_x.npz", **written["seq_a"])
    (folder / ".seq_y.npz.abc.tmp").write_bytes(b"partial")
    (folder / "notes.txt").write_text("x")
    assert FitResults(folder).sequence_names == tuple(sorted(LENGTHS))


def test_sequences_restricts(results):
    folder, _ = results
    ds = FitResults(folder, sequences=["seq_c", "seq_a"])
    assert set(ds.sequence_names) == {"seq_a", "seq_c"} and len(ds) == 13
    with pytest.raises(KeyError, match="seq_zz.*seq_a") as e:
        FitResults(folder, sequences=["seq_a", "seq_zz"])
    assert "\n" not in str(e.value)
    with pytest.raises(KeyError, match="seq_b"):
        ds.sequence("seq_b")


def test_include_cov(tmp_path, model):
    written = _write(tmp_path / "cov", model, cov=True)
    ds = FitResults(tmp_path / "cov", include_cov=True, window=3)
    n = model.layout.n
    item = ds[1]
    assert item["cov"].shape == (3, n, n) and item["cov"].dtype == torch.float32
    a = written[item["name"]]
    np.testing.assert_allclose(item["cov"].numpy(), a["cov"][item["frame"]:item["frame"] + 3],
                               rtol=1e-6)
    assert "cov" not in FitResults(tmp_path / "cov")[0]
    _write(tmp_path / "nocov", model)
    with pytest.raises(ValueError, match=r"seq_a\.npz.*cov") as e:
        FitResults(tmp_path / "nocov", include_cov=True)
    assert "\n" not in str(e.value)


def test_save_npz_files_and_float32_are_read(tmp_path, model):
    a = _arrays(model, 6, np.random.default_rng(3), dtype=np.float32)
    save_npz(tmp_path / "s.npz", **a)
    ds = FitResults(tmp_path, dtype=torch.float64)
    assert len(ds) == 6 and ds[2]["mean"].dtype == torch.float64
    _check_frame(ds[2], a, 2, dtype=torch.float64)


@pytest.mark.parametrize("workers", [0, 2])
def test_dataloader(results, model, workers):
    folder, _ = results
    ds = FitResults(folder)
    n, K, S = model.layout.n, len(model.keypoint_names), len(ds.shape_names)
    loader = DataLoader(ds, batch_size=4, shuffle=True, num_workers=workers)
    seen = []
    for b in loader:
        B = len(b["name"])
        assert isinstance(b["name"], list) and all(isinstance(s, str) for s in b["name"])
        assert b["mean"].shape == (B, n) and b["std"].shape == (B, n)
        assert b["keypoints"].shape == (B, K, 2) and b["shape"].shape == (B, S)
        assert b["frame"].dtype == torch.int64 and b["flags"].shape == (B,)
        seen += list(zip(b["name"], b["frame"].tolist()))
    assert sorted(seen) == [(s, t) for s in sorted(LENGTHS) for t in range(LENGTHS[s])]
    wl = DataLoader(FitResults(folder, window=4, stride=2), batch_size=3, num_workers=workers)
    assert sum(len(b["name"]) for b in wl) == len(wl.dataset)
    assert next(iter(wl))["mean"].shape == (3, 4, n)


def test_pickles_without_cache(results):
    folder, _ = results
    ds = FitResults(folder)
    ds[0]
    ds2 = pickle.loads(pickle.dumps(ds))
    assert ds2._cache == {} and len(ds2) == len(ds)
    assert torch.equal(ds2[7]["mean"], ds[7]["mean"])


def test_cache_is_bounded(tmp_path, model):
    _write(tmp_path, model, {f"s{i:02d}": 5 for i in range(20)})
    ds = FitResults(tmp_path)
    for i in range(len(ds)):
        ds[i]
    assert 0 < len(ds._cache) <= 16
    item = ds[0]
    item["mean"] += 1  # items never alias the cache
    assert not torch.equal(ds[0]["mean"], item["mean"])


def test_training_loop_learns_shape_from_keypoints(tmp_path, model):
    rng = np.random.default_rng(1)
    K, S = len(model.keypoint_names), model.layout.shape.stop - model.layout.shape.start
    A = rng.normal(size=(S, 2 * K)) / np.sqrt(2 * K)
    for i in range(8):  # keypoints fixed within a sequence; its shape a linear map of them
        kp = rng.normal(size=(K, 2))
        T = int(rng.integers(5, 13))
        a = _arrays(model, T, rng, keypoints=np.repeat(kp[None], T, 0), shape=A @ kp.ravel())
        np.savez(tmp_path / f"seq_{i}.npz", **a)
    ds = FitResults(tmp_path)
    torch.manual_seed(0)
    net = torch.nn.Linear(2 * K, S)
    opt = torch.optim.SGD(net.parameters(), lr=0.2)
    loader = DataLoader(ds, batch_size=16, shuffle=True)
    losses = []
    while len(losses) < 20:
        for b in loader:
            loss = torch.nn.functional.mse_loss(net(b["keypoints"].flatten(1)), b["shape"])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            if len(losses) == 20:
                break
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


def test_errors(tmp_path, model):
    with pytest.raises(FileNotFoundError, match="no result files.*<name>.npz") as e:
        FitResults(tmp_path)
    assert "\n" not in str(e.value)
    with pytest.raises(FileNotFoundError, match="not a folder"):
        FitResults(tmp_path / "missing")
    _write(tmp_path, model, {"seq_a": 5, "seq_b": 6})
    a = _arrays(model, 5, np.random.default_rng(0))
    a["names"] = np.array([s + "_x" for s in a["names"]])
    np.savez(tmp_path / "seq_c.npz", **a)
    with pytest.raises(ValueError, match=r"seq_c\.npz.*names") as e:
        FitResults(tmp_path)
    assert "\n" not in str(e.value)
    assert FitResults(tmp_path, sequences=["seq_a", "seq_b"]).sequence_names == ("seq_a",
                                                                                  "seq_b")
    with pytest.raises(ValueError, match="stride"):
        FitResults(tmp_path, stride=2, sequences=["seq_a"])
    with pytest.raises(ValueError, match="window"):
        FitResults(tmp_path, window=0, sequences=["seq_a"])
    with pytest.raises(TypeError, match="dtype"):
        FitResults(tmp_path, dtype=torch.int64, sequences=["seq_a"])
    a = _arrays(model, 5, np.random.default_rng(0))
    del a["std"]
    np.savez(tmp_path / "seq_c.npz", **a)
    with pytest.raises(ValueError, match=r"seq_c\.npz lacks.*std"):
        FitResults(tmp_path)
