"""The built wheel carries the bundled model and config files and every subpackage (a plain
``pip install`` must find them)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import torchhand
from torchhand.model.spec import BUILTIN_MODELS, configs_dir

ROOT = Path(__file__).resolve().parents[2]


def test_builtin_models_resolve_from_the_package():
    for name in BUILTIN_MODELS:
        assert (configs_dir() / "models" / f"{name}.yaml").is_file()
        assert torchhand.load_model(name).name == name


@pytest.mark.slow
def test_wheel_contains_model_files(tmp_path: Path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path),
                    str(ROOT)], check=True, capture_output=True)
    (whl,) = tmp_path.glob("torchhand-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    for name in BUILTIN_MODELS:
        assert f"torchhand/configs/models/{name}.yaml" in names
    assert "torchhand/reference/numpy_hand.py" in names
    for cfg in ("fit/keypoints", "fit/silhouettes", "experiments/paper", "experiments/silhouettes"):
        assert f"torchhand/configs/{cfg}.yaml" in names
    for mod in ("io/inputs", "io/config", "fitting/dataset", "fitting/engines", "data", "plots",
                "cli/__main__"):
        assert f"torchhand/{mod}.py" in names
