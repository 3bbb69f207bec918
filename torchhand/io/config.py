"""The fit config: YAML files and dotted overrides → validated frozen settings dataclasses.

A config file may be partial: the fields it leaves out keep their defaults. Overrides name a
field by its dotted path, ``{"keypoints.hypotheses": 4, "silhouettes.coarse.candidates": 256}``
(from a command line: ``parse_override("keypoints.hypotheses=4")``). The loader is generic: it
walks nested frozen dataclasses through their type hints, so it also reads the experiments'
settings (:func:`load_experiment`).

Every problem is one line naming the file (``override`` for overrides), the dotted field and
what was expected::

    fit.yaml: keypoints.hypothesis: unknown field; did you mean 'hypotheses'?
    fit.yaml: batch: wrong type; expected an integer, got 'eight'
    override: keypoints.hypotheses: expected an int >= 1, got 0

The resolved config is written next to the results (:func:`dump_config`); its
:func:`config_hash` tells whether earlier results were made with the same settings.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import os
import re
import tempfile
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
import yaml

from ..model.spec import configs_dir
from ..track import PipelineConfig
from ..tracker import TrackerConfig

__all__ = ["ConfigError", "FitConfig", "builtin_config", "config_hash", "config_to_dict",
           "dump_config", "load_config", "load_experiment", "parse_override", "with_overrides"]

T = TypeVar("T")
OVERRIDE = "override"  # the "file" named by errors in overrides


class ConfigError(ValueError):
    """A config file or override has an unknown field or a bad value (one-line message)."""


def _keypoint_tracker() -> TrackerConfig:
    # the first pose comes from the palm landmarks alone (torchhand.fitting.keypoints): the
    # joint angles are unknown, the palm pose roughly known
    return TrackerConfig(hypotheses=1, init_angle_std_deg=30.0, init_quat_std=0.05,
                         init_translation_std=5.0)


def _offline_pipeline() -> PipelineConfig:
    # every frame of a data set is at hand: the backward pass reaches the first frames from a
    # settled track (candidate recall ~+0.04 on hands not made of the model's primitives)
    return PipelineConfig(offline=True)


@dataclass(frozen=True)
class FitConfig:
    """Settings of ``torchhand fit``: which model, how to batch, and every filter setting."""

    model: str = "two_finger"
    """built-in model name (``two_finger``, ``five_finger``) or the path of a model file."""
    batch: int = 64
    """sequences fitted together in one batched filter call (>= 1); results do not depend on
    it, memory and speed do."""
    dtype: str = "float64"
    """floating dtype of the filter, ``"float32"`` or ``"float64"``."""
    threads: int = 0
    """torch threads per worker (0: leave torch's default)."""
    save_cov: bool = False
    """also write each frame's full covariance ``cov (T, n, n)`` into the result files."""
    focal_px: float = 0.0
    """the camera's focal length (px of the input): a pinhole camera, nearer parts of the hand
    looking larger (0: weak perspective, the paper's camera, for a hand far from the camera
    against its size)."""
    principal_point: tuple[float, float] | None = None
    """with ``focal_px``: the pinhole's principal point (x, y) px; null: each mask sequence's
    image centre ``((W - 1) / 2, (H - 1) / 2)``. Keypoint input needs it given."""
    focal_candidates_px: tuple[float, ...] = ()
    """keypoint input from an unknown camera: each sequence is fitted with each of these focal
    lengths (px; 0: weak perspective), e.g. ``[0, 500, 350, 250, 180]``, and keeps the fit
    whose keypoints lie nearest its own (RMS from frame 10 on); ``focal_px`` is then not used.
    Needs ``principal_point``. Mask input refuses it: its silhouette energies do not tell the
    focal lengths apart."""
    use: str = "auto"
    """which input of a sequence to fit: ``"auto"`` (keypoints where a file has them, else its
    masks), ``"keypoints"`` or ``"masks"`` (a file without it fails)."""
    keypoints: TrackerConfig = field(default_factory=_keypoint_tracker)
    """settings of the filter for keypoint input: noise levels, thresholds and the hypothesis
    capacity (1: one EKF per sequence)."""
    silhouettes: PipelineConfig = field(default_factory=_offline_pipeline)
    """settings of the silhouette pipeline: features, coarse search (``coarse.candidates``),
    observations and its own tracker (``tracker.hypotheses``). A data-set fit has every frame
    at hand, so it fits offline (``offline``: a forward and a backward pass) unless told not
    to."""

    def __post_init__(self):
        if not (isinstance(self.model, str) and self.model):
            raise ValueError(f"FitConfig.model: expected a model name or file path, got "
                             f"{self.model!r}")
        for name, lo in (("batch", 1), ("threads", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"FitConfig.{name}: expected an int >= {lo}, got {v!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"FitConfig.dtype: expected 'float32' or 'float64', got "
                             f"{self.dtype!r}")
        f = self.focal_px
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 <= f < math.inf:
            raise ValueError(f"FitConfig.focal_px: expected a focal length >= 0 px (0: weak "
                             f"perspective), got {f!r}")
        pp = self.principal_point
        if pp is not None and not (len(pp) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in pp)):
            raise ValueError(f"FitConfig.principal_point: expected null or (x, y) px, got "
                             f"{pp!r}")
        fc = self.focal_candidates_px
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < math.inf
                   for v in fc) or len(set(fc)) != len(fc):
            raise ValueError(f"FitConfig.focal_candidates_px: expected distinct focal lengths "
                             f">= 0 px (0: weak perspective), got {list(fc)!r}")
        if fc and pp is None:
            raise ValueError("FitConfig.focal_candidates_px: needs principal_point ([x, y] px) "
                             "too: keypoints carry no image size to take its centre from")
        if self.use not in ("auto", "keypoints", "masks"):
            raise ValueError(f"FitConfig.use: expected 'auto', 'keypoints' or 'masks', got "
                             f"{self.use!r}")
        if not isinstance(self.save_cov, bool):
            raise TypeError(f"FitConfig.save_cov: expected true or false, got {self.save_cov!r}")
        for name, cls in (("keypoints", TrackerConfig), ("silhouettes", PipelineConfig)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"FitConfig.{name}: expected a {cls.__name__}, got "
                                 f"{type(getattr(self, name)).__name__}")


