"""Batched extended Kalman filter steps: :func:`predict` and :func:`update`.

Batch first: ``mean (B, n)``, ``cov (B, n, n)``. Every step is one code path over the batch.

Predict (eq. 3, 5)::

    x̄ = F x                    (F a matrix)   or   x̄ = f(x), F = ∂f/∂x   (f a callable)
    P̄ = F P Fᵀ + Q

Update (eq. 17, 18), Joseph form so the covariance stays symmetric PSD::

    r = y - h(x̄)                (or ``residual(y, h(x̄))``, e.g. wrapped angles)
    S = H P̄ Hᵀ + R               H = ∂h/∂x at x̄
    K = P̄ Hᵀ S⁻¹                 (Cholesky factor and its triangular inverse; no general inverse)
    x = x̄ + K r
    P = (I - K H) P̄ (I - K H)ᵀ + K R Kᵀ

Masked or non-finite components drop out of that element's update only: their H rows and
residuals are zeroed and their R rows/columns replaced by the identity, which is exactly the
update without them (S is block diagonal in them and their gain columns vanish).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.func import jacrev, vmap

from ..core import check_float, check_same_device, check_shape, symmetrize
from ..core.linalg import matvec
from ._validate import batched_matrix, check_belief, check_psd, check_vector_out

__all__ = ["predict", "update", "UpdateInfo", "batched_jacobian"]

BatchedFn = Callable[[Tensor], Tensor]


def batched_jacobian(f: BatchedFn, x: Tensor) -> Tensor:
    """Per-element Jacobians of a batched function with ``torch.func`` (vmap of jacrev).

    Args:
        f: maps (B, n) to (B, m), each row depending only on its own input row.
        x: (B, n).

    Returns:
        (B, m, n).
    """
    return vmap(jacrev(lambda xi: f(xi.unsqueeze(0)).squeeze(0)))(x)


# --------------------------------------------------------------------------------------- predict
def predict(mean: Tensor, cov: Tensor, F: Tensor | BatchedFn, Q: Tensor,
            *, jacobian: BatchedFn | None = None) -> tuple[Tensor, Tensor]:
    """Propagate a belief through the process model.

    Args:
        mean: (B, n).
        cov: (B, n, n).
        F: (n, n) or (B, n, n) transition matrix, or a batched callable (B, n) -> (B, n).
        Q: (n, n) or (B, n, n) process-noise covariance.
        jacobian: for callable ``F``, an optional (B, n) -> (B, n, n) Jacobian; default
            ``torch.func`` autodiff.

    Returns:
        ``(mean, cov)``, same shapes.
    """
    dims = check_belief(mean, cov)
    Qb = batched_matrix(Q, "n n", "B n n", name="Q", dims=dims, like=mean)
    check_psd(Qb, name="Q")
    if callable(F) and not isinstance(F, Tensor):
        x_new = F(mean)
        check_vector_out(x_new, "B n", name="F(mean)", dims=dims)
        Fm = jacobian(mean) if jacobian is not None else batched_jacobian(F, mean)
        check_shape(Fm, "B n n", name="jacobian(mean)", dims=dims)
        return x_new, symmetrize(Fm @ cov @ Fm.mT + Qb)
    Fb = batched_matrix(F, "n n", "B n n", name="F", dims=dims, like=mean)
    return _predict_impl(mean, cov, Fb, Qb)


def _predict_impl(mean: Tensor, cov: Tensor, F: Tensor, Q: Tensor) -> tuple[Tensor, Tensor]:
    """Trusting twin of :func:`predict` for a (B, n, n) matrix ``F``."""
    x = matvec(F, mean)  # (B, n)
    P = F @ cov @ F.mT + Q  # (B, n, n)
    return x, symmetrize(P)


# ---------------------------------------------------------------------------------------- update
@dataclass
class UpdateInfo:
    """Diagnostics of one update (filterpy's attributes, batched)."""

    innovation: Tensor  # (B, m) residual, zero where not observed
    S: Tensor | None  # (B, m, m) innovation covariance (identity rows where not observed);
    # None from an update that never forms it
    gain: Tensor  # (B, n, m) Kalman gain, zero columns where not observed
    log_likelihood: Tensor  # (B,) log N(r; 0, S) over the observed components
    observed: Tensor  # (B, m) bool, the components that took part
    ok: Tensor  # (B,) bool, False where S was not positive definite


def update(mean: Tensor, cov: Tensor, y: Tensor, h: BatchedFn, R: Tensor,
           mask: Tensor | None = None, *, jacobian: BatchedFn | Tensor | None = None,
           residual: Callable[[Tensor, Tensor], Tensor] | None = None,
           return_info: bool = False):
    """Correct a belief with one observation per batch element.

    Args:
        mean: (B, n) predicted means (the point of linearisation).
        cov: (B, n, n) predicted covariances.
        y: (B, m) observations; NaN entries count as not observed.
        h: batched observation function (B, n) -> (B, m).
        R: (m, m) or (B, m, m) observation-noise covariance.
        mask: (B, m) bool, False = not observed; default all observed.
        jacobian: (B, n) -> (B, m, n) callable, or a (B, m, n) tensor, for an analytic
            Jacobian; default ``torch.func`` (vmap of jacrev).
        residual: ``(y, y_hat) -> r``, both (B, m); default ``y - y_hat``. Use it to wrap angles.
        return_info: also return an :class:`UpdateInfo`.

    Returns:
        ``(mean, cov)``, or ``(mean, cov, info)`` with ``return_info``.
    """
    dims = check_belief(mean, cov)
    check_shape(y, "B m", name="y", dims=dims)
    check_float(y, name="y", dtype=mean.dtype)
    check_same_device(mean, ("y", y), ("mask", mask))
    Rb = batched_matrix(R, "m m", "B m m", name="R", dims=dims, like=mean)
    check_psd(Rb, name="R")
    if mask is not None:
        check_shape(mask, "B m", name="mask", dims=dims)
        if mask.dtype != torch.bool:
            raise TypeError(f"mask: expected a bool tensor (False = not observed), got {mask.dtype}.")
    y_hat = h(mean)
    check_vector_out(y_hat, "B m", name="h(mean)", dims=dims)
    if isinstance(jacobian, Tensor):
        H = jacobian
    elif jacobian is not None:
        H = jacobian(mean)
    else:
        H = batched_jacobian(h, mean)
    check_shape(H, "B m n", name="jacobian", dims=dims)
    out = _update_impl(mean, cov, y, y_hat, H, Rb, mask, residual)
    return out if return_info else out[:2]


def _update_impl(mean: Tensor, cov: Tensor, y: Tensor, y_hat: Tensor, H: Tensor, R: Tensor,
                 mask: Tensor | None, residual=None, need_cov: bool = True,
                 cov_R: Tensor | None = None) -> tuple[Tensor, Tensor | None, UpdateInfo]:
    """Trusting twin of :func:`update`: ``H`` (B, m, n) given; ``R`` (B, m, m), or (B, m) for a
    diagonal R (then ``K R Kᵀ`` is ``(K r) Kᵀ`` and S's masking is elementwise).
    ``need_cov=False`` skips the posterior covariance (None), e.g. for the inner iterations of an
    iterated EKF, whose covariances are never used. ``cov_R`` (shaped as ``R``): the noise the
    data really has where the gain was computed for ``R``; the Joseph form then gives that
    gain's true posterior covariance (None: ``R``)."""
    B, n = mean.shape
    m = y.shape[-1]
    obs = torch.isfinite(y) & torch.isfinite(y_hat) & torch.isfinite(H).all(-1)  # (B, m)
    if mask is not None:
        obs = obs & mask
    y0 = torch.where(obs, y, torch.zeros_like(y))  # sanitise before the residual, not after
    yh0 = torch.where(obs, y_hat, torch.zeros_like(y_hat))
    r = residual(y0, yh0) if residual is not None else y0 - yh0
    r = torch.where(obs, r, torch.zeros_like(r))  # (B, m)
    H = torch.where(obs.unsqueeze(-1), H, torch.zeros_like(H))  # (B, m, n)
    eye_m = torch.eye(m, dtype=mean.dtype, device=mean.device)
    diag = R.dim() == 2
    if diag:  # unobserved rows get variance 1 (their H rows are 0, so they decouple)
        R = torch.where(obs, R, torch.ones_like(R))  # (B, m)
    else:
        both = obs.unsqueeze(-1) & obs.unsqueeze(-2)  # (B, m, m)
        R = torch.where(both, R, torch.zeros_like(R)) + torch.diag_embed((~obs).to(mean.dtype))
    PHt = cov @ H.mT  # (B, n, m)
    HPHt = H @ PHt
    S = symmetrize(HPHt + torch.diag_embed(R) if diag else HPHt + R)  # (B, m, m)
    L, info = torch.linalg.cholesky_ex(S)
    ok = info == 0
    L = torch.where(ok[:, None, None], L, eye_m)  # a failed element keeps its prediction
    # S⁻¹ = L⁻ᵀ L⁻¹ with L⁻¹ from one batched triangular solve: on CPU this beats
    # cholesky_solve (a LAPACK call per matrix) and also whitens the innovation below
    Li = torch.linalg.solve_triangular(L, eye_m.expand(B, m, m), upper=False)  # (B, m, m)
    Kt = Li.mT @ (Li @ PHt.mT)  # (B, m, n)  = S⁻¹ H P̄
    Kt = torch.where(ok[:, None, None], Kt, torch.zeros_like(Kt))
    K = Kt.mT  # (B, n, m)
    x = mean + matvec(K, r)  # (17)
    P = None
    if need_cov:
        IKH = torch.eye(n, dtype=mean.dtype, device=mean.device) - K @ H  # (B, n, n)
        if cov_R is not None:  # unobserved rows have zero gain: any finite value will do
            R = torch.where(obs, cov_R, 1.0) if diag else torch.where(both, cov_R, 0.0)
        KRK = (K * R.unsqueeze(-2)) @ K.mT if diag else K @ R @ K.mT  # (B, n, n)
        P = symmetrize(IKH @ cov @ IKH.mT + KRK)  # (18), Joseph form
    z = matvec(Li, r)  # (B, m)  whitened innovation, |z|² = rᵀ S⁻¹ r
    logdet = 2.0 * torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1)
    ll = -0.5 * ((z * z).sum(-1) + logdet + obs.sum(-1).to(mean.dtype) * math.log(2 * math.pi))
    return x, P, UpdateInfo(r, S, K, ll, obs, ok)


