"""The declarative model file: parse and validate YAML into frozen dataclasses.

A model file describes a palm box and fingers, each finger a chain of revolute joints with links
along the finger's +y axis. Units: degrees and pixels. See ``configs/models/two_finger.yaml``.
``palm.corner`` (optional, 0 by default) cuts the box's four corners about the palm normal by
that fraction of its width and height (:mod:`torchhand.model.palm`); ``{initial: k, range:
[lo, hi]}`` makes the cut a shape parameter ``rc`` that the tracker estimates.

Convention:
    Palm frame: origin at the wrist, x along the palm width, y towards the fingers, z along the
    palm normal. A finger frame sits at its base (a point on the palm, linear in the palm
    dimensions ``rw, rh, rd``), rotated by ``rotation`` (roll, pitch, yaw in degrees, extrinsic
    x-y-z); in it x is the flexion axis, y points along the finger and z is the abduction axis.
    Joint j rotates about its ``axis``; the link after it (``r{finger}{j}``) extends along +y.
    Parameter names: ``theta{f}{j}`` joint angles, ``dtheta{f}{j}`` their velocities,
    ``r{f}{j}`` link lengths, ``rw, rh, rd`` palm width, height, thickness.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..core.errors import ModelFileError
from .expr import parse_linear

__all__ = ["ModelSpec", "PalmSpec", "FingerSpec", "JointSpec", "LinkSpec", "EdgeSpec",
           "load_spec", "PALM_DIMS", "builtin_model_path", "configs_dir", "BUILTIN_MODELS"]

PALM_DIMS = ("rw", "rh", "rd")
Linear = tuple[tuple[tuple[str, float], ...], float]  # ((name, coef), ...), constant
_REPO_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
BUILTIN_MODELS = ("two_finger", "five_finger")


@dataclass(frozen=True)
class LinkSpec:
    name: str  # r{f}{j}
    length: float  # px, rough default (the initial estimate)
    thickness: float  # px, used by renderers
    range: tuple[float, float] | None  # px, compiled to a constraint


@dataclass(frozen=True)
class JointSpec:
    name: str  # theta{f}{j}
    axis: tuple[float, float, float]  # in the finger frame
    limits: tuple[float, float]  # degrees, compiled to a constraint
    link: LinkSpec | None


@dataclass(frozen=True)
class FingerSpec:
    name: str
    base: tuple[Linear, Linear, Linear]  # palm-frame position, linear in rw, rh, rd
    rotation: tuple[float, float, float]  # degrees, roll-pitch-yaw of the finger frame
    joints: tuple[JointSpec, ...]
    keypoints: tuple[str, ...]  # base, then the end of each link


@dataclass(frozen=True)
class EdgeSpec:
    name: str
    start: tuple[Linear, Linear, Linear]
    end: tuple[Linear, Linear, Linear]


@dataclass(frozen=True)
class PalmSpec:
    width: float
    height: float
    thickness: float
    ranges: dict[str, tuple[float, float]]
    outline: tuple[EdgeSpec, ...]
    corner: float = 0.0  # the chamfer of the palm's 4 corners about its normal, a fraction of
    # the width and of the height in [0, 0.5): 0 is the box (see torchhand.model.palm); with
    # a range, the initial value of the estimated state ``rc``
    corner_range: tuple[float, float] | None = None  # estimated within it, or None: fixed


@dataclass(frozen=True)
class ModelSpec:
    name: str
    palm: PalmSpec
    fingers: tuple[FingerSpec, ...]
    constraints: tuple[str, ...]
    wrist_keypoint: str
    source: str


class _Reader:
    """Field access with errors that name the file and the field path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, path: str, msg: str) -> ModelFileError:
        return ModelFileError(f"{self.source}: {path}: {msg}")

    def mapping(self, obj: Any, path: str, required: set[str], optional: set[str]) -> dict:
        if not isinstance(obj, dict):
            raise self.fail(path, f"expected a mapping with fields {sorted(required)}, got "
                                  f"{type(obj).__name__}")
        unknown = sorted(set(obj) - required - optional)
        if unknown:  # before "missing": a misspelt key is the likelier story
            raise self.fail(f"{path}.{unknown[0]}" if path else unknown[0],
                            f"unknown field (expected one of {sorted(required | optional)})")
        missing = sorted(required - obj.keys())
        if missing:
            raise self.fail(f"{path}.{missing[0]}" if path else missing[0], "missing field")
        return obj

    def number(self, obj: Any, path: str, positive: bool = False) -> float:
        if isinstance(obj, bool) or not isinstance(obj, (int, float)):
            raise self.fail(path, f"expected a number, got {obj!r}")
        if positive and obj <= 0:
            raise self.fail(path, f"expected a positive number, got {obj!r}")
        return float(obj)

    def pair(self, obj: Any, path: str, what: str) -> tuple[float, float]:
        if not isinstance(obj, (list, tuple)) or len(obj) != 2:
            raise self.fail(path, f"expected [lo, hi] in {what}, got {obj!r}")
        lo, hi = (self.number(v, f"{path}[{i}]") for i, v in enumerate(obj))
        if lo > hi:
            raise self.fail(path, f"expected lo <= hi, got [{lo}, {hi}]")
        return lo, hi

    def vec3(self, obj: Any, path: str) -> tuple[float, float, float]:
        if not isinstance(obj, (list, tuple)) or len(obj) != 3:
            raise self.fail(path, f"expected [x, y, z], got {obj!r}")
        return tuple(self.number(v, f"{path}[{i}]") for i, v in enumerate(obj))  # type: ignore

    def point(self, obj: Any, path: str) -> tuple[Linear, Linear, Linear]:
        if not isinstance(obj, (list, tuple)) or len(obj) != 3:
            raise self.fail(path, f"expected [x, y, z] of expressions in {PALM_DIMS}, got {obj!r}")
        out = []
        for i, v in enumerate(obj):
            try:
                coefs, const = parse_linear(v)
            except ValueError as e:
                raise self.fail(f"{path}[{i}]", f"bad expression {v!r}: {e}") from None
            bad = sorted(set(coefs) - set(PALM_DIMS))
            if bad:
                raise self.fail(f"{path}[{i}]", f"unknown name '{bad[0]}' (a palm point may use "
                                                f"{', '.join(PALM_DIMS)})")
            out.append((tuple(sorted(coefs.items())), const))
        return tuple(out)  # type: ignore


