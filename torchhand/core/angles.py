"""Angle differences."""

from __future__ import annotations

import math

from torch import Tensor

__all__ = ["wrap_angle"]


def wrap_angle(a: Tensor) -> Tensor:
    """Angles (rad) to [-π, π): the difference of two angles as the shorter turn."""
    return (a + math.pi).remainder(2 * math.pi) - math.pi