def _update_whitened(mean: Tensor, cov: Tensor, y_hat: Tensor, H: Tensor, R: Tensor,
                     mask: Tensor, *, chol: tuple[Tensor, Tensor] | None = None,
                     need_cov: bool = True, cov_R: Tensor | None = None
                     ) -> tuple[Tensor, Tensor | None, UpdateInfo | None]:
    """:func:`_update_impl` for many observations with a diagonal ``R``, solved in the state's
    dimension: the same numbers where ``m`` > ``n`` at a fraction of the cost.

    With the prior's Cholesky factor L (B, n, n), P̄ = L Lᵀ, and the whitened rows
    ``G = R^-½ H L`` (B, m, n), ``S = R^½ (I + G Gᵀ) R^½``, and by Woodbury
    ``K = L M⁻¹ Gᵀ R^-½`` with ``M = I + GᵀG`` (n, n; eigenvalues >= 1, so its factor is
    well conditioned whatever P̄'s scales, and no P̄⁻¹ is formed). The posterior
    ``P = L M⁻¹ Lᵀ`` is what the Joseph form gives for that gain, PSD by construction;
    ``rᵀS⁻¹r = |r̃|² − |Lm⁻¹ Gᵀ r̃|²`` (``M = Lm Lmᵀ``, ``r̃ = R^-½ r``) and
    ``log det S = Σ log R + log det M``. Measured at 768 beliefs, n = 31, m = 78 (2 threads):
    ~30 against ~110 ms with the covariance, ~14 against ~120 ms for the mean alone.

    ``y_hat`` (B, m) is the prediction of observations that are 0 (residual ``-y_hat``), ``R``
    (B, m) their variances, ``mask`` (B, m) those that count. ``chol``: ``(L, ok)`` as
    ``torch.linalg.cholesky_ex`` of ``cov`` gives them (``ok = info == 0``), if at hand; an
    element whose ``cov`` has no factor keeps its prediction. ``need_cov=False`` returns the
    mean alone (no covariance, no info), for an iterated update's inner steps. ``cov_R``: as
    in :func:`_update_impl`, adds ``K (cov_R − R) Kᵀ`` (the Joseph form's difference).
    ``info.S`` is None: nothing here forms the (m, m) matrix."""
    B, n = mean.shape
    eye_n = torch.eye(n, dtype=mean.dtype, device=mean.device)
    if chol is None:
        L, fail = torch.linalg.cholesky_ex(cov)
        chol = (L, fail == 0)
    L, L_ok = chol
    L = torch.where(L_ok[:, None, None], L, eye_n)
    obs = mask & torch.isfinite(y_hat) & torch.isfinite(H).all(-1)  # (B, m)
    r = torch.where(obs, -y_hat, 0.0)  # (B, m)
    R = torch.where(obs, R, 1.0)
    w = torch.where(obs, R.rsqrt(), 0.0)  # unobserved rows whiten to zero: they drop out
    G = (w.unsqueeze(-1) * torch.where(obs.unsqueeze(-1), H, 0.0)) @ L  # (B, m, n)
    M = torch.baddbmm(eye_n.expand(B, n, n), G.mT, G)  # (B, n, n)
    Lm, info = torch.linalg.cholesky_ex(M)
    ok = (info == 0) & L_ok
    Lm = torch.where(ok[:, None, None], Lm, eye_n)  # a failed element keeps its prediction
    rt = (w * r).unsqueeze(-1)  # (B, m, 1) whitened residual
    if not need_cov:  # x = x̄ + L M⁻¹ Gᵀ r̃ = x̄ + L Lm⁻ᵀ Lm⁻¹ Gᵀ r̃
        # Lm⁻¹ and products of a matrix and a vector (matvec): MKL's upper triangular solve
        # and matrix-vector kernels round a matrix by its place in the batch
        Li = torch.linalg.solve_triangular(Lm, eye_n.expand(B, n, n), upper=False)
        v = torch.where(ok[:, None], matvec(Li, matvec(G.mT, rt[..., 0])), 0.0)  # (B, n)
        return mean + matvec(L, matvec(Li.mT, v)), None, None
    # Lm⁻¹ from one batched solve, then matrix products: faster on CPU than solving for the
    # (n, m) and (n, n) right-hand sides themselves (and than a solve from the right)
    Li = torch.linalg.solve_triangular(Lm, eye_n.expand(B, n, n), upper=False)  # (B, n, n)
    Z = torch.where(ok[:, None, None], Li @ G.mT, 0.0)  # (B, n, m)  Lm⁻¹ Gᵀ
    A = L @ Li.mT  # (B, n, n)  L Lm⁻ᵀ
    v = matvec(Z, rt[..., 0])  # (B, n)
    x = mean + matvec(A, v)
    K = (A @ Z) * w.unsqueeze(-2)  # (B, n, m)
    P = A @ A.mT
    if cov_R is not None:
        P = P + (K * torch.where(obs, cov_R - R, 0.0).unsqueeze(-2)) @ K.mT
    P = torch.where(L_ok[:, None, None], symmetrize(P), cov)
    q = (rt.squeeze(-1).square().sum(-1) - v.square().sum(-1))  # rᵀ S⁻¹ r
    logdet = torch.where(obs, R.log(), 0.0).sum(-1) \
        + 2.0 * torch.log(Lm.diagonal(dim1=-2, dim2=-1)).sum(-1)
    ll = -0.5 * (q + logdet + obs.sum(-1).to(mean.dtype) * math.log(2 * math.pi))
    return x, P, UpdateInfo(r, None, K, ll, obs, ok)