def _corner(rd: _Reader, v: Any) -> tuple[float, tuple[float, float] | None]:
    """``palm.corner``: a fixed fraction, or ``{initial: k, range: [lo, hi]}`` to estimate it."""
    def fraction(v: Any, path: str) -> float:
        k = rd.number(v, path)
        if not 0.0 <= k < 0.5:
            raise rd.fail(path, f"expected a fraction of the palm's width and height in "
                                f"[0, 0.5), got {k!r}")
        return k

    if not isinstance(v, dict):
        return fraction(v, "palm.corner"), None
    m = rd.mapping(v, "palm.corner", {"initial", "range"}, set())
    k = fraction(m["initial"], "palm.corner.initial")
    lo, hi = rd.pair(m["range"], "palm.corner.range", "fractions")
    lo, hi = fraction(lo, "palm.corner.range[0]"), fraction(hi, "palm.corner.range[1]")
    if not lo <= k <= hi:
        raise rd.fail("palm.corner.initial", f"expected a value in its range [{lo}, {hi}], "
                                             f"got {k!r}")
    return k, (lo, hi)


def _parse(data: Any, source: str) -> ModelSpec:
    rd = _Reader(source)
    top = rd.mapping(data, "", {"name", "palm", "fingers"},
                     {"description", "constraints", "wrist_keypoint"})
    p = rd.mapping(top["palm"], "palm", {"width", "height", "thickness"},
                   {"ranges", "outline", "corner"})
    ranges = {}
    for k, v in (p.get("ranges") or {}).items():
        if k not in PALM_DIMS:
            raise rd.fail(f"palm.ranges.{k}", f"unknown palm dimension (expected one of {PALM_DIMS})")
        ranges[k] = rd.pair(v, f"palm.ranges.{k}", "pixels")
    edges = []
    for i, e in enumerate(p.get("outline") or []):
        e = rd.mapping(e, f"palm.outline[{i}]", {"name", "from", "to"}, set())
        edges.append(EdgeSpec(str(e["name"]), rd.point(e["from"], f"palm.outline[{i}].from"),
                              rd.point(e["to"], f"palm.outline[{i}].to")))
    palm = PalmSpec(rd.number(p["width"], "palm.width", True),
                    rd.number(p["height"], "palm.height", True),
                    rd.number(p["thickness"], "palm.thickness", True), ranges, tuple(edges),
                    *_corner(rd, p.get("corner", 0.0)))
    if not isinstance(top["fingers"], list) or not top["fingers"]:
        raise rd.fail("fingers", "expected a non-empty list of fingers")
    fingers = []
    for i, f in enumerate(top["fingers"]):
        fp = f"fingers[{i}]"
        f = rd.mapping(f, fp, {"name", "base", "joints"}, {"rotation", "keypoints"})
        fname = str(f["name"])
        if not fname.isalnum():
            raise rd.fail(f"{fp}.name", f"expected letters or digits, got {fname!r}")
        joints = []
        if not isinstance(f["joints"], list) or not f["joints"]:
            raise rd.fail(f"{fp}.joints", "expected a non-empty list of joints")
        for j, jt in enumerate(f["joints"]):
            jp = f"{fp}.joints[{j}]"
            jt = rd.mapping(jt, jp, {"axis", "limits"}, {"link"})
            axis = rd.vec3(jt["axis"], f"{jp}.axis")
            if sum(a * a for a in axis) == 0:
                raise rd.fail(f"{jp}.axis", "expected a non-zero axis")
            link = None
            if jt.get("link") is not None:
                lk = rd.mapping(jt["link"], f"{jp}.link", {"length"}, {"thickness", "range"})
                link = LinkSpec(f"r{fname}{j}", rd.number(lk["length"], f"{jp}.link.length", True),
                                rd.number(lk.get("thickness", 10.0), f"{jp}.link.thickness", True),
                                rd.pair(lk["range"], f"{jp}.link.range", "pixels")
                                if "range" in lk else None)
            joints.append(JointSpec(f"theta{fname}{j}", axis,
                                    rd.pair(jt["limits"], f"{jp}.limits", "degrees"), link))
        n_links = sum(jt.link is not None for jt in joints)
        kps = f.get("keypoints")
        if kps is None:
            kps = [f"{fname}_base"] + [f"{fname}_{jt.link.name}" for jt in joints if jt.link]
        if not isinstance(kps, list) or len(kps) != n_links + 1:
            raise rd.fail(f"{fp}.keypoints", f"expected {n_links + 1} names (base, then the end "
                                             f"of each link), got {kps!r}")
        fingers.append(FingerSpec(fname, rd.point(f["base"], f"{fp}.base"),
                                  rd.vec3(f.get("rotation", [0, 0, 0]), f"{fp}.rotation"),
                                  tuple(joints), tuple(str(k) for k in kps)))
    names = [f.name for f in fingers]
    if len(set(names)) != len(names):
        raise rd.fail("fingers", f"finger names must be unique, got {names}")
    cons = top.get("constraints") or []
    if not isinstance(cons, list) or not all(isinstance(c, str) for c in cons):
        raise rd.fail("constraints", "expected a list of strings like '|theta12 - theta13| <= 10'")
    return ModelSpec(str(top["name"]), palm, tuple(fingers), tuple(cons),
                     str(top.get("wrist_keypoint", "wrist")), source)


def configs_dir() -> Path:
    """The bundled ``configs/`` folder (installed as the package ``torchhand.configs``)."""
    try:
        from importlib.resources import files

        d = Path(str(files("torchhand.configs")))
        if (d / "models").is_dir():
            return d
    except (ImportError, ModuleNotFoundError, TypeError):
        pass
    return _REPO_CONFIGS


def builtin_model_path(name: str) -> Path | None:
    p = configs_dir() / "models" / f"{name}.yaml"
    return p if p.is_file() else None


def load_spec(name_or_path: str | Path) -> ModelSpec:
    """Read a model file (a built-in name such as ``"two_finger"`` or a YAML path)."""
    p = builtin_model_path(str(name_or_path)) if isinstance(name_or_path, str) else None
    path = Path(p or name_or_path)
    if not path.is_file():
        raise ModelFileError(f"{name_or_path}: no such model file or built-in model "
                             f"(built-in: {', '.join(BUILTIN_MODELS)})")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ModelFileError(f"{path}: not valid YAML: " + " ".join(str(e).split())) from None
    return _parse(data, str(path))
