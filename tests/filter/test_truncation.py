"""Gaussian truncation by linear inequalities against independent references.

References written here, in float64 NumPy, independently of ``torchhand.filter.truncation``:

* the paper's whitening form (eqs. 22-27): eigendecompose, whiten, rotate the row onto e1 with
  a Householder reflection, truncate the first coordinate, map back;
* the closed-form moments of a Gaussian restricted to one slab ``lower <= aᵀx <= b``;
* a multivariate Monte-Carlo estimate of the same.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _helpers.tolerances import TOL
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import erfc
from scipy.stats import truncnorm
from torch.testing import assert_close

from torchhand.core import ShapeError
from torchhand.filter import normalized_distances, truncate

INF = math.inf
F64 = torch.float64


# ------------------------------------------------------------------------------ references
def _eq25(c: float) -> tuple[float, float]:
    """One-sided z <= c: eq. (25) with 1 + erf(c/√2) written as erfc(-c/√2) (exact identity)."""
    mu = -math.sqrt(2 / math.pi) * math.exp(-c * c / 2) / erfc(-c / math.sqrt(2))
    return mu, 1 + c * mu - mu * mu


def _householder_to_e1(w: np.ndarray) -> np.ndarray:
    """Orthogonal R with R w = ||w|| e1."""
    n = w.size
    e1 = np.zeros(n)
    e1[0] = 1.0
    v = w - np.linalg.norm(w) * e1
    if np.linalg.norm(v) <= 1e-14 * np.linalg.norm(w):
        return np.eye(n)
    return np.eye(n) - 2.0 * np.outer(v, v) / (v @ v)


def whitening_cut(q, Q, a, b, lower=-INF):
    """The paper's truncation step (eqs. 22-27) for one row ``lower <= aᵀx <= b``."""
    W, T = np.linalg.eigh(Q)  # Q = T W Tᵀ
    Wh = np.sqrt(np.clip(W, 0.0, None))
    w = Wh * (T.T @ a)  # W^{1/2} Tᵀ a
    R = _householder_to_e1(w)
    s = np.linalg.norm(w)  # = sqrt(aᵀ Q a)
    assert np.isclose(R @ w, s * np.eye(q.size)[0], atol=1e-12 * max(s, 1.0)).all()
    Sx = T @ np.diag(Wh) @ R.T  # x = Sx z + q, z ~ N(0, I); constraint is  z_1 s <= b - aᵀq
    cu = (b - a @ q) / s  # (22)
    cl = (lower - a @ q) / s
    if cl == -INF:
        mu, var = _eq25(cu)  # (23)-(25)
    else:  # the interval generalisation of (25)
        mu, var = (float(t) for t in truncnorm.stats(cl, cu, moments="mv"))
    z_mean = np.zeros(q.size)
    z_mean[0] = mu
    z_cov = np.eye(q.size)
    z_cov[0, 0] = var
    return Sx @ z_mean + q, Sx @ z_cov @ Sx.T  # (26), (27)


def slab_moments(q, Q, a, b, lower):
    """Exact mean/cov of N(q, Q) restricted to lower <= aᵀx <= b (1-D moments along a)."""
    s = math.sqrt(a @ Q @ a)
    mu, var = (float(t) for t in truncnorm.stats((lower - a @ q) / s, (b - a @ q) / s,
                                                 moments="mv"))
    u = Q @ a
    return q + u / s * mu, Q - (1 - var) * np.outer(u, u) / s**2


def random_belief(rng: np.random.Generator, n: int, *, rank: int | None = None):
    rank = n if rank is None else rank
    L = rng.normal(size=(n, rank)) * rng.uniform(0.3, 2.0, size=(n, 1))
    Q = L @ L.T + (0.05 * np.eye(n) if rank == n else 0.0)
    return rng.normal(size=n), 0.5 * (Q + Q.T)


def _t(x, dtype=F64):
    return torch.as_tensor(np.asarray(x), dtype=dtype)


