"""The covariance of an estimate whose data repeat some of their errors from frame to frame.

A Kalman filter takes every frame's observation errors as new. Where part of them repeat
(``y_t = h(x_t) + b + w_t`` with one ``b`` for all frames: the model's parts are not the
hand's outline), the filter still counts every frame as fresh evidence, and its covariance
shrinks as if the repeated part averaged out; it does not. A consider analysis keeps the
filter as it is and follows how its estimate error depends on ``b``: with the filter's own
gain ``K`` and Jacobian ``H`` of each step,

    e_t = (I - K H) F e_{t-1} + K (b + w_t)   ->   M_t = (I - K H) F M_{t-1} + K E_t,

where ``E_t`` places the step's rows in ``b``. The estimate's error covariance is then the
filter's own plus ``M diag(σ_b²) Mᵀ`` (the white part and the repeating part are
independent). Nothing of this is fed back: the mean and the gains are the filter's.

A parameter the filter holds fixed at an assumed value (a *consider* parameter, e.g. the
fingers' thickness taken from the model file) is one more repeating error: an error ``δf`` in
it moves every frame's observations by ``E_t δf`` with ``E_t = ∂h/∂f``, so it is one more
column of ``b`` whose ``E_t`` column is that derivative.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..core import symmetrize

__all__ = ["carry_bias_gain", "persistent_cov", "update_bias_gain"]


def update_bias_gain(M: Tensor, K: Tensor, H: Tensor, E: Tensor | None = None) -> Tensor:
    """``M`` through a Kalman update whose m rows are the first m repeating errors, in order,
    and whose rows move with the last j by ``E``.

    Args:
        M: (B, n, m + j) the error's sensitivity to the repeating errors before the update.
        K: (B, n, m) the update's gain (zero columns for rows it did not use).
        H: (B, m, n) its Jacobian (rows it did not use: zero).
        E: (B, m, j) the rows' derivative with respect to the last j errors (consider
            parameters), or None for j = 0.

    Returns:
        (B, n, m + j) ``(I - K H) M + K [I | E]``.
    """
    KE = K if E is None else torch.cat([K, K @ E], -1)
    return M - K @ (H @ M) + KE


def persistent_cov(cov: Tensor, M: Tensor, var: Tensor | float) -> Tensor:
    """The error covariance ``cov + M diag(var) Mᵀ``.

    Args:
        cov: (..., n, n) the filter's own covariance (of the errors that do not repeat).
        M: (..., n, k) the estimate's sensitivity to the repeating errors.
        var: (k,) or a number, the repeating errors' variances.
    """
    return symmetrize(cov + (M * var) @ M.mT)


def carry_bias_gain(M: Tensor, prior_cov: Tensor, post_cov: Tensor) -> Tensor:
    """``M (..., n, k)`` through a step that maps the prior ``prior_cov`` (..., n, n) to
    ``post_cov`` and adds no repeating error of its own: ``P⁺ (P̄)⁻¹ M``. For a Kalman update
    ``P⁺ (P̄)⁻¹ = I - K H`` exactly; the constraints' truncation before it is counted the same
    way, as the pseudo-observation its moments amount to. Where ``prior_cov`` is not positive
    definite (an inactive slot's arithmetic), ``M`` is kept."""
    Lc, info = torch.linalg.cholesky_ex(prior_cov)
    ok = info == 0
    eye = torch.eye(M.shape[-2], dtype=M.dtype, device=M.device)
    Lc = torch.where(ok[..., None, None], Lc, eye)
    out = post_cov @ torch.cholesky_solve(M, Lc)
    return torch.where(ok[..., None, None], out, M)
