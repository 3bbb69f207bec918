"""How far the poses that fit a silhouette about as well lie from the estimate.

The filter's covariance ``P`` is local: the curvature of the outline's fit about the one pose
the filter follows. Where a silhouette fits several poses about equally well (a finger flexed
in depth only shortens; a palm seen edge-on), the coarse stage keeps candidates along that
flat valley, and the estimate can be anywhere in it. Each kept candidate ``c_k`` weighted by
the coarse stage's own likelihood ``w_k ∝ exp(-E_k / temperature)``, their second moment
about the estimate ``μ`` is::

    S = Σ_k w_k d_k d_kᵀ,    d_k = c_k - μ

on the pose entries (the candidates carry the prediction's shape, which they do not test).
Where the model has an image symmetry (two labellings of the fingers give one silhouette,
:mod:`torchhand.model.symmetry`), each candidate is taken in the labelling nearer the
estimate: the spread is about where the hand is, not which finger is which.

Both ``P`` and ``S`` see part of the uncertainty, and they overlap: candidates near the
estimate spread as ``P`` does. :func:`cover` reports ``P + [S - P]₊`` (the positive part of
the difference), a covariance at least as large as either in every direction, and ``P``
itself where ``S ⪯ P``. Measured in the silhouette experiment (25 seeds per user, joint
angles within ±2σ over frames 20-55): the report holds 0.985 in the three-quarter view and
0.954 with the palm facing the camera, where the filter's (with its repeating outline
errors) held 0.930 and 0.834; the sum ``P + S`` over-covers (0.989, with 0.89 within 1σ),
the larger of the two per entry under-covers facing the camera (0.937).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..core import wrap_angle

__all__ = ["candidate_spread", "cover"]


def candidate_spread(mean: Tensor, candidates: Tensor, energy: Tensor, temperature: float,
                     pose: slice, angles: slice, symmetry=None) -> Tensor:
    """The kept candidates' weighted second moment ``S`` about the estimate (see the module).

    Args:
        mean: (B, n) the estimate.
        candidates: (B, K, n) the kept coarse candidates.
        energy: (B, K) their silhouette energies; non-finite ones (empty slots) weigh 0.
        temperature: energy -> log-likelihood ``-E / temperature`` (the coarse stage's).
        pose: the state entries the candidates test (rows and columns of ``S``).
        angles: the joint-angle entries (differences wrapped to (-π, π]).
        symmetry: a :class:`~torchhand.model.symmetry.MirrorSymmetry`, or None.

    Returns:
        (B, n, n), zero outside ``pose`` × ``pose`` and where no energy is finite.
    """
    B, _, n = candidates.shape
    c = candidates.to(mean)

    def offsets(x: Tensor) -> Tensor:  # (B, K, n) x - mean, angles wrapped
        d = x - mean[:, None]
        d[..., angles] = wrap_angle(d[..., angles])
        return d

    d = offsets(c)
    if symmetry is not None:
        dm = offsets(symmetry.apply(c))
        nearer = dm[..., pose].pow(2).sum(-1) < d[..., pose].pow(2).sum(-1)  # (B, K)
        d = torch.where(nearer[..., None], dm, d)
    e = energy.to(mean)
    ok = torch.isfinite(e)
    best = torch.where(ok, e, torch.inf).amin(1, keepdim=True)  # (B, 1)
    logw = torch.where(ok, (best - e) / temperature, -torch.inf)
    any_ok = ok.any(1, keepdim=True)
    w = torch.where(any_ok, logw, 0.0).softmax(1) * any_ok  # (B, K), 0 where none is finite
    dp = d[..., pose]  # (B, K, p)
    out = mean.new_zeros(B, n, n)
    out[:, pose, pose] = torch.einsum("bk,bki,bkj->bij", w, dp, dp)
    return out


def cover(cov: Tensor, spread: Tensor, rows: slice) -> Tensor:
    """``cov + [spread - cov]₊`` on the block ``rows`` × ``rows`` (see the module): at least
    ``cov`` and at least ``spread`` there in the Löwner order, ``cov`` elsewhere.

    Args:
        cov: (B, n, n) the filter's covariance.
        spread: (B, n, n) :func:`candidate_spread` (zero outside ``rows``).

    Returns:
        (B, n, n) symmetric; ``cov`` itself for a sequence where either is not finite.
    """
    P = cov[:, rows, rows]
    D = spread[:, rows, rows].to(P) - P
    # a sequence whose covariance is not finite keeps it (eigh would fail on the batch)
    ok = torch.isfinite(D).all(-1).all(-1)[:, None, None]  # (B, 1, 1)
    D = torch.where(ok, 0.5 * (D + D.transpose(-1, -2)), 0.0)
    lam, V = torch.linalg.eigh(D)
    out = cov.clone()
    out[:, rows, rows] = P + torch.where(
        ok, (V * lam.clamp(min=0)[..., None, :]) @ V.transpose(-1, -2), 0.0)
    return out