# ------------------------------------------------------------------------------ vs the paper
def test_sequential_one_sided_rows_match_whitening_form():
    rng = np.random.default_rng(1)
    B, n = 3, 5
    A = rng.normal(size=(4, n))
    targets = [1.0, -6.0, 0.3, 2.0]  # normalised distance of each row *at its turn*; -6: violated
    means, covs, bs, ref_m, ref_c = [], [], [], [], []
    for _ in range(B):
        q, Q = random_belief(rng, n)
        means.append(q)
        covs.append(Q)
        bk = []
        for a, c in zip(A, targets):
            b = a @ q + c * math.sqrt(a @ Q @ a)
            bk.append(b)
            q, Q = whitening_cut(q, Q, a, b)
        bs.append(bk)
        ref_m.append(q)
        ref_c.append(Q)
    mean, cov = truncate(_t(means), _t(covs), _t(A), _t(bs))
    assert_close(mean, _t(ref_m), rtol=1e-9, atol=1e-9)
    assert_close(cov, _t(ref_c), rtol=1e-9, atol=1e-9)
    # The violated row really was 6 σ violated at its turn (our distances agree).
    q1, Q1 = whitening_cut(_t(means)[0].numpy(), np.asarray(covs[0]), A[0], bs[0][0])
    d = normalized_distances(_t(q1)[None], _t(Q1)[None], _t(A[1:2]), _t([bs[0][1]]))
    assert_close(d, torch.tensor([[-6.0]], dtype=F64), rtol=1e-12, atol=1e-12)


def test_mixed_one_and_two_sided_rows_match_whitening_form():
    rng = np.random.default_rng(2)
    n = 4
    q0, Q0 = random_belief(rng, n)
    A = rng.normal(size=(3, n))
    s0 = np.sqrt(np.einsum("kn,nm,km->k", A, Q0, A))
    b = A @ q0 + np.array([0.7, 1.5, 3.0]) * s0
    lower = np.array([-INF, A[1] @ q0 - 0.4 * s0[1], A[2] @ q0 + 1.0 * s0[2]])  # slab; far slab
    q, Q = q0, Q0
    for k in range(3):
        q, Q = whitening_cut(q, Q, A[k], b[k], lower[k])
    mean, cov = truncate(_t(q0)[None], _t(Q0)[None], _t(A), _t(b), lower=_t(lower))
    assert_close(mean[0], _t(q), rtol=1e-9, atol=1e-9)
    assert_close(cov[0], _t(Q), rtol=1e-9, atol=1e-9)


def test_float32_sequential_rows_close_to_float64_reference():
    # float32 loses digits to cancellation in Q - (1-σ²)uuᵀ/s² when σ² << 1 (violated rows).
    rng = np.random.default_rng(7)
    n = 5
    q, Q = random_belief(rng, n)
    A = rng.normal(size=(4, n))
    mean32, cov32, bs = _t(q, torch.float32)[None], _t(Q, torch.float32)[None], []
    for a, c in zip(A, [1.0, -6.0, 0.3, -3.0]):
        bs.append(a @ q + c * math.sqrt(a @ Q @ a))
        q, Q = whitening_cut(q, Q, a, bs[-1])
    m, c = truncate(mean32, cov32, _t(A, torch.float32), _t(bs, torch.float32))
    assert m.dtype == c.dtype == torch.float32
    assert_close(m[0].double(), _t(q), rtol=1e-3, atol=1e-3 * np.abs(q).max())
    assert_close(c[0].double(), _t(Q), rtol=1e-3, atol=1e-3 * np.abs(Q).max())


def test_lower_bound_only_row_equals_negated_upper_row():
    rng = np.random.default_rng(8)
    q, Q = random_belief(rng, 3)
    a = rng.normal(size=3)
    lo = a @ q + 0.5 * math.sqrt(a @ Q @ a)  # mean violates the lower bound by 0.5 σ
    m, c = truncate(_t(q)[None], _t(Q)[None], _t(a)[None], _t([INF]), lower=_t([lo]))
    m_ref, C_ref = whitening_cut(q, Q, -a, -lo)
    assert_close(m[0], _t(m_ref), rtol=1e-10, atol=1e-12)
    assert_close(c[0], _t(C_ref), rtol=1e-10, atol=1e-12)
    # a row unbounded on both sides changes nothing
    m, c = truncate(_t(q)[None], _t(_exact_sym(Q))[None], _t(a)[None], _t([INF]),
                    lower=_t([-INF]))
    assert torch.equal(m, _t(q)[None]) and torch.equal(c, _t(_exact_sym(Q))[None])


# ------------------------------------------------------------------------------ slabs
_SLAB_Q = np.array([[2.0, 0.6, -0.3], [0.6, 1.0, 0.2], [-0.3, 0.2, 0.5]])
_SLAB_q = np.array([0.3, -1.0, 0.5])
_SLAB_a = np.array([1.0, -0.5, 2.0])
_SLAB_s = math.sqrt(_SLAB_a @ _SLAB_Q @ _SLAB_a)
_SLAB_lo = _SLAB_a @ _SLAB_q - 0.5 * _SLAB_s
_SLAB_hi = _SLAB_a @ _SLAB_q + 0.8 * _SLAB_s


