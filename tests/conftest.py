"""Project-wide pytest fixtures. Keep this small and model-agnostic; add, don't rewrite."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    """Run a test once per supported floating dtype."""
    return request.param


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    """The tests use small batched matrices: on a shared 2-core box a second OpenMP thread only
    contends (one batched solve was seen to stall for seconds), so run them on one thread."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