# ------------------------------------------------------------------------------ public API
def load_config(path: str | Path | None = None,
                overrides: Mapping[str, Any] | Iterable[str] | None = None) -> FitConfig:
    """The fit config: defaults, then the YAML file ``path`` (partial is fine; a built-in name
    such as ``"fit/keypoints"`` works too), then ``overrides`` (dotted field paths → values, or
    ``"KEY=VALUE"`` strings). Raises :class:`ConfigError`."""
    return _load(FitConfig, path, overrides)


def load_experiment(path: str | Path | None, cls: type[T],
                    overrides: Mapping[str, Any] | Iterable[str] | None = None) -> T:
    """Settings of an experiment (``cls``: a frozen settings dataclass such as
    ``PaperExperiment``), read like :func:`load_config`."""
    if not (isinstance(cls, type) and is_dataclass(cls)):
        raise TypeError(f"load_experiment: cls: expected a dataclass type, got {cls!r}")
    return _load(cls, path, overrides)


def with_overrides(cfg: T, overrides: Mapping[str, Any] | Iterable[str]) -> T:
    """``cfg`` (a settings dataclass) with ``overrides`` applied as :func:`load_config`
    applies them (dotted field paths → values, or ``"KEY=VALUE"`` strings), checked alike.
    Raises :class:`ConfigError`."""
    cls = type(cfg)
    if not is_dataclass(cfg) or isinstance(cfg, type):
        raise TypeError(f"with_overrides: cfg: expected a settings dataclass, got {cls!r}")
    if not overrides:
        return cfg
    data = _nest(overrides)
    _check_keys(cls, data, "", OVERRIDE)
    return _build(cls, data, cfg, "", OVERRIDE)


def parse_override(text: str) -> tuple[str, Any]:
    """``"keypoints.hypotheses=4"`` → ``("keypoints.hypotheses", 4)``; the value is read as
    YAML (``true``, ``0.5``, ``[1, 2]``, ``null``; anything else stays a string)."""
    key, eq, raw = str(text).partition("=")
    key = key.strip()
    if not eq or not _KEY.fullmatch(key):
        raise ConfigError(f"{OVERRIDE}: expected KEY=VALUE such as 'keypoints.hypotheses=4', "
                          f"got {text!r}")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as e:
        raise ConfigError(f"{OVERRIDE}: {key}: not valid YAML; expected a YAML value, got "
                          f"{raw!r} ({' '.join(str(e).split())})") from None
    return key, value


