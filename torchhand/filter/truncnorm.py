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


def mills_ratio(z: Tensor) -> Tensor:
    """Φ(z)/φ(z) for z <= 0, without underflow: sqrt(π/2) erfcx(-z/√2)."""
    return _SQRT_HALF_PI * torch.special.erfcx(-z * _INV_SQRT2)


def truncnorm_moments(lo: Tensor, hi: Tensor, min_var: float = 1e-12) -> tuple[Tensor, Tensor]:
    """Mean and variance of N(0, 1) truncated to ``[lo, hi]``.

    Args:
        lo: (...) lower bounds in standard deviations; ``-inf`` for none.
        hi: (...) upper bounds, same shape; ``+inf`` for none; ``lo < hi`` expected.
        min_var: floor for the variance (cancellation leaves ≈0 or tiny negatives for intervals
            much narrower than one σ, or far beyond a bound).

    Returns:
        ``(mean, var)``, each shaped like ``lo``. Rows with both bounds infinite give (0, 1).
    """
    unbounded = torch.isinf(lo) & torch.isinf(hi)
    lo = torch.where(unbounded, torch.full_like(lo, -1.0), lo)
    hi = torch.where(unbounded, torch.full_like(hi, 1.0), hi)
    flip = (lo + hi) > 0  # reflect so the interval leans left: a + b <= 0
    a = torch.where(flip, -hi, lo)
    b = torch.where(flip, -lo, hi)
    a_fin = torch.isfinite(a)
    a0 = torch.where(a_fin, a, torch.zeros_like(a))  # a·φ(a) -> 0 as a -> -inf

    # Tail branch (b <= 0): Mills-ratio form; sanitise b so the other branch cannot overflow.
    bt = torch.clamp(b, max=0.0)
    at = torch.minimum(a, bt)
    D = torch.where(a_fin, torch.exp(0.5 * (bt * bt - a0 * a0)), torch.zeros_like(a))
    den = mills_ratio(bt) - mills_ratio(torch.where(a_fin, at, torch.full_like(at, -1.0))) * D
    den = torch.where(a_fin, den, mills_ratio(bt))
    mean_t = (D - 1.0) / den
    ez2_t = 1.0 + (a0 * D - bt) / den

    # Straddling branch (a < -b < 0 < b): direct form, Z >= erf(b/√2) > 0.
    bs = torch.clamp(b, min=torch.finfo(b.dtype).tiny)
    Z = 0.5 * (torch.erf(bs * _INV_SQRT2) - torch.erf(a * _INV_SQRT2))
    phi_a = torch.where(a_fin, _INV_SQRT_2PI * torch.exp(-0.5 * a0 * a0), torch.zeros_like(a))
    phi_b = _INV_SQRT_2PI * torch.exp(-0.5 * bs * bs)
    mean_s = (phi_a - phi_b) / Z
    ez2_s = 1.0 + (a0 * phi_a - bs * phi_b) / Z

    tail = b <= 0
    mean = torch.where(tail, mean_t, mean_s)
    var = torch.where(tail, ez2_t, ez2_s) - mean * mean
    mean = torch.where(flip, -mean, mean)
    mean = torch.where(unbounded, torch.zeros_like(mean), mean)
    var = torch.where(unbounded, torch.ones_like(var), var.clamp(min_var, 1.0))
    return mean, var
