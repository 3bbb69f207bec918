"""Project-wide pytest fixtures. Keep this small and model-agnostic; add, don't rewrite."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    """Run a test once per supported floating dtype."""
    return request.param