def _monte_carlo_slab(n_samples=200_000):
    g = torch.Generator().manual_seed(1234)
    L = torch.linalg.cholesky(_t(_SLAB_Q))
    x = _t(_SLAB_q) + torch.randn(n_samples, 3, generator=g, dtype=F64) @ L.mT
    proj = x @ _t(_SLAB_a)
    x = x[(proj >= _SLAB_lo) & (proj <= _SLAB_hi)]
    N = x.shape[0]
    m = x.mean(0)
    dev = x - m
    prods = dev[:, :, None] * dev[:, None, :]  # (N, 3, 3)
    C = prods.mean(0)
    se_m = (C.diagonal() / N).sqrt()
    se_C = prods.std(0) / math.sqrt(N)
    return m, C, se_m, se_C, N


def _slab_cut():
    return truncate(_t(_SLAB_q)[None], _t(_SLAB_Q)[None], _t(_SLAB_a)[None],
                    _t([_SLAB_hi]), lower=_t([_SLAB_lo]))


def _two_one_sided_cuts():
    return truncate(_t(_SLAB_q)[None], _t(_SLAB_Q)[None], _t(np.stack([_SLAB_a, -_SLAB_a])),
                    _t([_SLAB_hi, -_SLAB_lo]))


def test_slab_interval_cut_equals_exact_moments():
    mean, cov = _slab_cut()
    m_ref, C_ref = slab_moments(_SLAB_q, _SLAB_Q, _SLAB_a, _SLAB_hi, _SLAB_lo)
    assert_close(mean[0], _t(m_ref), rtol=1e-10, atol=1e-12)
    assert_close(cov[0], _t(C_ref), rtol=1e-10, atol=1e-12)
    # and the paper's whitening form with the interval moments
    m_w, C_w = whitening_cut(_SLAB_q, _SLAB_Q, _SLAB_a, _SLAB_hi, _SLAB_lo)
    assert_close(mean[0], _t(m_w), rtol=1e-10, atol=1e-12)
    assert_close(cov[0], _t(C_w), rtol=1e-10, atol=1e-12)


def test_slab_interval_cut_matches_monte_carlo_and_two_cuts_do_not():
    m_mc, C_mc, se_m, se_C, N = _monte_carlo_slab()
    assert N > 50_000
    mean, cov = _slab_cut()
    z_mean = ((mean[0] - m_mc) / se_m).abs().max()
    z_cov = ((cov[0] - C_mc) / se_C).abs().max()
    assert z_mean < 5 and z_cov < 5, (z_mean, z_cov)

    # Two one-sided cuts in sequence (upper then lower) are a different, wrong answer.
    mean2, cov2 = _two_one_sided_cuts()
    var_slab = _SLAB_a @ cov[0].numpy() @ _SLAB_a
    var_two = _SLAB_a @ cov2[0].numpy() @ _SLAB_a
    assert var_two > 1.3 * var_slab  # the second cut sees a shrunken Gaussian, not the slab
    z_mean2 = ((mean2[0] - m_mc) / se_m).abs().max()
    z_cov2 = ((cov2[0] - C_mc) / se_C).abs().max()
    assert max(z_mean2, z_cov2) > 10, (z_mean2, z_cov2)  # vs < 5 for the interval cut


# ------------------------------------------------------------------------------ batching
def _batch_problem(dtype, B=5, n=4, K=3, seed=3):
    rng = np.random.default_rng(seed)
    qs, Qs = zip(*(random_belief(rng, n) for _ in range(B)))
    A = rng.normal(size=(B, K, n))
    s = np.sqrt(np.einsum("bkn,bnm,bkm->bk", A, np.stack(Qs), A))
    proj = np.einsum("bkn,bn->bk", A, np.stack(qs))
    b = proj + rng.uniform(-2.0, 2.0, size=(B, K)) * s
    width = rng.uniform(0.3, 3.0, size=(B, K)) * s
    lower = np.where(rng.random((B, K)) < 0.5, -INF, b - width)
    return (_t(qs, dtype), _t(Qs, dtype), _t(A, dtype), _t(b, dtype), _t(lower, dtype))