def config_to_dict(cfg: Any) -> dict:
    """``cfg`` (a settings dataclass) as plain YAML/JSON-safe types: nested dicts, lists for
    tuples, dtypes as names, floats as floats."""
    if not (is_dataclass(cfg) and not isinstance(cfg, type)):
        raise TypeError(f"config_to_dict: expected a settings dataclass, got "
                        f"{type(cfg).__name__}")
    return _plain(cfg)


def dump_config(cfg: Any, path: str | Path) -> Path:
    """Write ``cfg`` as YAML to ``path`` atomically (a temporary file, then ``os.replace``);
    ``load_config(dump_config(cfg, p)) == cfg``. Returns the path."""
    path = Path(path)
    text = (f"# {type(cfg).__name__}, resolved; config_hash {config_hash(cfg)}\n"
            + yaml.dump(config_to_dict(cfg), Dumper=_Dumper, sort_keys=False,
                        default_flow_style=False, allow_unicode=True, width=100))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def config_hash(cfg: Any, exclude: Iterable[str] = ()) -> str:
    """First 16 hex digits of the SHA-256 of ``cfg``'s canonical JSON (sorted keys, no
    spaces). ``exclude``: dotted fields left out (settings that do not change results)."""
    d = config_to_dict(cfg)
    for key in exclude:
        *head, last = key.split(".")
        node = d
        for part in head:
            node = node.get(part) if isinstance(node, dict) else None
        if not (isinstance(node, dict) and last in node):
            raise KeyError(f"config_hash: exclude: no field {key!r} in {type(cfg).__name__}")
        del node[last]
    text = json.dumps(d, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def builtin_config(name: str) -> Path:
    """The shipped config ``name`` (``"fit/keypoints"`` → ``.../configs/fit/keypoints.yaml``),
    from the installed package ``torchhand.configs`` or the source tree."""
    root = configs_dir()
    rel = name if name.endswith((".yaml", ".yml")) else f"{name}.yaml"
    p = root / rel
    if ".." not in Path(rel).parts and p.is_file():
        return p
    known = sorted(str(q.relative_to(root).with_suffix("")) for q in root.glob("*/*.yaml")
                   if q.parent.name != "models")
    raise ConfigError(f"{name}: no such built-in config; expected one of "
                      f"{', '.join(known) or '(none)'}, got {name!r}")


# ------------------------------------------------------------------------------ the loader
_KEY = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|[-+]?(inf|infinity)|nan",
                     re.IGNORECASE)


def _load(cls: type[T], path, overrides) -> T:
    cfg = cls()
    if path is not None:
        src, data = _read(path)
        if data is None:  # an empty file: all defaults
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(f"{src}: expected a mapping of fields ({', '.join(_names(cls))}), "
                              f"got {type(data).__name__}")
        _check_keys(cls, data, "", src)
        cfg = _build(cls, data, cfg, "", src)
    # all at once: two settings checked against each other (coarse.keep <= candidates) may
    # have to change together
    return with_overrides(cfg, overrides) if overrides else cfg


def _resolve(path: str | Path) -> Path:
    p = Path(path)
    if not p.is_file() and isinstance(path, str) and not p.suffix:
        try:
            return builtin_config(path)
        except ConfigError:
            pass
    return p


class _Dumper(yaml.SafeDumper):
    """Mappings as blocks, lists on one line (``cycles: [1.1, 2.0]``)."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence(
    "tag:yaml.org,2002:seq", v, flow_style=True))


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe loader that refuses a key given twice (PyYAML would keep the last silently)."""


def _construct_mapping(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if not isinstance(key, typing.Hashable):
            continue  # SafeLoader's own error names it
        if key in seen:
            raise ConfigError(f"{loader.name}: {key}: given twice (line "
                              f"{key_node.start_mark.line + 1}); expected each field once")
        seen.add(key)
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
                                 _construct_mapping)


def _read(path: str | Path) -> tuple[str, Any]:
    p = _resolve(path)
    src = str(p)
    if not p.is_file():
        raise ConfigError(f"{src}: no such config file")
    try:
        loader = _UniqueKeyLoader(p.read_text(encoding="utf-8"))
        loader.name = src
        try:
            return src, loader.get_single_data()
        finally:
            loader.dispose()
    except yaml.YAMLError as e:
        raise ConfigError(f"{src}: not valid YAML: {' '.join(str(e).split())}") from None


