"""The command line end to end: synth → fit → eval → plot, resuming, errors, Ray."""

from __future__ import annotations

import filecmp
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchhand.cli import main
from torchhand.data import FitResults
from torchhand.io.results import load_result

FAST = ["--set", "silhouettes.coarse.candidates=64", "--set", "silhouettes.init_block_draws=8",
        "--set", "silhouettes.track_block_draws=8"]


def _run(capsys, *argv) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def keypoint_set(tmp_path_factory):
    d = tmp_path_factory.mktemp("kp") / "data"
    assert main(["synth", str(d), "--model", "five_finger", "--sequences", "5", "--frames",
                 "24", "--seed", "3", "--quiet"]) == 0
    return d


def _npz_files(d: Path) -> list[str]:
    return sorted(p.name for p in d.glob("*.npz"))


def test_synth_fit_eval_plot(tmp_path, capsys, keypoint_set):
    out = tmp_path / "fit"
    rc, so, se = _run(capsys, "fit", str(keypoint_set), "--out", str(out), "--model",
                      "five_finger", "--batch", "2", "--quiet")
    assert rc == 0, se
    assert _npz_files(out) == _npz_files(keypoint_set)
    r = load_result(out / "seq_00000.npz")
    assert r["mean"].shape == (24, r["names"].shape[0]) and r["keypoints"].shape == (24, 21, 2)
    assert r["hypotheses"].dtype == np.int32 and r["flags"].dtype == np.uint8
    assert str(r["model"]) == "five_finger" and "cov" not in r
    summary = json.loads((out / "summary.json").read_text())
    assert summary["done"] == 5 and summary["failed"] == 0
    assert (out / "config.yaml").read_text().count("five_finger") >= 1

    rc, so, se = _run(capsys, "eval", str(out), "--truth", str(keypoint_set), "--json",
                      str(tmp_path / "m.json"))
    assert rc == 0, se
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["sequences"] == 5 and m["joint_rmse_deg"] < 15 and m["keypoint_err_median_px"] < 2
    assert cv2.imread(str(out / "eval_report.png")) is not None

    rc, so, se = _run(capsys, "plot", str(out), "--truth", str(keypoint_set), "--sequence",
                      "seq_00001", "--quiet")
    assert rc == 0, se
    assert cv2.imread(str(out / "plots" / "seq_00001_params.png")) is not None
    assert cv2.imread(str(out / "plots" / "seq_00001.png")) is not None

    ds = FitResults(out, window=8)  # the results feed a training pipeline
    assert len(ds) == 5 * 3 and ds[0]["mean"].shape == (8, len(ds.names))

    # same arguments again: nothing to do, nothing rewritten
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")}
    rc, so, se = _run(capsys, "fit", str(keypoint_set), "--out", str(out), "--model",
                      "five_finger", "--batch", "2", "--quiet")
    assert rc == 0 and "5 already done" in so
    assert before == {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")}


def test_masks_from_png_folder_and_video(tmp_path, capsys):
    d = tmp_path / "data"
    assert main(["synth", str(d), "--sequences", "1", "--frames", "3", "--masks", "--size",
                 "120", "160", "--quiet"]) == 0
    masks = np.load(d / "seq_00000.npz")["masks"]
    png = tmp_path / "inputs" / "clip_png"
    png.mkdir(parents=True)
    for t, mk in enumerate(masks):
        cv2.imwrite(str(png / f"frame{t}.png"), mk * 255)
    vid = tmp_path / "inputs" / "clip_video.mp4"
    w = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"mp4v"), 10, (160, 120), False)
    for mk in masks:
        w.write(mk * 255)
    w.release()
    out = tmp_path / "fit"
    rc, so, se = _run(capsys, "fit", str(tmp_path / "inputs"), "--out", str(out), "--quiet",
                      "--save-cov", *FAST)
    assert rc == 0, se
    for name in ("clip_png", "clip_video"):
        r = load_result(out / f"{name}.npz")
        assert r["mean"].shape[0] == 3 and r["cov"].shape == (3,) + r["mean"].shape[1:] * 2
        assert np.isfinite(r["mean"]).all()
        assert r["backward"].shape == (3,) and r["backward"].dtype == bool  # offline: 2 passes
    # --online: the forward pass alone, whose last frame the offline fit keeps as it is
    rc, so, se = _run(capsys, "fit", str(png), "--out", str(tmp_path / "online"), "--quiet",
                      "--online", *FAST)
    assert rc == 0, se
    on, off = load_result(tmp_path / "online" / "clip_png.npz"), load_result(out / "clip_png.npz")
    assert "backward" not in on and "offline: false" in (tmp_path / "online" / "config.yaml"
                                                        ).read_text()
    np.testing.assert_array_equal(on["mean"][-1], off["mean"][-1])
    # a file with both inputs: --use picks the masks; a keypoint-only file then fails alone
    both = tmp_path / "both"
    both.mkdir()
    (both / "seq.npz").write_bytes((d / "seq_00000.npz").read_bytes())
    np.savez(both / "kp_only.npz", keypoints=np.load(d / "seq_00000.npz")["keypoints"])
    rc, so, se = _run(capsys, "fit", str(both), "--out", str(tmp_path / "fit_both"), "--use",
                      "masks", "--quiet", *FAST)
    assert rc == 1 and "no masks" in se
    s = json.loads((tmp_path / "fit_both" / "summary.json").read_text())
    assert s["sequences"]["seq"]["status"] == "done" and "use: masks" in (
        tmp_path / "fit_both" / "config.yaml").read_text()
    # a mask fit against its truth: the corner cut it estimates is named, not compared, and
    # the labelling it is scored in is reported
    rc, so, se = _run(capsys, "eval", str(tmp_path / "fit_both"), "--truth", str(both),
                      "--json", str(tmp_path / "m.json"))
    assert rc == 0, se
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["sequences"] == 1 and m["per_sequence"]["seq"]["not_in_truth"] == ["rc"]
    assert isinstance(m["per_sequence"]["seq"]["mirror_labelled"], bool)
    rc, so, se = _run(capsys, "plot", str(out), "--sequence", "clip_png", "--out",
                      str(tmp_path / "clip.mp4"), "--quiet")
    assert rc == 0, se
    cap = cv2.VideoCapture(str(tmp_path / "clip.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3


def test_a_pinhole_camera_from_the_config(tmp_path, capsys):
    """``focal_px`` fits through a perspective camera, centred on each mask sequence's image;
    keypoint input without ``principal_point`` fails alone, saying what to set."""
    d = tmp_path / "data"
    assert main(["synth", str(d), "--sequences", "1", "--frames", "2", "--masks", "--size",
                 "120", "160", "--quiet"]) == 0
    np.savez(d / "kp_only.npz", keypoints=np.load(d / "seq_00000.npz")["keypoints"])
    rc, so, se = _run(capsys, "fit", str(d), "--out", str(tmp_path / "pin"), "--use", "auto",
                      "--set", "focal_px=200", "--quiet", *FAST)
    assert rc == 1 and "principal_point" in se and "kp_only" in se
    s = json.loads((tmp_path / "pin" / "summary.json").read_text())
    assert s["sequences"]["kp_only"]["status"] == "failed"
    weak = tmp_path / "weak"
    assert _run(capsys, "fit", str(d / "seq_00000.npz"), "--out", str(weak), "--use", "masks",
                "--quiet", *FAST)[0] == 0
    pin = tmp_path / "pin_masks"
    assert _run(capsys, "fit", str(d / "seq_00000.npz"), "--out", str(pin), "--use", "masks",
                "--set", "focal_px=200", "--quiet", *FAST)[0] == 0
    a, b = (load_result(p / "seq_00000.npz")["mean"] for p in (weak, pin))
    assert np.isfinite(b).all() and not np.allclose(a, b)
    rc, so, se = _run(capsys, "fit", str(d / "kp_only.npz"), "--out", str(tmp_path / "kp"),
                      "--set", "focal_px=200", "--set", "principal_point=[79.5, 59.5]",
                      "--quiet")
    assert rc == 0, se
    # an unknown camera: keypoints choose among focal lengths, masks refuse it
    auto = ["--set", "focal_candidates_px=[0, 200]", "--set", "principal_point=[79.5, 59.5]",
            "--quiet", *FAST]
    rc, so, se = _run(capsys, "fit", str(d / "kp_only.npz"), "--out", str(tmp_path / "auto"),
                      *auto)
    assert rc == 0, se
    assert load_result(tmp_path / "auto" / "kp_only.npz")["focal_px"] in (0.0, 200.0)
    rc, so, se = _run(capsys, "fit", str(d / "seq_00000.npz"), "--out", str(tmp_path / "am"),
                      "--use", "masks", *auto)
    assert rc == 1 and "focal_candidates_px is for keypoint input" in se


def _one_line_error(capsys, *argv, rc_expected=1) -> str:
    rc, so, se = _run(capsys, *argv)
    assert rc == rc_expected, (rc, so, se)
    lines = [ln for ln in se.splitlines() if ln.strip()]
    assert len(lines) == 1, se
    return lines[0]


def test_errors_are_one_line_and_name_the_problem(tmp_path, capsys, keypoint_set):
    # a corrupt video: that sequence fails, the good one is fitted, exit 1
    bad = tmp_path / "mixed"
    bad.mkdir()
    (bad / "broken.mp4").write_bytes(os.urandom(2048))
    (bad / "good.npz").write_bytes((keypoint_set / "seq_00000.npz").read_bytes())
    np.savez(bad / "wrong_shape.npz", keypoints=np.zeros((10, 21)))
    err = _one_line_error(capsys, "fit", str(bad), "--out", str(tmp_path / "o1"), "--model",
                          "five_finger", "--quiet")
    assert "2 sequences failed" in err and "broken" in err and "cannot read video" in err
    s = json.loads((tmp_path / "o1" / "summary.json").read_text())
    assert s["sequences"]["good"]["status"] == "done"
    assert "keypoints has shape (10, 21)" in s["sequences"]["wrong_shape"]["error"]
    assert (tmp_path / "o1" / "good.npz").exists()
    # a keypoint file with the wrong shape, alone
    err = _one_line_error(capsys, "fit", str(bad / "wrong_shape.npz"), "--out",
                          str(tmp_path / "o2"), "--model", "five_finger", "--quiet")
    assert "expected (T, K, 2)" in err
    # an empty mask folder
    (tmp_path / "empty").mkdir()
    err = _one_line_error(capsys, "fit", str(tmp_path / "empty"), "--out", str(tmp_path / "o3"),
                          "--quiet")
    assert "empty mask folder" in err
    # a config with a misspelt field
    cfg = tmp_path / "fit.yaml"
    cfg.write_text("model: five_finger\nkeypoints:\n  hypothesis: 4\n")
    err = _one_line_error(capsys, "fit", str(keypoint_set), "--out", str(tmp_path / "o4"),
                          "--config", str(cfg), "--quiet")
    assert "fit.yaml" in err and "keypoints.hypothesis" in err and "'hypotheses'" in err
    # command-line misuse: exit 2, one line
    err = _one_line_error(capsys, "fit", str(keypoint_set), rc_expected=2)
    assert "--out" in err
    # resuming into a folder of another config is refused
    out = tmp_path / "o5"
    assert main(["fit", str(keypoint_set / "seq_00001.npz"), "--out", str(out), "--model",
                 "five_finger", "--quiet"]) == 0
    capsys.readouterr()
    err = _one_line_error(capsys, "fit", str(keypoint_set / "seq_00001.npz"), "--out", str(out),
                          "--model", "five_finger", "--set", "keypoints.point_std=2", "--quiet")
    assert "another config" in err


def _fit_cmd(data: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "torchhand.cli", "fit", str(data), "--out", str(out),
            "--model", "five_finger", "--batch", "2", "--quiet"]


def test_killed_fit_resumes_to_the_same_files(tmp_path, keypoint_set):
    full = tmp_path / "full"
    assert subprocess.run(_fit_cmd(keypoint_set, full), capture_output=True).returncode == 0
    part = tmp_path / "part"
    p = subprocess.Popen(_fit_cmd(keypoint_set, part), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(part.glob("seq_*.npz"))) < 2:
        time.sleep(0.01)
    p.send_signal(signal.SIGKILL)
    p.wait()
    finished = {q.name: q.stat().st_mtime_ns for q in part.glob("seq_*.npz")}
    assert 2 <= len(finished) < 5, "the kill should land mid-run"
    r = subprocess.run(_fit_cmd(keypoint_set, part), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"{len(finished)} already done, {5 - len(finished)} fitted now" in r.stdout
    for name, t in finished.items():  # not redone, not rewritten
        assert (part / name).stat().st_mtime_ns == t
    assert _npz_files(part) == _npz_files(full)
    for name in _npz_files(full):
        assert filecmp.cmp(part / name, full / name, shallow=False), name
    assert not list(part.glob(".*tmp"))  # no temporary file left behind


def test_a_resumed_fit_removes_a_killed_writers_temporaries(tmp_path, keypoint_set):
    """kill -9 between a temporary's creation and its rename leaves it behind (the kill
    test above lands there only by chance): the next fit into the folder removes it."""
    from torchhand.fitting.dataset import fit_dataset
    from torchhand.io.config import FitConfig

    cfg = FitConfig(model="five_finger", batch=2)
    out = tmp_path / "res"
    fit_dataset([keypoint_set], out, cfg)
    stale = [out / ".summary.json.64zigmrb.tmp", out / ".seq_000.npz.k2j4l9q.tmp"]
    for p in stale:
        p.write_text("half written")
    before = _npz_files(out)
    s = fit_dataset([keypoint_set], out, cfg)  # everything done: only the sweep runs
    assert s["skipped"] == 5 and s["fitted_now"] == 0 and _npz_files(out) == before
    assert not any(p.exists() for p in stale) and not list(out.glob(".*tmp"))


def test_thin_fingers_are_warned_of_in_the_summary_and_on_stderr(tmp_path, keypoint_set,
                                                                  monkeypatch, capsys):
    """``check_result``: a silhouette fit whose last finger width ratio is below
    ``THIN_FINGERS_BELOW`` gets a warning naming the ratio and the remedies; not a ratio at
    or above it, one not yet measured (NaN) or a keypoint fit's (none). ``fit_dataset`` puts
    a sequence's warnings in its summary entry and on stderr."""
    from torchhand.fitting import dataset
    from torchhand.io.config import FitConfig

    lo = dataset.THIN_FINGERS_BELOW
    (warn,) = dataset.check_result({"finger_width_ratio": np.array([np.nan, 1.0, 0.8])})
    assert "0.80" in warn and "1.25x" in warn and "adapt_finger_thickness" in warn
    for ok in ([np.nan, 0.5, lo], [1.4], [0.5, np.nan], []):
        assert dataset.check_result({"finger_width_ratio": np.array(ok)}) == []
    assert dataset.check_result({"mean": np.zeros((3, 2))}) == []
    (warn,) = dataset.check_result({"finger_width_ratio": np.array([0.8, 0.8, 0.8]),
                                    "finger_scale": np.array([1.0, 0.79, 0.8])})
    assert "fingers 0.80x the file's from frame 3 of 3 on" in warn
    # the wiring: the first sequence written (name order) reads thin
    calls = []
    real = dataset.check_result
    monkeypatch.setattr(dataset, "check_result", lambda a: calls.append(1) or real(
        {"finger_width_ratio": np.array([0.7 if len(calls) == 1 else 1.0])}))
    s = dataset.fit_dataset([keypoint_set], tmp_path / "res", FitConfig(model="five_finger"),
                            quiet=False)
    assert len(calls) == 5
    warned = {k for k, v in s["sequences"].items() if "warnings" in v}
    assert warned == {"seq_00000"}
    assert "0.70" in s["sequences"]["seq_00000"]["warnings"][0]
    err = capsys.readouterr().err
    assert err.count("warning: ") == 1 and "warning: seq_00000: finger_width_ratio 0.70" in err
    # the command line says so at the end, --quiet or not, and still succeeds
    calls.clear()
    rc, so, se = _run(capsys, "fit", str(keypoint_set), "--out", str(tmp_path / "cli"),
                      "--model", "five_finger", "--quiet")
    assert rc == 0 and "5 of 5 sequences done" in so
    assert "1 sequence with warnings, first seq_00000: finger_width_ratio 0.70" in se


def test_ctrl_c_exits_130_and_keeps_finished(tmp_path, keypoint_set):
    out = tmp_path / "int"
    # a child of a background job inherits SIGINT ignored, and Python then keeps it so: give
    # the fit the default disposition, as a terminal's foreground process has
    p = subprocess.Popen(_fit_cmd(keypoint_set, out), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob("seq_*.npz")):
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    if p.returncode == 0:
        pytest.skip("the fit finished before the interrupt arrived")
    assert p.returncode == 130 and "interrupted" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["done"] == len(list(out.glob("seq_*.npz"))) >= 1


def test_ray_engine_gives_the_same_files_as_local(tmp_path, keypoint_set):
    pytest.importorskip("ray")
    from torchhand.fitting.dataset import fit_dataset
    from torchhand.io.config import FitConfig
    # one torch thread per fit in both (a Ray task's default): BLAS's batched triangular solves
    # split work by thread count, which would move the last bits
    cfg = FitConfig(model="five_finger", batch=2, threads=1)
    threads = torch.get_num_threads()
    fit_dataset([keypoint_set], tmp_path / "local", cfg)
    assert torch.get_num_threads() == threads  # the caller's setting is left alone
    s = fit_dataset([keypoint_set], tmp_path / "ray", cfg, engine="ray", workers=2)
    assert s["done"] == 5 and s["failed"] == 0
    for name in _npz_files(tmp_path / "local"):
        assert filecmp.cmp(tmp_path / "local" / name, tmp_path / "ray" / name, shallow=False)


def test_bench_and_help(tmp_path, capsys):
    rc, so, se = _run(capsys, "bench", "--sequences", "4", "--frames", "8", "--json",
                      str(tmp_path / "b.json"), "--quiet")
    assert rc == 0, se
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["local_seq_per_s"] > 0 and b["bare_filter_seq_per_s"] > 0
    assert b["overhead_vs_bare_filter"] > -1 and b["ray_seq_per_s"] is None
    for cmd in ("demo", "synth", "fit", "eval", "plot", "bench"):
        rc, so, se = _run(capsys, cmd, "--help")
        assert rc == 0 and "--quiet" in so, cmd


def test_bench_track_names_an_unknown_variant():
    """``scripts/bench_track.py --variants`` refuses a name it does not measure, before any
    work, and says which names it has."""
    script = Path(__file__).resolve().parents[2] / "scripts" / "bench_track.py"
    r = subprocess.run([sys.executable, str(script), "--json", "unused.json",
                        "--variants", "default", "nope"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "--variants: unknown nope" in r.stderr and "steps16" in r.stderr


def test_track_silhouettes_set_overrides_the_experiment(tmp_path):
    """``scripts/track_silhouettes.py --set`` changes the experiment's fields after its
    options (the resolved settings in the JSON say so), and a misspelt field is refused
    before any work, with the field named."""
    script = Path(__file__).resolve().parents[2] / "scripts" / "track_silhouettes.py"
    r = subprocess.run([sys.executable, str(script), "--json", "unused.json",
                        "--set", "pipeline.track_palm_turn=4"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "pipeline.track_palm_turn: unknown field" in r.stderr, r.stderr
    out = tmp_path / "m.json"
    small = ["pipeline.coarse.init_candidates=192", "pipeline.coarse.keep=4",
             "pipeline.coarse.refine_steps=1", "pipeline.init_block_draws=8",
             "pipeline.init_starts=2", "pipeline.init_palm_turns=0", "pipeline.kept_candidates=6",
             "pipeline.track_refine_steps=2", "pipeline.track_palm_turns=2"]
    r = subprocess.run([sys.executable, str(script), "--json", str(out), "--models",
                        "two_finger", "--seeds", "1", "--frames", "2", "--threads", "1",
                        "--quiet", *[a for kv in small for a in ("--set", kv)]],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    got = json.loads(out.read_text())
    assert got["settings"]["pipeline"]["track_palm_turns"] == 2
    assert got["settings"]["pipeline"]["coarse"]["keep"] == 4
    assert got["settings"]["seeds"] == 1 and set(got["two_finger"]) == {"r13_35", "r13_40"}
