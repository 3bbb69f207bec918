"""Tolerances for comparing two computations of the same quantity, per dtype.

``TOL[dtype]`` holds ``rtol``/``atol`` for ``torch.testing.assert_close(..., **TOL[dtype])`` when
the two sides differ only by round-off in well-conditioned, O(1)-scaled code (e.g. a batched call
against one-at-a-time calls, or two algebraically equal formulas). Comparisons against an
external reference state their own tolerances at the call site.
"""

from __future__ import annotations

import torch

TOL: dict[torch.dtype, dict[str, float]] = {
    torch.float32: {"rtol": 1e-5, "atol": 1e-5},
    torch.float64: {"rtol": 1e-10, "atol": 1e-10},
}

__all__ = ["TOL"]
