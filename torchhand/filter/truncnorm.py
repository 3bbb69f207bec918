"""Moments of the standard normal truncated to an interval, stable far into the tails.

For ``z ~ N(0, 1)`` restricted to ``lo <= z <= hi`` (either bound may be infinite):

    Z    = Φ(hi) - Φ(lo)
    mean = (φ(lo) - φ(hi)) / Z
    var  = 1 + (lo φ(lo) - hi φ(hi)) / Z - mean²

Evaluated literally this underflows once the interval lies several σ into a tail (digest D2).
We reflect the interval so that it leans to the left (``lo + hi <= 0``) and, when it lies
wholly in the left tail (``hi <= 0``), divide through by φ(hi) and use the Mills ratio
``M(z) = Φ(z)/φ(z) = sqrt(π/2) erfcx(-z/√2)``, which is finite and accurate for ``z <= 0``:

    D = exp((hi² - lo²)/2) ∈ [0, 1],   den = M(hi) - M(lo) D
    mean = (D - 1)/den,                 E[z²] = 1 + (lo D - hi)/den.

With ``lo = -inf`` this is the paper's eq. (25), ``mean = -φ(c)/Φ(c)`` in its stable form.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["truncnorm_moments", "mills_ratio"]

_SQRT_HALF_PI = math.sqrt(math.pi / 2)
_INV_SQRT_2PI = 1.0 / math.sqrt(2 * math.pi)
_INV_SQRT2 = 1.0 / math.sqrt(2)
# Upper bound after reflection: φ(b_max) is far below the dtype's resolution while
# M(b_max) = Φ/φ ≈ sqrt(2π) exp(b²/2) still fits (float32: 5e31 < 3e38; float64: 1e266).
_B_MAX = {torch.float32: 12.0, torch.float64: 35.0, torch.float16: 4.0, torch.bfloat16: 12.0}


def mills_ratio(z: Tensor) -> Tensor:
    """Φ(z)/φ(z) for z <= 0, without underflow: sqrt(π/2) erfcx(-z/√2)."""
    return _SQRT_HALF_PI * torch.special.erfcx(-z * _INV_SQRT2)


def truncnorm_moments(lo: Tensor, hi: Tensor, min_var: float = 1e-12) -> tuple[Tensor, Tensor]:
    """Mean and variance of N(0, 1) truncated to ``[lo, hi]``.

    One formula for every case (about 40 elementwise ops, which matters: the truncation calls
    this once per constraint row). After reflecting so that ``a + b <= 0`` the upper bound is
    clamped (12 in float32, 35 in float64): ``φ`` there is far below the dtype's resolution while
    ``M(b)`` stays finite, so the Mills-ratio form serves the tail and the straddling case alike.

    Args:
        lo: (...) lower bounds in standard deviations; ``-inf`` for none.
        hi: (...) upper bounds, same shape; ``+inf`` for none; ``lo < hi`` expected.
        min_var: floor for the variance (cancellation leaves ≈0 or tiny negatives for intervals
            much narrower than one σ, or far beyond a bound).

    Returns:
        ``(mean, var)``, each shaped like ``lo``. Rows with both bounds infinite give (0, 1).
    """
    unbounded = torch.isinf(lo) & torch.isinf(hi)
    flip = (lo + hi) > 0  # reflect so the interval leans left (NaN for unbounded: no flip)
    a = torch.where(flip, -hi, lo)
    b = torch.where(flip, -lo, hi).clamp(max=_B_MAX[lo.dtype])
    a_fin = torch.isfinite(a)
    a0 = torch.where(a_fin, a, b)  # sanitised: a = -inf gives exp(0) below, zeroed by a_fin
    D = torch.exp(0.5 * (b * b - a0 * a0)) * a_fin  # φ(a)/φ(b) ∈ [0, 1]; 0 for a = -inf
    den = mills_ratio(b) - mills_ratio(a0) * D  # (Φ(b) - Φ(a)) / φ(b)
    mean = (D - 1.0) / den
    var = 1.0 + (a0 * D - b) / den - mean * mean
    mean = torch.where(flip, -mean, mean)
    mean = torch.where(unbounded, torch.zeros_like(mean), mean)
    var = torch.where(unbounded, torch.ones_like(var), var.clamp(min_var, 1.0))
    return mean, var
