"""Model files: built-in models, the parameter layout, file validation and constraint compiling."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from torch.testing import assert_close

import torchhand
from torchhand.core import ConstraintError, ModelFileError
from torchhand.model.spec import builtin_model_path

MEDIAPIPE_21 = (
    "wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_finger_mcp", "index_finger_pip", "index_finger_dip", "index_finger_tip",
    "middle_finger_mcp", "middle_finger_pip", "middle_finger_dip", "middle_finger_tip",
    "ring_finger_mcp", "ring_finger_pip", "ring_finger_dip", "ring_finger_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)


@pytest.fixture(scope="module")
def two():
    return torchhand.load_model("two_finger")


@pytest.fixture(scope="module")
def five():
    return torchhand.load_model("five_finger")


@pytest.fixture
def two_yaml() -> dict:
    """A fresh, editable copy of the built-in two_finger model file."""
    return yaml.safe_load(builtin_model_path("two_finger").read_text())


def write(tmp_path: Path, data, name: str = "model.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return p


# ---------------------------------------------------------------------------------- built-ins
def test_two_finger_sizes_and_table1_rows(two):
    assert (two.n, two.observation.m) == (31, 34)
    assert len(two.joint_names) == 8 and len(two.link_names) == 6
    cs = two.constraints
    assert cs.K == 24 and cs.A.shape == (24, 31)
    # 8 joint limits + 6 link ranges + 10 relations; every row two-sided (Table 1's 48 half-spaces)
    assert [n for n in cs.names if n.endswith(" limits")] == [f"{j} limits" for j in two.joint_names]
    assert [n for n in cs.names if n.endswith(" range")] == [f"{r} range" for r in two.link_names]
    assert len([n for n in cs.names if not n.endswith((" limits", " range"))]) == 10
    assert np.isfinite(cs.lower).all() and np.isfinite(cs.upper).all()
    assert (cs.lower < cs.upper).all()


def test_five_finger_keypoints_follow_mediapipe(five):
    assert five.keypoint_names == MEDIAPIPE_21
    assert five.keypoint_names[0] == "wrist" and five.keypoint_names[1] == "thumb_cmc"
    assert five.keypoint_names[-1] == "pinky_tip"
    assert five.observation.names[:21] == tuple(f"point:{k}" for k in MEDIAPIPE_21)
    assert five.keypoints_3d(torch.zeros(1, five.n, dtype=torch.float64)).shape == (1, 21, 3)


def test_unknown_builtin_or_missing_file_raises(tmp_path):
    with pytest.raises(ModelFileError, match="no_such_hand"):
        torchhand.load_model("no_such_hand")
    missing = tmp_path / "missing.yaml"
    with pytest.raises(ModelFileError, match=re.escape(str(missing))):
        torchhand.load_model(missing)


# ------------------------------------------------------------------------------------- layout
def test_layout_names_and_index(two):
    L = two.layout
    assert L.names[:6] == ("tx", "ty", "q0", "q1", "q2", "q3")
    assert L.names[-3:] == ("rw", "rh", "rd")
    assert L.index("r13") == L.names.index("r13") == L.r.start + 2
    assert L.index("theta10") == L.theta.start and L.index("dtheta10") == L.dtheta.start
    assert L.index("rw") == L.palm.start and L.n == len(L.names) == 31
    assert L.names[L.r] == two.link_names
    assert L.names[L.theta] == two.joint_names
    assert L.names[L.dtheta] == tuple(f"d{j}" for j in two.joint_names)
    assert L.indices(["rw", "tx", "r21"]) == [L.palm.start, 0, L.r.start + 3]
    assert L.is_angle("theta12") and L.is_angle("dtheta12") and not L.is_angle("r12")


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_layout_slices_partition_the_state(name, two, five):
    L = (two if name == "two_finger" else five).layout
    parts = [L.t, L.q, L.theta, L.dtheta, L.r, L.palm]
    count = np.zeros(L.n, dtype=int)
    for s in parts:
        count[s] += 1
    assert (count == 1).all()
    count = np.zeros(L.n, dtype=int)
    count[L.pose] += 1
    count[L.shape] += 1
    assert (count == 1).all()
    assert L.pose.stop == L.shape.start and L.shape.stop == L.n


def test_layout_unknown_name_raises_naming_it(two):
    with pytest.raises(KeyError, match="r99"):
        two.layout.index("r99")
    with pytest.raises(KeyError, match="thetaX"):
        two.layout.indices(["theta10", "thetaX"])


# ---------------------------------------------------------------------------------- files
def test_copied_model_file_loads_with_edits(tmp_path, two_yaml, two):
    two_yaml["name"] = "edited"
    two_yaml["fingers"][0]["joints"][1]["link"]["length"] = 66
    two_yaml["constraints"].append("theta11 - theta21 <= 30")
    m = torchhand.load_model(write(tmp_path, two_yaml))
    assert m.name == "edited" and m.n == two.n and m.constraints.K == two.constraints.K + 1
    assert m.rough_shape()[0].item() == 66.0
    assert m.layout.names == two.layout.names
    # the same geometry as the built-in file at the same state
    x = torch.zeros(2, two.n, dtype=torch.float64)
    x[:, two.layout.q] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    x[:, two.layout.shape] = two.rough_shape()
    x[1, two.layout.theta] = 0.3
    assert_close(m.observation(x), two.observation(x), rtol=0, atol=1e-12)


def test_load_model_accepts_str_path(tmp_path, two_yaml):
    p = write(tmp_path, two_yaml)
    assert torchhand.load_model(str(p)).n == 31


def _del_palm_width(d):
    del d["palm"]["width"]


def _extra_top_key(d):
    d["fingrs"] = d["fingers"]


def _misspelt_optional(d):
    d["constraint"] = d.pop("constraints")


def _misspelt_joint_key(d):
    d["fingers"][1]["joints"][2]["lnk"] = d["fingers"][1]["joints"][2].pop("link")


def _limits_lo_gt_hi(d):
    d["fingers"][0]["joints"][1]["limits"] = [90, 0]


def _non_numeric_length(d):
    d["fingers"][0]["joints"][2]["link"]["length"] = "long"


def _unknown_base_name(d):
    d["fingers"][1]["base"][0] = "0.25 rx"


def _bad_base_expression(d):
    d["fingers"][1]["base"][1] = "rh +"


def _bad_link_range(d):
    d["fingers"][0]["joints"][3]["link"]["range"] = [25]


def _palm_width_zero(d):
    d["palm"]["width"] = 0


@pytest.mark.parametrize("edit, field", [
    (_del_palm_width, r"palm\b.*\bwidth"),
    (_extra_top_key, r"fingrs"),
    (_misspelt_optional, r"\bconstraint\b"),
    (_misspelt_joint_key, r"fingers\[1\]\.joints\[2\]\.lnk"),
    (_limits_lo_gt_hi, r"fingers\[0\]\.joints\[1\]\.limits"),
    (_non_numeric_length, r"fingers\[0\]\.joints\[2\]\.link\.length"),
    (_unknown_base_name, r"fingers\[1\]\.base\[0\].*'rx'"),
    (_bad_base_expression, r"fingers\[1\]\.base\[1\]"),
    (_bad_link_range, r"fingers\[0\]\.joints\[3\]\.link\.range"),
    (_palm_width_zero, r"palm\.width"),
], ids=lambda v: v.__name__.strip("_") if callable(v) else None)
def test_malformed_file_names_file_and_field(tmp_path, two_yaml, edit, field):
    edit(two_yaml)
    p = write(tmp_path, two_yaml)
    with pytest.raises(ModelFileError) as info:
        torchhand.load_model(p)
    msg = str(info.value)
    assert msg.startswith(str(p)), msg
    assert re.search(field, msg), msg


def test_renamed_required_key_reports_the_missing_field(tmp_path, two_yaml):
    two_yaml["fingrs"] = two_yaml.pop("fingers")
    p = write(tmp_path, two_yaml)
    with pytest.raises(ModelFileError, match=re.escape(str(p)) + r".*'fingers'"):
        torchhand.load_model(p)


def test_invalid_yaml_names_file(tmp_path):
    p = write(tmp_path, "name: broken\npalm: [width: 64,\n  height: : 72\n", "broken.yaml")
    with pytest.raises(ModelFileError, match=re.escape(str(p)) + r".*YAML"):
        torchhand.load_model(p)


def test_model_file_error_is_a_value_error(tmp_path, two_yaml):
    _del_palm_width(two_yaml)
    with pytest.raises(ValueError):
        torchhand.load_model(write(tmp_path, two_yaml))


# -------------------------------------------------------------------------------- constraints
def _row(cs, name):
    (k,) = [i for i, nm in enumerate(cs.names) if nm == name]
    return cs.A[k], cs.lower[k], cs.upper[k]


def test_joint_limit_row_in_radians(two):
    a, lo, hi = _row(two.constraints, "theta10 limits")
    expect = np.zeros(two.n)
    expect[two.layout.index("theta10")] = 1.0
    np.testing.assert_array_equal(a, expect)
    assert lo == pytest.approx(math.radians(-20), abs=1e-15)
    assert hi == pytest.approx(0.0, abs=1e-15)
    a, lo, hi = _row(two.constraints, "theta21 limits")
    assert (lo, hi) == pytest.approx((0.0, math.radians(90)), abs=1e-15)


def test_relation_rows(two):
    L = two.layout
    a, lo, hi = _row(two.constraints, "|theta12 - theta13| <= 10")
    expect = np.zeros(two.n)
    expect[L.index("theta12")], expect[L.index("theta13")] = 1.0, -1.0
    np.testing.assert_array_equal(a, expect)
    assert (lo, hi) == pytest.approx((-math.radians(10), math.radians(10)), abs=1e-15)
    # length rows stay in pixels
    a, lo, hi = _row(two.constraints, "0 <= r11 - r12 <= 30")
    expect = np.zeros(two.n)
    expect[L.index("r11")], expect[L.index("r12")] = 1.0, -1.0
    np.testing.assert_array_equal(a, expect)
    assert (lo, hi) == (0.0, 30.0)
    a, lo, hi = _row(two.constraints, "r13 range")
    assert a[L.index("r13")] == 1.0 and np.count_nonzero(a) == 1 and (lo, hi) == (25.0, 50.0)


def test_constraint_tensors_and_violation(two):
    A, upper, lower = two.constraints.tensors(torch.zeros(1, dtype=torch.float32))
    assert A.dtype == upper.dtype == lower.dtype == torch.float32
    assert A.shape == (24, 31) and upper.shape == lower.shape == (24,)
    assert_close(A.double(), torch.from_numpy(two.constraints.A), rtol=0, atol=0)
    x = np.zeros(two.n)
    x[two.layout.shape] = two.rough_shape().numpy()
    assert two.constraints.violation(x).max() == 0.0
    x[two.layout.index("theta12")] = math.radians(30)  # 30° > |theta12 - theta13| <= 10
    v = two.constraints.violation(x)
    k = two.constraints.names.index("|theta12 - theta13| <= 10")
    assert v[k] == pytest.approx(math.radians(20), abs=1e-12)
    assert np.count_nonzero(v) == 1


def test_extra_constraint_in_file_compiles(tmp_path, two_yaml):
    two_yaml["constraints"] += ["theta11 - theta21 >= -30", "r11 + r21 in [115, 135]"]
    m = torchhand.load_model(write(tmp_path, two_yaml))
    a, lo, hi = _row(m.constraints, "theta11 - theta21 >= -30")
    assert lo == pytest.approx(math.radians(-30), abs=1e-15) and hi == math.inf
    a, lo, hi = _row(m.constraints, "r11 + r21 in [115, 135]")
    assert (lo, hi) == (115.0, 135.0)
    assert a[m.layout.index("r11")] == a[m.layout.index("r21")] == 1.0


@pytest.mark.parametrize("rule, why", [
    ("theta11 <=", "malformed"),
    ("theta11 ~ 3", "malformed"),
    ("|theta11 + 3| <= 4", "malformed"),
    ("3 <= 4", "names no parameter"),
    ("theta99 <= 3", "unknown parameter 'theta99'"),
    ("|r11 - rx| <= 5", "unknown parameter 'rx'"),
    ("theta11 - r11 <= 3", "mixes angles"),
    ("theta11 in [5, 1]", "empty range"),
    # infeasible with the ranges and relations (found by interval propagation)
    ("r11 >= 72", "infeasible"),  # r11 range [55, 70]
    ("theta10 >= 1", "infeasible"),  # theta10 limits [-20, 0]
    ("r11 - r21 >= 20", "infeasible"),  # r21 >= 55 pushes r11 >= 75
    ("r11 - r21 >= 6", "infeasible"),  # |r11 - r21| <= 5
    ("theta12 - theta13 >= 15", "infeasible"),  # |theta12 - theta13| <= 10
])
def test_bad_constraint_names_the_rule(tmp_path, two_yaml, rule, why):
    two_yaml["constraints"].append(rule)
    p = write(tmp_path, two_yaml)
    with pytest.raises(ConstraintError, match=re.escape(repr(rule)) + ".*" + re.escape(why)):
        torchhand.load_model(p)


@pytest.mark.parametrize("rule", ["r11 >= 70", "r11 - r21 >= 5", "theta12 - theta13 >= 10",
                                  "theta10 <= -20"])
def test_boundary_feasible_constraint_is_accepted(tmp_path, two_yaml, rule):
    two_yaml["constraints"].append(rule)
    m = torchhand.load_model(write(tmp_path, two_yaml))
    assert m.constraints.names[-1] == rule
