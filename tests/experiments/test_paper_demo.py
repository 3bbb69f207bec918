"""The paper experiment end to end on a few seeds: JSON structure, figures, CLI exit codes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from torchhand.cli import main

KEYS = {"r13_abs_err_median_px", "r13_coverage_2sigma", "joint_rmse_deg", "length_err_mean_px"}


def test_demo_writes_metrics_and_figures(tmp_path: Path, capsys):
    out = tmp_path / "demo"
    js = tmp_path / "m.json"
    rc = main(["demo", "--out", str(out), "--json", str(js), "--seeds", "4", "--frames", "24",
               "--quiet"])
    assert rc == 0
    res = json.loads(js.read_text())
    assert set(res["users"]) == {"r13_35", "r13_40"}
    for by in res["users"].values():
        assert set(by) == {"truncated", "unconstrained"}
        for m in by.values():
            assert KEYS <= set(m)
            assert all(math.isfinite(m[k]) for k in KEYS)
            assert 0.0 <= m["r13_coverage_2sigma"] <= 1.0
    # the truncated filter tracks: few seeds, short run, so only a loose sanity bound
    assert res["users"]["r13_35"]["truncated"]["joint_rmse_deg"] < 15
    for name in ("paper_r13_35.png", "paper_r13_40.png", "paper_r13_error.png", "metrics.json"):
        assert (out / name).stat().st_size > 0
    assert "truncated" in capsys.readouterr().out


def test_demo_bad_argument_exits_nonzero_with_one_line(tmp_path: Path):
    p = subprocess.run([sys.executable, "-m", "torchhand", "demo", "--out", str(tmp_path),
                        "--seeds", "2", "--frames", "5", "--no-figures"],
                       capture_output=True, text=True)
    assert p.returncode == 1
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "frames" in err[0]


@pytest.mark.slow
def test_paper_targets_full_run(tmp_path: Path):
    """The issue's targets on the full 200-seed run (about a minute on 2 cores)."""
    js = tmp_path / "m.json"
    assert main(["demo", "--out", str(tmp_path), "--json", str(js), "--no-figures",
                 "--quiet"]) == 0
    res = json.loads(js.read_text())
    assert res["targets_missed"] == []