def test_batched_equals_one_at_a_time(dtype):
    mean, cov, A, b, lower = _batch_problem(dtype)
    m_all, c_all = truncate(mean, cov, A, b, lower=lower)
    assert m_all.dtype == c_all.dtype == dtype
    for i in range(mean.shape[0]):
        m_i, c_i = truncate(mean[i:i + 1], cov[i:i + 1], A[i:i + 1], b[i:i + 1],
                            lower=lower[i:i + 1])
        assert_close(m_all[i:i + 1], m_i, **TOL[dtype])
        assert_close(c_all[i:i + 1], c_i, **TOL[dtype])
    # and the batch did something: every element moved
    assert ((m_all - mean).abs().amax(-1) > 1e-4).all()


def test_shared_rows_equal_expanded_rows(dtype):
    mean, cov, A, b, lower = _batch_problem(dtype)
    B, K, n = A.shape
    A1, b1, l1 = A[0], b[0], lower[0]
    m_s, c_s = truncate(mean, cov, A1, b1, lower=l1)
    m_e, c_e = truncate(mean, cov, A1.expand(B, K, n).clone(), b1.expand(B, K).clone(),
                        lower=l1.expand(B, K).clone())
    assert torch.equal(m_s, m_e) and torch.equal(c_s, c_e)


# ------------------------------------------------------------------------------ skip rule
def _exact_sym(Q):
    return 0.5 * (Q + Q.T)


def test_skip_above_leaves_belief_untouched_exactly():
    rng = np.random.default_rng(4)
    q, Q = random_belief(rng, 3)
    a = np.array([0.3, -1.0, 0.4])
    b = a @ q + 2.5 * math.sqrt(a @ Q @ a)
    mean, cov = _t(q)[None], _t(_exact_sym(Q))[None]
    m, c = truncate(mean, cov, _t(a)[None], _t([b]), skip_above=2.0)
    assert torch.equal(m, mean) and torch.equal(c, cov)
    # the same row is cut with the default skip_above=inf, by the reference amount
    m, c = truncate(mean, cov, _t(a)[None], _t([b]))
    m_ref, C_ref = whitening_cut(q, Q, a, b)
    assert (m - mean).abs().max() > 1e-3
    assert_close(m[0], _t(m_ref), rtol=1e-10, atol=1e-12)
    assert_close(c[0], _t(C_ref), rtol=1e-10, atol=1e-12)


def test_skip_above_two_sided_needs_both_bounds_far():
    rng = np.random.default_rng(5)
    q, Q = random_belief(rng, 3)
    a = np.array([1.0, 0.5, -0.2])
    s = math.sqrt(a @ Q @ a)
    mean, cov = _t(q)[None], _t(_exact_sym(Q))[None]
    far = (a @ q - 3.0 * s, a @ q + 4.0 * s)  # distances 3 and 4: both beyond 2 -> skipped
    m, c = truncate(mean, cov, _t(a)[None], _t([far[1]]), lower=_t([far[0]]), skip_above=2.0)
    assert torch.equal(m, mean) and torch.equal(c, cov)
    near = (a @ q - 3.0 * s, a @ q + 1.0 * s)  # one distance 1 < 2 -> cut
    m, c = truncate(mean, cov, _t(a)[None], _t([near[1]]), lower=_t([near[0]]), skip_above=2.0)
    m_ref, C_ref = slab_moments(q, Q, a, near[1], near[0])
    assert_close(m[0], _t(m_ref), rtol=1e-10, atol=1e-12)
    assert_close(c[0], _t(C_ref), rtol=1e-10, atol=1e-12)


def test_skipped_row_equals_dropping_it():
    rng = np.random.default_rng(6)
    q, Q = random_belief(rng, 4)
    A = rng.normal(size=(3, 4))
    s = np.sqrt(np.einsum("kn,nm,km->k", A, Q, A))
    b = A @ q + np.array([0.5, 3.5, -1.0]) * s  # row 1 at 3.5 σ at the start
    mean, cov = _t(q)[None], _t(Q)[None]
    m, c = truncate(mean, cov, _t(A), _t(b), skip_above=3.0)
    # after row 0's cut row 1 is still beyond 3 σ (cuts only shrink variance / pull inwards)
    q1, Q1 = whitening_cut(q, Q, A[0], b[0])
    assert (b[1] - A[1] @ q1) / math.sqrt(A[1] @ Q1 @ A[1]) > 3.0
    m2, c2 = truncate(mean, cov, _t(A[[0, 2]]), _t(b[[0, 2]]))
    assert_close(m, m2, **TOL[F64])
    assert_close(c, c2, **TOL[F64])


