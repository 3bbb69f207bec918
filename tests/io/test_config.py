"""The fit config: defaults, partial files, dotted overrides, one-line errors, round trip, hash,
and every shipped config file."""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from torchhand.experiments.paper import PaperExperiment
from torchhand.experiments.silhouettes import SilhouetteExperiment
from torchhand.io.config import (
    ConfigError,
    FitConfig,
    builtin_config,
    config_hash,
    config_to_dict,
    dump_config,
    load_config,
    load_experiment,
    parse_override,
    with_overrides,
)
from torchhand.synth import Motion
from torchhand.track import PipelineConfig
from torchhand.tracker import TrackerConfig


def _write(tmp_path: Path, text: str, name: str = "fit.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _error(*args, **kwargs) -> str:
    with pytest.raises(ConfigError) as e:
        load_config(*args, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_defaults():
    cfg = load_config()
    assert cfg == FitConfig()
    assert cfg.model == "two_finger" and cfg.batch == 64 and cfg.dtype == "float64"
    assert cfg.threads == 0 and cfg.save_cov is False
    assert cfg.keypoints == TrackerConfig(hypotheses=1, init_angle_std_deg=30.0, init_quat_std=0.05,
                                          init_translation_std=5.0)
    assert cfg.silhouettes == PipelineConfig(offline=True)  # a data set's frames are at hand


def test_empty_file_is_the_defaults(tmp_path):
    assert load_config(_write(tmp_path, "# nothing\n")) == FitConfig()


def test_partial_file_keeps_the_other_defaults(tmp_path):
    p = _write(tmp_path, "model: five_finger\nkeypoints:\n  hypotheses: 3\n  point_std: 2\n"
                         "silhouettes:\n  coarse: {candidates: 128}\n  tracker: {hypotheses: 6}\n")
    cfg = load_config(p)
    assert cfg.model == "five_finger" and cfg.batch == 64
    assert cfg.keypoints == replace(FitConfig().keypoints, hypotheses=3, point_std=2.0)
    assert isinstance(cfg.keypoints.point_std, float)
    # a nested mapping merges into that field's own default, not the class default
    sil = PipelineConfig()
    assert cfg.silhouettes.tracker == dataclasses.replace(sil.tracker, hypotheses=6)
    assert cfg.silhouettes.coarse == dataclasses.replace(sil.coarse, candidates=128)
    assert cfg.silhouettes.features == sil.features


def test_nested_override_after_the_file(tmp_path):
    p = _write(tmp_path, "batch: 16\nkeypoints: {hypotheses: 3}\n")
    cfg = load_config(p, {"keypoints.hypotheses": 4, "batch": 8,
                          "silhouettes.coarse.candidates": 256,
                          "silhouettes.features.dtype": "float64"})
    assert cfg.batch == 8 and cfg.keypoints.hypotheses == 4
    assert cfg.silhouettes.coarse.candidates == 256
    assert cfg.silhouettes.features.dtype is torch.float64
    # overrides are applied together: a pair checked against each other may change at once
    cfg = load_config(None, {"silhouettes.coarse.candidates": 4, "silhouettes.coarse.keep": 2})
    assert (cfg.silhouettes.coarse.candidates, cfg.silhouettes.coarse.keep) == (4, 2)
    # command-line strings
    cfg = load_config(None, ["keypoints.prune_weight=1e-5", "save_cov=true"])
    assert cfg.keypoints.prune_weight == 1e-5 and cfg.save_cov is True


def test_builtin_name_as_path():
    assert load_config("fit/keypoints") == load_config(builtin_config("fit/keypoints"))


def test_misspelt_field_names_file_field_and_suggestion(tmp_path):
    p = _write(tmp_path, "batch: 8\nkeypoints:\n  hypothesis: 4\n")
    msg = _error(p)
    assert msg == f"{p}: keypoints.hypothesis: unknown field; did you mean 'hypotheses'?"
    msg = _error(None, {"silhouettes.coarse.candidate": 3})
    assert msg == "override: silhouettes.coarse.candidate: unknown field; did you mean " \
                  "'candidates'?"


def test_unknown_field_without_close_match_lists_the_fields(tmp_path):
    msg = _error(_write(tmp_path, "zzzzzz: 1\n"))
    assert "zzzzzz: unknown field; expected one of model, batch, dtype" in msg


def test_misspelt_key_reported_before_a_bad_value(tmp_path):
    msg = _error(_write(tmp_path, "batch: -1\nsilhouettes: {coarse: {keeep: 3}}\n"))
    assert "silhouettes.coarse.keeep: unknown field; did you mean 'keep'?" in msg


@pytest.mark.parametrize("text, field, expected, got", [
    ("batch: eight\n", "batch", "an integer", "'eight'"),
    ("batch: 2.5\n", "batch", "an integer", "2.5"),
    ("save_cov: 1\n", "save_cov", "true or false", "1"),
    ("keypoints: {point_std: abc}\n", "keypoints.point_std", "a number", "'abc'"),
    ("keypoints: {truncate: yes please}\n", "keypoints.truncate", "true or false",
     "'yes please'"),
    ("model: 3\n", "model", "a string", "3"),
    ("keypoints: 4\n", "keypoints", "a mapping of TrackerConfig fields", "4"),
    ("silhouettes: {features: {dtype: int8}}\n", "silhouettes.features.dtype",
     "a floating dtype", "'int8'"),
])
def test_wrong_type(tmp_path, text, field, expected, got):
    p = _write(tmp_path, text)
    msg = _error(p)
    assert msg.startswith(f"{p}: {field}: wrong type; expected {expected}")
    assert msg.endswith(f"got {got}")


def test_value_rejected_by_the_dataclass_itself(tmp_path):
    p = _write(tmp_path, "keypoints: {hypotheses: 0}\n")
    assert _error(p) == f"{p}: keypoints.hypotheses: expected an int >= 1, got 0"
    assert _error(None, {"silhouettes.tracker.point_std": -1.0}) == \
        "override: silhouettes.tracker.point_std: expected a number >= 0, got -1.0"
    assert _error(None, {"batch": 0}) == "override: batch: expected an int >= 1, got 0"
    assert _error(None, {"dtype": "float16"}) == \
        "override: dtype: expected 'float32' or 'float64', got 'float16'"
    msg = _error(None, {"silhouettes.coarse.keep": 100})
    assert msg.startswith("override: silhouettes.coarse.keep: keep (100) must not exceed")
    msg = _error(None, {"silhouettes.features.smooth_sigma": 0.1})
    assert msg.startswith("override: silhouettes.features.smooth_sigma: expected >= 0.5")


def test_file_problems(tmp_path):
    missing = tmp_path / "nope.yaml"
    assert _error(missing) == f"{missing}: no such config file"
    p = _write(tmp_path, "batch: [1, 2\n")
    assert _error(p).startswith(f"{p}: not valid YAML:")
    p = _write(tmp_path, "- 1\n- 2\n")
    assert _error(p).startswith(f"{p}: expected a mapping of fields")
    p = _write(tmp_path, "batch: 1\nbatch: 2\n")
    assert _error(p).startswith(f"{p}: batch: given twice (line 2)")


def test_parse_override():
    assert parse_override("keypoints.hypotheses=4") == ("keypoints.hypotheses", 4)
    assert parse_override("save_cov=true") == ("save_cov", True)
    assert parse_override("model = five_finger") == ("model", "five_finger")
    assert parse_override("model=path/to/hand.yaml") == ("model", "path/to/hand.yaml")
    assert parse_override("keypoints.point_std=0.5") == ("keypoints.point_std", 0.5)
    assert parse_override("motion.cycles=[1, 2]") == ("motion.cycles", [1, 2])
    for bad in ("keypoints.hypotheses", "=4", "a..b=1"):
        with pytest.raises(ConfigError, match="^override: expected KEY=VALUE"):
            parse_override(bad)


def test_round_trip(tmp_path):
    cfg = load_config(None, {"model": "five_finger", "batch": 3, "save_cov": True,
                             "keypoints.hypotheses": 2, "keypoints.prune_weight": 1e-7,
                             "silhouettes.features.dtype": "float64",
                             "silhouettes.coarse.candidates": 100})
    p = dump_config(cfg, tmp_path / "out" / "config.yaml")
    assert p == tmp_path / "out" / "config.yaml"
    assert load_config(p) == cfg
    assert [q.name for q in p.parent.iterdir()] == ["config.yaml"]  # no temporary file left
    assert load_config(dump_config(FitConfig(), tmp_path / "d.yaml")) == FitConfig()
    exp = load_experiment(None, PaperExperiment, {"motion.cycles": [1.0, 1.5], "seeds": 3})
    assert load_experiment(dump_config(exp, tmp_path / "e.yaml"), PaperExperiment) == exp


def test_config_to_dict_is_plain():
    d = config_to_dict(FitConfig(keypoints=TrackerConfig(point_std=1, hypotheses=1)))
    assert d["keypoints"]["point_std"] == 1.0 and isinstance(d["keypoints"]["point_std"], float)
    assert d["silhouettes"]["features"]["dtype"] == "float32"
    m = config_to_dict(PaperExperiment())["motion"]
    assert m["base_quat"] == [0.0, 1.0, 0.0, 0.0] and isinstance(m["base_quat"], list)


def test_hash_stable_and_sensitive():
    h = config_hash(FitConfig())
    assert len(h) == 16 and int(h, 16) >= 0
    assert config_hash(load_config()) == h
    # 1 and 1.0 are one setting
    assert config_hash(FitConfig(keypoints=replace(FitConfig().keypoints, point_std=1))) == h
    assert config_hash(load_config(None, {"keypoints.point_std": 1.5})) != h
    assert config_hash(load_config(None, {"silhouettes.coarse.candidates": 65})) != h
    assert config_hash(load_config(None, {"threads": 2}), exclude=("threads",)) == \
        config_hash(FitConfig(), exclude=("threads",))


def test_load_experiment_overrides_nested_fields():
    exp = load_experiment(None, PaperExperiment, {"tracker.hypotheses": 2, "seeds": 5,
                                                  "motion.wrist": [100, 200]})
    assert exp.seeds == 5 and exp.tracker.hypotheses == 2 and exp.tracker.iterations == 3
    assert exp.motion == dataclasses.replace(Motion(), wrist=(100.0, 200.0))
    with pytest.raises(ConfigError, match=r"^override: motion.cycles: wrong length"):
        load_experiment(None, PaperExperiment, {"motion.cycles": [1]})
    with pytest.raises(ConfigError, match=r"^override: frames: frames must be >= 21"):
        load_experiment(None, PaperExperiment, {"frames": 5})
    exp = load_experiment(None, SilhouetteExperiment, {"models": ["five_finger"]})
    assert exp.models == ("five_finger",)


def test_with_overrides_applies_to_a_given_config_and_checks_alike():
    """Overrides on top of a config built elsewhere (a script's options): the fields named
    change, every other field keeps the given config's value (not the default), and a bad
    field or value is refused as in a file."""
    base = SilhouetteExperiment(seeds=7, pipeline=PipelineConfig(offline=True))
    exp = with_overrides(base, ["pipeline.track_palm_turns=16", "pipeline.coarse.keep=8"])
    assert exp.seeds == 7 and exp.pipeline.offline
    assert exp.pipeline.track_palm_turns == 16 and exp.pipeline.coarse.keep == 8
    assert exp.pipeline.coarse.candidates == base.pipeline.coarse.candidates
    assert with_overrides(base, []) is base
    with pytest.raises(ConfigError, match=r"^override: pipeline.track_palm_turn: unknown field; "
                                          r"did you mean 'track_palm_turns'"):
        with_overrides(base, ["pipeline.track_palm_turn=16"])
    with pytest.raises(ConfigError, match=r"^override: pipeline.track_palm_turns"):
        with_overrides(base, {"pipeline.track_palm_turns": -1})
    with pytest.raises(TypeError, match="with_overrides: cfg: expected a settings dataclass"):
        with_overrides(SilhouetteExperiment, ["seeds=3"])


_SHIPPED = {
    "fit/keypoints": (FitConfig, FitConfig(model="five_finger")),
    "fit/silhouettes": (FitConfig, FitConfig()),
    "experiments/paper": (PaperExperiment, PaperExperiment()),
    "experiments/silhouettes": (SilhouetteExperiment, SilhouetteExperiment()),
}


@pytest.mark.parametrize("name", sorted(_SHIPPED))
def test_shipped_config_loads_and_equals_its_defaults(name):
    cls, expected = _SHIPPED[name]
    p = builtin_config(name)
    assert p.is_file() and p.name == f"{Path(name).name}.yaml"
    assert load_experiment(p, cls) == expected


def test_every_shipped_config_is_known():
    root = builtin_config("fit/keypoints").parents[1]
    found = {f"{q.parent.name}/{q.stem}" for d in ("fit", "experiments")
             for q in (root / d).glob("*.yaml")}
    assert found == set(_SHIPPED)


def test_builtin_config_unknown_name():
    with pytest.raises(ConfigError, match="no such built-in config; expected one of .*"
                                          "fit/keypoints"):
        builtin_config("fit/nope")
