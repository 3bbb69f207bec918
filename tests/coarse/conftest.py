"""Shared fixtures of the coarse-stage tests."""

from __future__ import annotations

import pytest

from torchhand.model import load_model


@pytest.fixture(scope="module")
def model():
    return load_model("two_finger")
