"""Truncation of a Gaussian belief by linear inequality constraints (digest §4.2).

Each row ``lower_k <= a_kᵀ x <= b_k`` cuts the current Gaussian ``N(q, Q)`` once, in index
order, using the moments of the normal truncated to that slab (two-sided rows are *one* cut with
the doubly truncated moments, not two one-sided cuts). With ``u = Q a``, ``s² = aᵀ Q a`` and
``(μ, σ²)`` the truncated standard-normal moments of ``[(lower - aᵀq)/s, (b - aᵀq)/s]``, the cut is
the rank-1 update of digest D1:

    q' = q + u μ / s                                   (26)
    Q' = Q - (1 - σ²) u uᵀ / s²                         (27)

Applying K of these in sequence naively costs K dense n×n updates. We run the recursion in
constraint space instead, exactly: with ``G = A Q Aᵀ`` (K×K) and ``d = A q`` (K) every quantity a
later cut needs is a row of ``G``; cut k updates ``G -= β_k g_k g_kᵀ`` and ``d += γ_k g_k`` where
``g_k = G[k]``, ``β_k = (1-σ_k²)/s_k²`` and ``γ_k = μ_k/s_k``. The n-space directions
``u_k = Q_{k-1} a_k`` follow afterwards from one triangular solve, ``U (I + N) = Q₀ Aᵀ`` with
``N = triu(diag(β) Gs, 1)`` (``Gs`` the stacked rows ``g_k``), and

    q_K = q₀ + U γ,     Q_K = Q₀ - U diag(β) Uᵀ.

Same result as K sequential rank-1 updates (and as the paper's whitening form), at
O(n²K + K³) per belief instead of O(n²K) *sequential* steps of full n×n traffic. A row is skipped
(β = γ = 0) when both normalised distances exceed ``skip_above`` (the paper's skip rule), when it
is unbounded, or when the belief has no variance along ``a_k``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..core import symmetrize
from ..core.linalg import matvec, on_whole_blocks
from ..core.errors import ShapeError
from ._validate import batched_matrix, check_belief
from .truncnorm import truncnorm_moments

__all__ = ["truncate", "normalized_distances"]


def _check_rows(mean: Tensor, cov: Tensor, A: object, b: object, lower: object):
    dims = check_belief(mean, cov)
    if not isinstance(A, Tensor) or A.dim() not in (2, 3):
        raise ShapeError(f"A: expected (K, n) or (B, K, n) with n={dims['n']}, got "
                         f"{tuple(A.shape) if isinstance(A, Tensor) else type(A).__name__}.")
    dims["K"] = A.shape[-2]
    A = batched_matrix(A, "K n", "B K n", name="A", dims=dims, like=mean)
    b = batched_matrix(torch.as_tensor(b, dtype=mean.dtype, device=mean.device),
                       "K", "B K", name="b", dims=dims, like=mean)
    if lower is None:
        lower = torch.full_like(b, -math.inf)
    else:
        lower = batched_matrix(torch.as_tensor(lower, dtype=mean.dtype, device=mean.device),
                               "K", "B K", name="lower", dims=dims, like=mean)
    bad = (lower > b) | torch.isnan(lower) | torch.isnan(b)
    if bad.any():
        k = int(bad.nonzero()[0, -1])
        raise ValueError(f"lower/b: row {k} has lower > b or NaN "
                         f"(lower={lower.reshape(-1, dims['K'])[0, k].item()}, "
                         f"b={b.reshape(-1, dims['K'])[0, k].item()}).")
    return A, b, lower


def normalized_distances(mean: Tensor, cov: Tensor, A: Tensor, b: Tensor,
                         lower: Tensor | None = None) -> Tensor:
    """Signed distance of the mean to each row's nearer bound, in standard deviations.

    ``c_k = min((b_k - a_kᵀq), (a_kᵀq - lower_k)) / sqrt(a_kᵀ Q a_k)`` (eq. 22): positive inside,
    negative when violated. Rows with no variance along ``a_k`` give ±inf.

    Args:
        mean: (B, n); cov: (B, n, n); A: (K, n) or (B, K, n); b, lower: (K,) or (B, K).

    Returns:
        (B, K).
    """
    A, b, lower = _check_rows(mean, cov, A, b, lower)
    proj = matvec(A, mean)  # (B, K)
    s = ((A @ cov) * A).sum(-1).clamp(min=0).sqrt()  # (B, K)
    gap = torch.minimum(b - proj, proj - lower)
    return gap / s


def truncate(mean: Tensor, cov: Tensor, A: Tensor, b: Tensor, lower: Tensor | None = None,
             skip_above: float = math.inf) -> tuple[Tensor, Tensor]:
    """Cut a Gaussian belief by ``lower_k <= a_kᵀx <= b_k``, one row at a time in index order.

    Args:
        mean: (B, n) belief means.
        cov: (B, n, n) belief covariances, symmetric PSD (may be singular).
        A: (K, n) or (B, K, n) constraint rows.
        b: (K,) or (B, K) upper bounds (``+inf`` for none).
        lower: (K,) or (B, K) lower bounds (``-inf`` for none); ``None`` means one-sided rows.
        skip_above: skip a row whose normalised distances to both bounds exceed this (eq. 22).

    Returns:
        ``(mean, cov)`` of the truncated belief, shapes and dtype as the input.
    """
    A, b, lower = _check_rows(mean, cov, A, b, lower)
    return _truncate_impl(mean, cov, A, b, lower, skip_above)


def _truncate_impl(mean: Tensor, cov: Tensor, A: Tensor, b: Tensor, lower: Tensor,
                   skip_above: float = math.inf) -> tuple[Tensor, Tensor]:
    """Trusting twin of :func:`truncate`; ``A`` (B, K, n), ``b``/``lower`` (B, K) already batched.

    The loop over rows is sequential by definition (each cut sees the previous ones). Work per
    row is only for the elements the row cuts (gathered), and only on the block of ``G`` that
    later rows read; a row no element needs costs a handful of ops, which on a tracked hand is
    most shape rows once the shape has settled.
    """
    B, n = mean.shape
    K = A.shape[1]
    if K == 0:
        return mean, cov
    P0 = cov @ A.mT  # (B, n, K)  Q₀ a_k for every k
    G = symmetrize(A @ P0)  # (B, K, K)  a_iᵀ Q a_k, updated in place of Q
    d = matvec(A, mean)  # (B, K)  a_kᵀ q
    # a threshold, not a quantity: detached so the in-place updates of G stay autograd-safe
    tiny = (torch.finfo(mean.dtype).eps * 1e2) * G.diagonal(dim1=-2, dim2=-1).detach().abs()
    beta = mean.new_zeros(B, K)  # (1 - σ_k²)/s_k², 0 where row k is skipped
    gamma = mean.new_zeros(B, K)  # μ_k/s_k
    rows = []
    for k in range(K):
        g = G[:, k, :].clone()  # (B, K)  row k of the current A Q Aᵀ
        rows.append(g)
        var = g[:, k]  # (B,)  s² = a_kᵀ Q_{k-1} a_k
        s = var.clamp(min=tiny[:, k]).sqrt()
        zu = (b[:, k] - d[:, k]) / s  # (22)
        zl = (lower[:, k] - d[:, k]) / s
        cut = (var > tiny[:, k]) & ((zu <= skip_above) | (zl >= -skip_above))  # skip rule
        idx = cut.nonzero().squeeze(-1)  # the elements that need this row
        if idx.numel() == 0:  # an exact no-op: skip the row's work entirely
            continue
        sel = slice(None) if idx.numel() == B else idx  # gather only when it saves work
        # (23)-(25), interval form; on whole SIMD blocks, so that an element's moments do
        # not depend on how many others this row cuts
        mu, sig2 = on_whole_blocks(truncnorm_moments, zl[sel], zu[sel])
        b_k = (1.0 - sig2) / var[sel]  # (n_cut,)
        g_k = mu / s[sel]
        beta[sel, k] = b_k
        gamma[sel, k] = g_k
        if k + 1 < K:  # later rows only see the block of rows/columns after k
            tail = g[sel, k + 1:]  # (n_cut, K-k-1)
            G[sel, k + 1:, k + 1:] -= b_k[:, None, None] * (tail.unsqueeze(-1) * tail.unsqueeze(-2))
            d[sel, k + 1:] += g_k[:, None] * tail
    Gs = torch.stack(rows, 1)  # (B, K, K)  Gs[j, k] = a_kᵀ u_j for k > j
    eye = torch.eye(K, dtype=mean.dtype, device=mean.device)
    M = eye + torch.triu(beta.unsqueeze(-1) * Gs, diagonal=1)  # (B, K, K) unit upper-triangular
    # U M = P0 solved as Mᵀ Uᵀ = P0ᵀ: the left-sided batched solve is ~7x faster on CPU here
    U = torch.linalg.solve_triangular(M.mT, P0.mT, upper=False, left=True,
                                      unitriangular=True).mT  # (B, n, K)
    mean_out = mean + matvec(U, gamma)
    cov_out = symmetrize(cov - (U * beta.unsqueeze(-2)) @ U.mT)
    return mean_out, cov_out
