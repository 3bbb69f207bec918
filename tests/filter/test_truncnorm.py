"""Moments of the truncated standard normal against scipy, mpmath and the paper's eq. (25)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import erf, erfc
from scipy.stats import truncnorm
from torch.testing import assert_close

from torchhand.filter import truncnorm_moments

INF = math.inf

# ------------------------------------------------------------------------------ the test grid
ONE_SIDED_UPPER = [(-INF, float(c)) for c in np.arange(-30.0, 8.0 + 1e-9, 0.5)]  # z <= c
ONE_SIDED_LOWER = [(float(c), INF) for c in np.arange(-8.0, 30.0 + 1e-9, 0.5)]  # z >= c
STRADDLING = [(-1.0, 2.0), (-3.0, 0.5), (-8.0, 8.0), (-0.2, 30.0), (-30.0, 0.3), (-0.05, 0.05),
              (-2.0, 1e-3), (-5.0, 5.0), (-12.0, 11.0), (-40.0, 40.0)]
ONE_TAIL = [(2.0, 3.0), (5.0, 9.0), (-9.0, -5.0), (0.5, 1.5), (-7.0, -6.0), (3.0, 8.0),
            (-8.0, -0.1), (0.0, 4.0)]
FAR_TAIL = [(10.5, 11.0), (12.0, 15.0), (-15.0, -12.0), (-20.0, -11.0), (11.0, 40.0),
            (-30.0, -29.5), (25.0, 25.5), (-40.0, -10.1)]
NARROW = [(0.1, 0.1001), (3.0, 3.001), (-7.0, -6.999), (-0.5, -0.49), (1.0, 1.01), (6.0, 6.05)]
WIDE = ONE_SIDED_UPPER + ONE_SIDED_LOWER + STRADDLING + ONE_TAIL + FAR_TAIL


def _gap_from_zero(lo: float, hi: float) -> float:
    """Distance of the interval from the origin (0 when it straddles): the cancellation driver."""
    return 0.0 if lo <= 0.0 <= hi else min(abs(lo), abs(hi))


def _ours(cases, dtype=torch.float64):
    lo = torch.tensor([c[0] for c in cases], dtype=dtype)
    hi = torch.tensor([c[1] for c in cases], dtype=dtype)
    return truncnorm_moments(lo, hi)


def _scipy(cases):
    lo = np.array([c[0] for c in cases])
    hi = np.array([c[1] for c in cases])
    m, v = truncnorm.stats(lo, hi, moments="mv")
    return torch.as_tensor(np.asarray(m, float)), torch.as_tensor(np.asarray(v, float))


def _split(cases):
    near = [c for c in cases if _gap_from_zero(*c) <= 8.0]
    far = [c for c in cases if _gap_from_zero(*c) > 8.0]
    assert near and far
    return near, far


# ------------------------------------------------------------------------------ float64 vs scipy
@pytest.mark.parametrize("group", ["one_sided", "two_sided"])
def test_float64_against_scipy(group):
    cases = (ONE_SIDED_UPPER + ONE_SIDED_LOWER if group == "one_sided"
             else STRADDLING + ONE_TAIL + FAR_TAIL)
    near, far = _split(cases)
    for part in (near, far):
        m, _ = _ours(part)
        ms, _ = _scipy(part)
        assert_close(m, ms, rtol=1e-10, atol=1e-12)  # atol only matters where the mean is ~0
    _, v = _ours(near)
    _, vs = _scipy(near)
    assert_close(v, vs, rtol=1e-9, atol=0.0)
    _, v = _ours(far)
    _, vs = _scipy(far)
    assert_close(v, vs, rtol=0.0, atol=1e-9)  # cancellation: variance pinned absolutely


def test_float64_narrow_intervals_against_scipy():
    # Width w << 1: var ≈ w²/12 comes out of 1 + (..)/Z - mean², whose absolute round-off is
    # ~1e-12 whatever w is (scipy's own variance is no better than ~4e-4 relative at w=1e-4).
    # So the variance is pinned absolutely at 1e-11 -- still far below w²/12 ≈ 8e-10, so a
    # clamped or zero variance fails.
    m, v = _ours(NARROW)
    ms, vs = _scipy(NARROW)
    assert_close(m, ms, rtol=1e-10, atol=0.0)
    assert_close(v, vs, rtol=1e-9, atol=1e-11)
    widths = torch.tensor([hi - lo for lo, hi in NARROW], dtype=torch.float64)
    assert_close(v, widths**2 / 12, rtol=0.05, atol=0.0)


def test_float64_against_mpmath_high_precision():
    """A 60-digit reference shows the tail variance is far better than scipy can confirm."""
    mpmath = pytest.importorskip("mpmath")

    def ref(lo, hi):
        if lo + hi > 0:  # reflect so that Φ differences are of small numbers, not of 1 - ε
            m, v = ref(-hi, -lo)
            return -m, v
        a = mpmath.mpf(lo) if math.isfinite(lo) else mpmath.ninf
        b = mpmath.mpf(hi) if math.isfinite(hi) else mpmath.inf
        Z = mpmath.ncdf(b) - mpmath.ncdf(a)
        pa = mpmath.npdf(a) if math.isfinite(lo) else 0
        pb = mpmath.npdf(b) if math.isfinite(hi) else 0
        apa = a * pa if math.isfinite(lo) else 0
        bpb = b * pb if math.isfinite(hi) else 0
        mean = (pa - pb) / Z
        return float(mean), float(1 + (apa - bpb) / Z - mean * mean)

    with mpmath.workdps(60):  # local precision; leaves mpmath's global setting alone
        refs = [ref(*c) for c in WIDE]
    m, v = _ours(WIDE)
    assert_close(m, torch.tensor([r[0] for r in refs], dtype=torch.float64), rtol=1e-13,
                 atol=1e-15)
    assert_close(v, torch.tensor([r[1] for r in refs], dtype=torch.float64), rtol=1e-9, atol=0.0)


# ------------------------------------------------------------------------------ float32 vs scipy
def test_float32_against_scipy():
    near, far = _split(WIDE)
    # Reference at the float32-rounded bounds, so only the arithmetic is compared.
    near32 = [tuple(float(torch.tensor(x, dtype=torch.float32)) for x in c) for c in near]
    far32 = [tuple(float(torch.tensor(x, dtype=torch.float32)) for x in c) for c in far]
    m, v = _ours(near32, torch.float32)
    ms, vs = _scipy(near32)
    assert m.dtype == v.dtype == torch.float32
    assert_close(m.double(), ms, rtol=1e-5, atol=1e-6)
    assert_close(v.double(), vs, rtol=1e-3, atol=1e-5)
    m, v = _ours(far32, torch.float32)
    ms, vs = _scipy(far32)
    assert_close(m.double(), ms, rtol=1e-5, atol=0.0)
    assert_close(v.double(), vs, rtol=0.0, atol=1e-3)


# ------------------------------------------------------------------------------ eq. (25) literally
def test_paper_eq25_literal_one_sided():
    """μ = -sqrt(2/π) exp(-c²/2)/(1+erf(c/√2)),  σ² = 1 + cμ - μ²  for  z <= c."""
    c = np.linspace(-4.0, 6.0, 201)
    m, v = truncnorm_moments(torch.full((c.size,), -INF, dtype=torch.float64), torch.tensor(c))

    # Literal in float64 where the formula itself is well conditioned (1+erf(c/√2) not tiny).
    ok = c >= -2.0
    mu = -np.sqrt(2 / np.pi) * np.exp(-c[ok] ** 2 / 2) / (1 + erf(c[ok] / np.sqrt(2)))
    var = 1 + c[ok] * mu - mu**2
    assert_close(m[ok], torch.tensor(mu), rtol=1e-12, atol=0.0)
    assert_close(v[ok], torch.tensor(var), rtol=1e-12, atol=0.0)

    # Over the whole range the literal formula loses digits to 1 + erf(c/√2) (c < -2) and to
    # 1 + cμ - μ²; evaluate it literally in 40-digit arithmetic so only our error is measured.
    mpmath = pytest.importorskip("mpmath")
    mus, vars_ = [], []
    with mpmath.workdps(40):
        for ci in c:
            x = mpmath.mpf(float(ci))
            mu_i = (-mpmath.sqrt(2 / mpmath.pi) * mpmath.exp(-x * x / 2)
                    / (1 + mpmath.erf(x / mpmath.sqrt(2))))
            mus.append(float(mu_i))
            vars_.append(float(1 + x * mu_i - mu_i * mu_i))
    assert_close(m, torch.tensor(mus, dtype=torch.float64), rtol=1e-12, atol=0.0)
    assert_close(v, torch.tensor(vars_, dtype=torch.float64), rtol=1e-12, atol=0.0)

    # And in float64 with 1 + erf(x) written as erfc(-x) (exact identity), down to c = -4.
    mu = -np.sqrt(2 / np.pi) * np.exp(-c**2 / 2) / erfc(-c / np.sqrt(2))
    assert_close(m, torch.tensor(mu), rtol=1e-12, atol=0.0)


def test_lower_bound_is_mirror_of_upper_bound():
    c = torch.linspace(-30, 30, 121, dtype=torch.float64)
    m_up, v_up = truncnorm_moments(torch.full_like(c, -INF), c)
    m_lo, v_lo = truncnorm_moments(-c, torch.full_like(c, INF))
    assert_close(m_lo, -m_up, rtol=0.0, atol=0.0)
    assert_close(v_lo, v_up, rtol=0.0, atol=0.0)


def test_unbounded_and_very_wide_intervals_are_standard_normal(dtype):
    lo = torch.tensor([-INF, -1e4, -50.0], dtype=dtype)
    hi = torch.tensor([INF, 1e4, 50.0], dtype=dtype)
    m, v = truncnorm_moments(lo, hi)
    assert_close(m, torch.zeros_like(m), rtol=0.0, atol=1e-12)
    assert_close(v, torch.ones_like(v), rtol=0.0, atol=1e-12)


# ------------------------------------------------------------------------------ extremes
@pytest.mark.parametrize("lo,hi", [(-INF, -1e4), (1e4, INF), (-INF, 1e4), (-1e4, INF),
                                   (50.0, 60.0), (-60.0, -50.0), (1e4, 1e4 + 1.0),
                                   (-INF, -100.0), (200.0, INF)])
def test_extreme_inputs_are_finite_and_inside(lo, hi, dtype):
    m, v = truncnorm_moments(torch.tensor([lo], dtype=dtype), torch.tensor([hi], dtype=dtype))
    assert torch.isfinite(m).all() and torch.isfinite(v).all()
    assert (v > 0).all() and (v <= 1).all()
    slack = 4 * torch.finfo(dtype).eps * max(1.0, abs(m.item()))  # a few ulps of round-off
    assert lo - slack <= m.item() <= hi + slack
    # Beyond a bound c far in the tail, E = c + 1/c - 2/c³ + O(c⁻⁵) (Mills-ratio asymptote).
    if _gap_from_zero(lo, hi) >= 50:
        c = hi if abs(hi) < abs(lo) else lo
        expected = c + 1.0 / c - 2.0 / c**3
        assert_close(m, torch.tensor([expected], dtype=dtype),
                     rtol=1e-6 if dtype == torch.float32 else 1e-8, atol=0.0)