def test_normalized_distances_against_numpy():
    mean, cov, A, b, lower = _batch_problem(F64)
    d = normalized_distances(mean, cov, A, b, lower=lower)
    An, qn, Qn = A.numpy(), mean.numpy(), cov.numpy()
    proj = np.einsum("bkn,bn->bk", An, qn)
    s = np.sqrt(np.einsum("bkn,bnm,bkm->bk", An, Qn, An))
    ref = np.minimum(b.numpy() - proj, proj - lower.numpy()) / s
    assert_close(d, _t(ref), rtol=1e-12, atol=1e-12)
    d1 = normalized_distances(mean, cov, A, b)  # one-sided
    assert_close(d1, _t((b.numpy() - proj) / s), rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ singular covariance
def test_singular_covariance():
    # Zero variance in coordinates 2 and 3, as zero shape process noise leaves them.
    Q = np.zeros((4, 4))
    Q[:2, :2] = [[1.5, 0.4], [0.4, 0.8]]
    q = np.array([0.2, -0.3, 1.0, 2.0])
    A = np.array([[1.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0],  # along a zero-variance direction, and violated
                  [1.0, 0.0, 2.0, 0.0]])  # mixes a variable and a fixed coordinate
    b = np.array([A[0] @ q - 0.5, q[3] - 1.0, A[2] @ q + 0.3])
    mean, cov = _t(q)[None], _t(Q)[None]
    m, c = truncate(mean, cov, _t(A), _t(b))
    assert torch.isfinite(m).all() and torch.isfinite(c).all()
    ref_q, ref_Q = q, Q
    for k in (0, 2):  # row 1 is skipped
        ref_q, ref_Q = whitening_cut(ref_q, ref_Q, A[k], b[k])
    assert_close(m[0], _t(ref_q), rtol=1e-9, atol=1e-9)
    assert_close(c[0], _t(ref_Q), rtol=1e-9, atol=1e-9)
    assert torch.equal(m[0, 2:], mean[0, 2:])
    assert torch.equal(c[0, 2:, :], torch.zeros(2, 4, dtype=F64))
    # The zero-variance row alone changes nothing, and its distance is -inf (violated).
    m1, c1 = truncate(mean, cov, _t(A[1:2]), _t(b[1:2]))
    assert torch.equal(m1, mean) and torch.equal(c1, cov)
    d = normalized_distances(mean, cov, _t(A[1:2]), _t(b[1:2]))
    assert d.item() == -INF


# ------------------------------------------------------------------------------ properties
@st.composite
def problems(draw, K_max=4):
    B = draw(st.integers(1, 3))
    n = draw(st.integers(1, 4))
    K = draw(st.integers(1, K_max))
    rank = draw(st.integers(1, n))
    seed = draw(st.integers(0, 2**32 - 1))
    cs = draw(st.lists(st.floats(-6.0, 6.0), min_size=K, max_size=K))
    widths = draw(st.lists(st.one_of(st.just(INF), st.floats(0.05, 5.0)), min_size=K,
                           max_size=K))
    rng = np.random.default_rng(seed)
    qs, Qs = zip(*(random_belief(rng, n, rank=rank) for _ in range(B)))
    q, Q = np.stack(qs), np.stack(Qs)
    A = rng.normal(size=(K, n))
    s = np.sqrt(np.einsum("kn,bnm,km->bk", A, Q, A))
    b = np.einsum("kn,bn->bk", A, q) + np.array(cs) * s
    lower = b - np.array(widths) * s
    return _t(q), _t(Q), _t(A), _t(b), _t(lower)


@settings(deadline=None, max_examples=60)
@given(problems())
def test_property_psd_and_no_variance_growth(prob):
    mean, cov, A, b, lower = prob
    m, c = truncate(mean, cov, A, b, lower=lower)
    assert torch.isfinite(m).all() and torch.isfinite(c).all()
    assert torch.equal(c, c.mT)
    scale = cov.diagonal(dim1=-2, dim2=-1).amax(-1).clamp(min=1.0)  # (B,)
    assert (torch.linalg.eigvalsh(c).amin(-1) >= -1e-9 * scale).all()
    # Every cut is Q - β u uᵀ with β >= 0: no direction gains variance, in particular no row.
    v_before = torch.einsum("kn,bnm,km->bk", A, cov, A)
    v_after = torch.einsum("kn,bnm,km->bk", A, c, A)
    assert (v_after <= v_before + 1e-9 * scale[:, None]).all()
    d = torch.randn(A.shape[-1], generator=torch.Generator().manual_seed(0), dtype=F64)
    assert (d @ c @ d <= d @ cov @ d + 1e-9 * scale * (d @ d)).all()


@settings(deadline=None, max_examples=60)
@given(problems(K_max=1))
def test_property_single_cut_mean_satisfies_constraint(prob):
    # Only for one row: a later cut may move the mean back across an earlier row's bound.
    mean, cov, A, b, lower = prob
    s = torch.einsum("kn,bnm,km->bk", A, cov, A).sqrt()
    ok = s > 1e-6
    m, _ = truncate(mean, cov, A, b, lower=lower)
    proj = m @ A.T
    slack = 1e-9 * s
    assert ((proj <= b + slack) | ~ok).all()
    assert ((proj >= lower - slack) | ~ok).all()


@settings(deadline=None, max_examples=40)
@given(problems(), st.randoms(use_true_random=False))
def test_property_permuting_batch(prob, rnd):
    mean, cov, A, b, lower = prob
    perm = list(range(mean.shape[0]))
    rnd.shuffle(perm)
    p = torch.tensor(perm)
    m, c = truncate(mean, cov, A, b, lower=lower)
    mp, cp = truncate(mean[p], cov[p], A, b[p], lower=lower[p])
    assert_close(mp, m[p], **TOL[F64])
    assert_close(cp, c[p], **TOL[F64])


# ------------------------------------------------------------------------------ errors
def _small():
    mean = torch.zeros(2, 3, dtype=F64)
    cov = torch.eye(3, dtype=F64).expand(2, 3, 3).clone()
    A = torch.eye(3, dtype=F64)[:2]
    b = torch.ones(2, dtype=F64)
    return mean, cov, A, b


@pytest.mark.parametrize("which,match", [
    ("mean", "mean"), ("cov", "cov"), ("cov_n", "cov"), ("A", "A"), ("A_n", "A"), ("b", "b"),
    ("b_B", "b"), ("lower", "lower"),
])
def test_shape_errors_name_the_argument(which, match):
    mean, cov, A, b = _small()
    lower = None
    if which == "mean":
        mean = mean[0]
    elif which == "cov":
        cov = cov[0]
    elif which == "cov_n":
        cov = torch.eye(4, dtype=F64).expand(2, 4, 4)
    elif which == "A":
        A = A[0]
    elif which == "A_n":
        A = torch.ones(2, 4, dtype=F64)
    elif which == "b":
        b = torch.ones(3, dtype=F64)
    elif which == "b_B":
        b = torch.ones(3, 2, dtype=F64)
    elif which == "lower":
        lower = torch.zeros(5, dtype=F64)
    with pytest.raises(ShapeError, match=match):
        truncate(mean, cov, A, b, lower=lower)
    with pytest.raises(ShapeError, match=match):
        normalized_distances(mean, cov, A, b, lower=lower)


def test_lower_above_upper_raises():
    mean, cov, A, b = _small()
    with pytest.raises(ValueError, match="lower"):
        truncate(mean, cov, A, b, lower=torch.tensor([0.0, 2.0], dtype=F64))


def test_non_psd_covariance_raises():
    mean, cov, A, b = _small()
    cov = cov.clone()
    cov[1, 0, 0] = -1.0
    with pytest.raises(ValueError, match="cov"):
        truncate(mean, cov, A, b)
    cov = torch.eye(3, dtype=F64).expand(2, 3, 3).clone()
    cov[0, 0, 1] = 0.5  # asymmetric
    with pytest.raises(ValueError, match="cov"):
        truncate(mean, cov, A, b)


def test_gradcheck_through_sequential_cuts():
    """Gradients flow through the in-place constraint-space recursion (for learning noise
    parameters by differentiating through the filter), checked against finite differences."""
    g = torch.Generator().manual_seed(3)
    B, n, K = 3, 5, 4
    X = torch.randn(B, n, n, generator=g, dtype=torch.float64)
    Q = (X @ X.mT + torch.eye(n, dtype=torch.float64)).requires_grad_()
    q = torch.randn(B, n, generator=g, dtype=torch.float64).requires_grad_()
    A = torch.randn(K, n, generator=g, dtype=torch.float64)
    b = torch.rand(K, generator=g, dtype=torch.float64) * 0.5
    lo = b - 2.0  # rows near the mean: every one of them cuts

    def f(q, Q):
        m, C = truncate(q, 0.5 * (Q + Q.mT), A, b, lo)
        return m, C

    assert torch.autograd.gradcheck(f, (q, Q))
