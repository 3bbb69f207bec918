"""Small linear-algebra helpers."""

from __future__ import annotations

from torch import Tensor

__all__ = ["symmetrize"]


def symmetrize(P: Tensor) -> Tensor:
    """(..., n, n) -> 0.5 (P + Pᵀ): removes the asymmetry round-off adds."""
    return 0.5 * (P + P.mT)