def _nest(overrides: Mapping[str, Any] | Iterable[str]) -> dict:
    """Dotted overrides → one nested mapping (later keys win)."""
    items = (overrides.items() if isinstance(overrides, Mapping)
             else [parse_override(s) for s in overrides])
    out: dict = {}
    for key, value in items:
        if not (isinstance(key, str) and _KEY.fullmatch(key)):
            raise ConfigError(f"{OVERRIDE}: {key!r}: bad field path; expected dotted names "
                              f"such as 'keypoints.hypotheses', got {key!r}")
        *head, last = key.split(".")
        node = out
        for part in head:
            sub = node.get(part)
            if is_dataclass(sub) and not isinstance(sub, type):
                sub = {f.name: getattr(sub, f.name) for f in fields(sub) if f.init}
            if not isinstance(sub, dict):
                sub = {}
            node[part] = sub
            node = sub
        node[last] = value
    return out


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _names(cls: type) -> list[str]:
    return [f.name for f in fields(cls) if f.init]


def _join(path: str, name: Any) -> str:
    return f"{path}.{name}" if path else str(name)


def _settings_class(tp: Any) -> type | None:
    """The dataclass ``tp`` is, or the one dataclass in an Optional/Union."""
    if isinstance(tp, type) and is_dataclass(tp):
        return tp
    if _is_union(tp):
        dcs = [a for a in typing.get_args(tp) if isinstance(a, type) and is_dataclass(a)]
        return dcs[0] if len(dcs) == 1 else None
    return None


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) is typing.Union or isinstance(tp, types.UnionType)


def _check_keys(cls: type, data: Mapping, path: str, src: str) -> None:
    """Unknown fields anywhere in ``data`` first: a misspelt key is the likelier story."""
    names, hints = _names(cls), _hints(cls)
    for key in data:
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = (f"did you mean {close[0]!r}?" if close
                    else f"expected one of {', '.join(names)}")
            raise ConfigError(f"{src}: {_join(path, key)}: unknown field; {hint}")
    for key, value in data.items():
        sub = _settings_class(hints[key])
        if sub is not None and isinstance(value, Mapping):
            _check_keys(sub, value, _join(path, key), src)


def _build(cls: type[T], data: Mapping, base: T, path: str, src: str) -> T:
    """``base`` with the fields in ``data`` replaced (nested mappings merge into the nested
    settings); the dataclasses' own checks are reported as ``src: dotted.field: ...``."""
    hints = _hints(cls)
    changes = {key: _convert(hints[key], value, getattr(base, key), _join(path, key), src)
               for key, value in data.items()}
    try:
        return dataclasses.replace(base, **changes)
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise _rephrase(e, cls, path, src) from None


def _rephrase(e: Exception, cls: type, path: str, src: str) -> ConfigError:
    """``TrackerConfig.hypotheses: expected ...`` → ``src: keypoints.hypotheses: expected ...``."""
    msg = " ".join(str(e).split()).rstrip(".")
    names = _names(cls)
    m = re.match(rf"{re.escape(cls.__name__)}\.(\w+)(.*)", msg)
    if m and m.group(1) in names:
        return _at(src, _join(path, m.group(1)), m.group(1), m.group(2))
    m = re.match(rf"{re.escape(cls.__name__)}\b:?\s*(.*)", msg)
    if m:
        msg = m.group(1)
    m = re.match(r"(\w+)\b(.*)", msg)
    if m and m.group(1) in names:  # "seeds must be >= 1 ...", "dtype: expected ..."
        return _at(src, _join(path, m.group(1)), m.group(1), m.group(2))
    return ConfigError(f"{src}: {path}: {msg}" if path else f"{src}: {msg}")


def _at(src: str, where: str, name: str, rest: str) -> ConfigError:
    # "keep (9) must not exceed ..." keeps its subject: "src: coarse.keep: keep (9) must ..."
    rest = rest[1:].lstrip() if rest.startswith(":") else name + rest
    return ConfigError(f"{src}: {where}: {rest}")


def _fail(src: str, path: str, expected: str, value: Any) -> ConfigError:
    return ConfigError(f"{src}: {path}: wrong type; expected {expected}, got {value!r}")


