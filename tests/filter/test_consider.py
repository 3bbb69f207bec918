"""The consider covariance of repeating observation errors, against a Monte-Carlo of the
filter itself and the closed form of a Kalman update."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

from torchhand.filter import carry_bias_gain, persistent_cov, update_bias_gain
from torchhand.filter.ekf import _update_impl

F64 = torch.float64


def _system(seed: int = 0, T: int = 25, n: int = 3, m: int = 5):
    """A random walk (first entry) beside two constant entries (a shape), seen through an H
    that changes a little from frame to frame (long, similar input)."""
    g = torch.Generator().manual_seed(seed)
    H = torch.randn(m, n, generator=g, dtype=F64) + 0.2 * torch.randn(T, m, n, generator=g,
                                                                       dtype=F64)
    Q = torch.zeros(n, n, dtype=F64)
    Q[0, 0] = 0.3**2
    R = torch.full((m,), 0.5**2, dtype=F64)
    P0 = torch.diag(torch.tensor([2.0, 1.5, 1.0], dtype=F64) ** 2)
    return H, Q, R, P0


def test_carry_is_i_minus_kh_for_a_kalman_update():
    """``P⁺ (P̄)⁻¹ M`` equals ``(I - K H) M`` of the update that took ``P̄`` to ``P⁺``, and
    ``update_bias_gain`` adds the gain (the update's rows are the repeating errors)."""
    g = torch.Generator().manual_seed(3)
    B, n, m, k = 4, 5, 3, 7
    A = torch.randn(B, n, n, generator=g, dtype=F64)
    P = A @ A.mT + 0.5 * torch.eye(n, dtype=F64)
    H = torch.randn(B, m, n, generator=g, dtype=F64)
    R = torch.rand(B, m, generator=g, dtype=F64) + 0.1
    mean = torch.zeros(B, n, dtype=F64)
    _, post, info = _update_impl(mean, P, torch.zeros(B, m, dtype=F64), mean[:, :m], H, R,
                                 None)
    M = torch.randn(B, n, k, generator=g, dtype=F64)
    ikh = torch.eye(n, dtype=F64) - info.gain @ H
    assert_close(carry_bias_gain(M, P, post), ikh @ M, rtol=1e-10, atol=1e-10)
    Mm = M[..., :m]
    assert_close(update_bias_gain(Mm, info.gain, H), ikh @ Mm + info.gain, rtol=1e-12,
                 atol=1e-12)
    # consider parameters: the last k - m columns, which move the rows by E
    E = torch.randn(B, m, k - m, generator=g, dtype=F64)
    want = ikh @ M + info.gain @ torch.cat([torch.eye(m, dtype=F64).expand(B, m, m), E], -1)
    assert_close(update_bias_gain(M, info.gain, H, E), want, rtol=1e-12, atol=1e-12)
    # a prior that is not positive definite (an inactive slot's arithmetic) keeps M
    bad = P.clone()
    bad[1] = 0.0
    out = carry_bias_gain(M, bad, post)
    assert_close(out[1], M[1], rtol=0, atol=0)
    assert_close(out[0], (ikh @ M)[0], rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("sigma_b, sigma_f", [(0.0, 0.0), (0.4, 0.0), (0.0, 0.6),
                                              (0.4, 0.6)])
def test_consider_covariance_matches_the_filters_monte_carlo_error(sigma_b, sigma_f):
    """A Kalman filter that takes every frame's errors as new, run on 40,000 realisations
    whose observations share one error ``b`` ~ N(0, σ_b² I) over all frames, and a parameter
    it holds at an assumed value, off by ``f`` ~ N(0, σ_f²), that moves each frame's rows by
    ``E_t f`` (``E_t`` changing from frame to frame): the error covariance of its estimate is
    ``P + M diag(σ_b², .., σ_f²) Mᵀ`` (diagonal within 4 %, correlations within 0.02), where
    ``P`` alone is far too small on the constant entries."""
    H, Q, R, P0 = _system()
    T, m, n = H.shape
    N = 40_000
    g = torch.Generator().manual_seed(11)
    E = 0.5 + torch.rand(T, m, 1, generator=g, dtype=F64)
    x = torch.randn(N, n, generator=g, dtype=F64) * P0.diagonal().sqrt()  # the truth
    b = sigma_b * torch.randn(N, m, generator=g, dtype=F64)
    f = sigma_f * torch.randn(N, 1, generator=g, dtype=F64)
    est = torch.zeros(N, n, dtype=F64)
    P = P0.expand(N, n, n).clone()
    M = torch.zeros(N, n, m + 1, dtype=F64)
    for t in range(T):
        if t:  # predict: F = I, the walk moves
            x = x + torch.randn(N, n, generator=g, dtype=F64) * Q.diagonal().sqrt()
            P = P + Q
        Ht = H[t].expand(N, m, n)
        y = (Ht @ x[..., None])[..., 0] + b + f * E[t, :, 0] \
            + torch.randn(N, m, generator=g, dtype=F64) * R.sqrt()
        est, P_new, info = _update_impl(est, P, y, (Ht @ est[..., None])[..., 0], Ht,
                                        R.expand(N, m), None)
        M = update_bias_gain(M, info.gain, Ht, E[t].expand(N, m, 1))
        P = P_new
    err = est - x
    emp = err.T @ err / N
    var = torch.tensor([sigma_b**2] * m + [sigma_f**2], dtype=F64)
    model = persistent_cov(P[0], M[0], var)
    rel = (emp.diagonal() / model.diagonal() - 1).abs()
    assert rel.max() < 0.04, (emp.diagonal(), model.diagonal())
    sd = model.diagonal().sqrt()
    assert_close(emp / (sd[:, None] * sd[None]), model / (sd[:, None] * sd[None]), rtol=0,
                 atol=0.02)
    if sigma_b > 0 or sigma_f > 0:  # the filter's own covariance misses most of the
        # constant entries' error
        assert (emp.diagonal()[1:] > 2.0 * P[0].diagonal()[1:]).all()
        # and a per-frame repeated error shrinks nothing: M stays as large as one frame's gain
        assert (M[0].norm(dim=-1)[1:] > 0.2).all()
    if sigma_f > 0 and sigma_b == 0:  # the consider column alone carries the extra error
        assert_close(model, persistent_cov(P[0], M[0, :, -1:], sigma_f**2), rtol=0, atol=0)
