"""fit_line / line_from_points: the (α, ρ) convention of the observation model, TLS accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchhand.core import ShapeError
from torchhand.features import fit_line, line_from_points


def _tls_reference(p: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
    """NumPy weighted total least squares, directed first → last weighted point."""
    keep = w > 0
    p, w = p[keep], w[keep]
    m = (w[:, None] * p).sum(0) / w.sum()
    q = (p - m) * np.sqrt(w)[:, None]
    _, s, vt = np.linalg.svd(q, full_matrices=False)
    d = vt[0]
    if (p[-1] - p[0]) @ d < 0:
        d = -d
    rms = s[1] / math.sqrt(w.sum())
    return math.atan2(d[1], d[0]), m[0] * d[1] - m[1] * d[0], rms


def test_matches_numpy_tls(dtype):
    g = np.random.default_rng(0)
    B, L = 7, 20
    pts = np.zeros((B, L, 2))
    for b in range(B):
        a = g.uniform(-math.pi, math.pi)
        t = np.sort(g.uniform(-40, 40, L))
        c = g.uniform(50, 250, 2)
        pts[b] = c + t[:, None] * [math.cos(a), math.sin(a)] + g.normal(0, 1.0, (L, 2))
    w = g.uniform(0.2, 2.0, (B, L))
    w[:, :3] = 0.0  # padding-like zeros
    alpha, rho, rms = fit_line(torch.tensor(pts, dtype=dtype), torch.tensor(w, dtype=dtype))
    assert alpha.shape == rho.shape == rms.shape == (B,)
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    for b in range(B):
        ra, rr, rs = _tls_reference(pts[b], w[b])
        assert abs(math.remainder(alpha[b].item() - ra, 2 * math.pi)) < tol
        assert rho[b].item() == pytest.approx(rr, abs=tol * 300)
        assert rms[b].item() == pytest.approx(rs, rel=1e-3)


def test_direction_follows_point_order_and_model_convention():
    u0, u1 = torch.tensor([10.0, 200.0]), torch.tensor([40.0, 150.0])
    t = torch.linspace(0, 1, 9)[:, None]
    fwd = u0 + t * (u1 - u0)
    a_ref, r_ref = line_from_points(u0, u1)
    # HandObservation._lines: α = atan2(dy, dx), ρ = (x0 y1 - x1 y0)/|d|
    d = u1 - u0
    assert a_ref.item() == pytest.approx(math.atan2(d[1], d[0]))
    assert r_ref.item() == pytest.approx(((u0[0] * u1[1] - u1[0] * u0[1]) / d.norm()).item())
    a, r, rms = fit_line(fwd)
    assert a.item() == pytest.approx(a_ref.item(), abs=1e-5)
    assert r.item() == pytest.approx(r_ref.item(), abs=1e-3)
    assert rms.item() == pytest.approx(0.0, abs=1e-3)
    a2, r2, _ = fit_line(fwd.flip(0))  # reversed order: opposite direction, opposite ρ
    assert abs(math.remainder(a2.item() - a.item(), 2 * math.pi)) == pytest.approx(math.pi)
    assert r2.item() == pytest.approx(-r.item(), abs=1e-3)


def test_batch_dims_and_degenerate_inputs_are_nan():
    pts = torch.randn(2, 3, 6, 2, dtype=torch.float64) * 10
    w = torch.ones(2, 3, 6, dtype=torch.float64)
    w[0, 0] = 0  # nothing
    w[0, 1, 1:] = 0  # one point
    pts[1, 2] = 5.0  # all coincident
    pts[0, 2, :, 0] = float("nan")  # NaN padding with zero weight is ignored
    w[0, 2, :] = 0
    w[0, 2, :2] = 1
    pts[0, 2, :2] = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    a, r, rms = fit_line(pts, w)
    assert a.shape == (2, 3)
    assert torch.isnan(a[0, 0]) and torch.isnan(a[0, 1]) and torch.isnan(a[1, 2])
    assert a[0, 2].item() == pytest.approx(math.pi / 4)
    assert torch.isfinite(a[1, :2]).all() and torch.isfinite(rho_ := r[1, :2]).all(), rho_


@pytest.mark.parametrize("bad, match", [
    (lambda: fit_line(torch.zeros(5, 3)), r"points: expected \(\.\.\., L, 2\)"),
    (lambda: fit_line(torch.zeros(5)), r"points: expected \(\.\.\., L, 2\)"),
    (lambda: fit_line(torch.zeros(4, 5, 2), torch.ones(4, 6)), r"weights: expected \(4, 5\)"),
    (lambda: fit_line(torch.zeros(5, 2, dtype=torch.int64)), "float32 or float64"),
    (lambda: fit_line(np.zeros((5, 2))), "torch.Tensor"),
    (lambda: fit_line(torch.zeros(5, 2), -torch.ones(5)), "non-negative"),
])
def test_bad_inputs_are_named(bad, match):
    with pytest.raises((ShapeError, TypeError, ValueError), match=match):
        bad()