def _convert(tp: Any, value: Any, base: Any, path: str, src: str) -> Any:
    """``value`` (from YAML or an override) as a value of the field type ``tp``."""
    if tp is Any:
        return value
    if _is_union(tp):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _convert(options[0], value, base, path, src)
        for a in options:
            try:
                return _convert(a, value, base, path, src)
            except ConfigError:
                continue
        raise _fail(src, path, " or ".join(_form(a) for a in args), value)
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        if any(value == a and type(value) is type(a) for a in typing.get_args(tp)):
            return value
        raise ConfigError(f"{src}: {path}: not an allowed value; expected {_form(tp)}, "
                          f"got {value!r}")
    if origin in (tuple, list):
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)):
            raise _fail(src, path, _form(tp), value)
        args = typing.get_args(tp)
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(f"{src}: {path}: wrong length; expected {_form(tp)}, "
                                  f"got {list(value)!r}")
            items = [_convert(a, v, None, f"{path}[{i}]", src)
                     for i, (a, v) in enumerate(zip(args, value))]
        else:
            a = args[0] if args else Any
            items = [_convert(a, v, None, f"{path}[{i}]", src) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise _fail(src, path, "a mapping", value)
        kt, vt = typing.get_args(tp) or (Any, Any)
        return {_convert(kt, k, None, f"{path}.{k}", src):
                _convert(vt, v, None, _join(path, k), src) for k, v in value.items()}
    if isinstance(tp, type) and is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            start = base if isinstance(base, tp) else tp()
            _check_keys(tp, value, path, src)
            return _build(tp, value, start, path, src)
        raise _fail(src, path, f"a mapping of {tp.__name__} fields", value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _fail(src, path, "true or false", value)
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _fail(src, path, "an integer", value)
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
            return float(value)  # YAML 1.1 reads 1e-4 (no dot) as a string
        raise _fail(src, path, "a number", value)
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, os.PathLike):
            return os.fspath(value)
        raise _fail(src, path, "a string", value)
    if tp is torch.dtype:
        if isinstance(value, torch.dtype):
            return value
        if isinstance(value, str):
            d = getattr(torch, value.strip().removeprefix("torch."), None)
            if isinstance(d, torch.dtype) and d.is_floating_point:
                return d
        raise _fail(src, path, "a floating dtype such as 'float32' or 'float64'", value)
    if isinstance(tp, type) and not isinstance(value, tp):
        raise _fail(src, path, _form(tp), value)
    return value


def _form(tp: Any) -> str:
    """How a value of type ``tp`` is written, for messages."""
    if tp is type(None):
        return "null"
    if _is_union(tp):
        return " or ".join(_form(a) for a in typing.get_args(tp))
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (tuple, list):
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            return f"a list of {len(args)} ({', '.join(_form(a) for a in args)})"
        return f"a list of ({_form(args[0]) if args else 'values'})"
    if isinstance(tp, type) and is_dataclass(tp):
        return f"a mapping of {tp.__name__} fields"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            torch.dtype: "a dtype name"}.get(tp, getattr(tp, "__name__", str(tp)))


def _plain(v: Any, tp: Any = Any) -> Any:
    if is_dataclass(v) and not isinstance(v, type):
        hints = _hints(type(v))
        return {f.name: _plain(getattr(v, f.name), hints.get(f.name, Any))
                for f in fields(v) if f.init}
    if isinstance(v, (tuple, list)):
        args = typing.get_args(tp) if typing.get_origin(tp) in (tuple, list) else ()
        fixed = args and not (len(args) == 2 and args[1] is Ellipsis) and len(args) == len(v)
        return [_plain(x, args[i] if fixed else (args[0] if args else Any))
                for i, x in enumerate(v)]
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, torch.dtype):
        return str(v).removeprefix("torch.")
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if isinstance(v, int) and not isinstance(v, bool) and _wants_float(tp):
        return float(v)  # 1 and 1.0 are one setting: one hash
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise TypeError(f"config_to_dict: a value of type {type(v).__name__} has no YAML form, "
                    f"got {v!r}")


def _wants_float(tp: Any) -> bool:
    if tp is float:
        return True
    return _is_union(tp) and float in typing.get_args(tp) and int not in typing.get_args(tp)
