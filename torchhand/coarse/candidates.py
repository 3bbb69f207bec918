"""Candidate poses for the coarse stage (digest §2): around a motion prediction in order of prior
probability, or from a rough model and the silhouette's features for the first frame.

Prior order: standard-normal draws ``z`` (scrambled Sobol points through the normal quantile,
so a small set already covers the space evenly) sorted by ``|z|²``; candidate ``j`` is
``mean + L z_j`` over the pose entries (t, q, θ), ``L`` the Cholesky factor of the widened
prediction covariance. Candidate 0 is the prediction itself. Every candidate is pulled into
the model's constraints (joint limits, coupled joints) so none is impossible.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..model.hand import HandModel
from ..synth.rotation import axis_angle_to_quat, quat_mul

__all__ = ["normal_draws", "project_to_constraints", "SearchPrior", "prior_candidates",
           "pose_index", "initial_candidates"]


def pose_index(model: HandModel) -> Tensor:
    """(d,) state entries the coarse search varies: t, q and the joint angles."""
    L = model.layout
    return torch.cat([torch.arange(L.t.start, L.q.stop), torch.arange(L.theta.start,
                                                                     L.theta.stop)])


def normal_draws(N: int, d: int, generator: torch.Generator, dtype=torch.float64) -> Tensor:
    """(N, d) standard-normal points in order of prior probability (``|z|`` ascending), the
    first one 0."""
    seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator))
    u = torch.quasirandom.SobolEngine(d, scramble=True, seed=seed).draw(N).to(torch.float64)
    z = math.sqrt(2.0) * torch.erfinv(2 * u.clamp(1e-6, 1 - 1e-6) - 1)
    z = z[torch.argsort((z * z).sum(-1))]
    z[0] = 0.0
    return z.to(dtype)


def project_to_constraints(model: HandModel, x: Tensor, iterations: int = 40,
                           tol: float = 1e-9) -> Tensor:
    """States pulled into ``lower <= A x <= upper``: alternating an exact clamp of the
    one-entry rows (bounds) with a simultaneous projection onto the violated coupled rows,
    until no row is violated by more than ``tol``: x (..., n) -> (..., n)."""
    A, upper, lower = model.constraints.tensors(x)
    if A.shape[0] == 0:
        return x
    shape = x.shape
    x = x.reshape(-1, shape[-1])
    single = (A != 0).sum(1) == 1  # rows on one entry: exact bounds
    lo_n = x.new_full((shape[-1],), -math.inf)
    hi_n = x.new_full((shape[-1],), math.inf)
    if bool(single.any()):
        As = A[single]
        col = As.abs().argmax(1)
        coef = As.gather(1, col[:, None])[:, 0]
        lo = torch.where(coef > 0, lower[single] / coef, upper[single] / coef)
        hi = torch.where(coef > 0, upper[single] / coef, lower[single] / coef)
        lo_n = lo_n.scatter_reduce(0, col, lo, "amax")
        hi_n = hi_n.scatter_reduce(0, col, hi, "amin")
    Ac, uc, lc = A[~single], upper[~single], lower[~single]
    an2 = (Ac * Ac).sum(-1)  # (Kc,)
    touch = (Ac != 0).to(x.dtype).sum(0).clamp(min=1)  # (n,) coupled rows per entry
    x = torch.maximum(torch.minimum(x, hi_n), lo_n)
    if not Ac.shape[0] or not iterations:
        return x.reshape(shape)
    # only the rows that violate a coupled row iterate (most candidates satisfy them all);
    # each row's iterations are its own, so the result is that of iterating them all
    rows, xs = None, x  # the rows still iterating (indices into x; None: all) and their values
    for _ in range(iterations):
        ax = xs @ Ac.T  # (M', Kc)
        over = (ax - uc).clamp(min=0) - (lc - ax).clamp(min=0)  # + above, - below
        bad = (over.abs() > tol).any(1)
        if not bool(bad.any()):
            break
        if not bool(bad.all()):
            if rows is not None:  # the rows that are done go home (x is ours: made above)
                x.index_copy_(0, rows, xs)
            keep = bad.nonzero()[:, 0]
            rows = keep if rows is None else rows.index_select(0, keep)
            xs, over = xs.index_select(0, keep), over.index_select(0, keep)
        xs = xs - ((over / an2) @ Ac) / touch
        xs = torch.maximum(torch.minimum(xs, hi_n), lo_n)
        if rows is None:
            x = xs
    if rows is not None:
        x.index_copy_(0, rows, xs)
    return x.reshape(shape)


class SearchPrior:
    """The coarse search's Gaussian over the pose entries (:func:`pose_index`): a motion
    prediction with its std widened by ``spread`` (the search looks further than the filter
    believes, so a filter that is too sure can be caught) and floored by ``min_std``.

    The prior-ordered draws come from it (:meth:`draw`), and :meth:`log_prob` is the same log
    prior that scores them, so a candidate refined down the energy's gradient can be judged
    on the same posterior as the draws.

    Args:
        mean: (B, n), cov: (B, n, n) the motion prediction.
        min_std: (d,) floor of the search std per pose entry.
    """

    def __init__(self, model: HandModel, mean: Tensor, cov: Tensor, *, spread: float = 1.5,
                 min_std: Tensor | None = None):
        idx = pose_index(model).to(mean.device)
        B, n = mean.shape
        d = idx.numel()
        C = cov[:, idx][:, :, idx] * spread**2
        if min_std is not None:
            C = C + torch.diag_embed(min_std.to(C) ** 2).expand(B, d, d)
        C = 0.5 * (C + C.mT) + 1e-9 * torch.eye(d, dtype=C.dtype, device=C.device)
        Lc, info = torch.linalg.cholesky_ex(C)
        if bool((info != 0).any()):  # a degenerate prediction: fall back to its diagonal
            Lc = torch.where((info != 0)[:, None, None],
                             torch.diag_embed(C.diagonal(dim1=-2, dim2=-1).clamp(min=1e-12)
                                              .sqrt()), Lc)
        self.model, self.mean, self.chol, self.idx = model, mean, Lc, idx

    def draw(self, N: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
        """``(x (B, N, n), log prior (B, N))``: N candidates per sequence, most probable first
        (candidate 0 the prediction itself), pulled into the constraints; the log prior is
        ``-|z|²/2`` of each draw."""
        B, n = self.mean.shape
        z = normal_draws(N, self.idx.numel(), generator, self.mean.dtype).to(self.mean.device)
        x = self.mean[:, None, :].expand(B, N, n).clone()
        x[..., self.idx] = x[..., self.idx] + z @ self.chol.mT  # (B, N, d)
        return project_to_constraints(self.model, x), -0.5 * (z * z).sum(-1).expand(B, N)

    def log_prob(self, x: Tensor) -> Tensor:
        """(B, N, n) states -> (B, N) log prior ``-|L⁻¹ (x - mean)|²/2`` over the pose
        entries (differentiable; equal to :meth:`draw`'s for an unprojected draw)."""
        d = (x[..., self.idx] - self.mean[:, None, self.idx]).to(self.chol)
        z = torch.linalg.solve_triangular(self.chol[:, None], d.unsqueeze(-1), upper=False)
        return -0.5 * z.squeeze(-1).pow(2).sum(-1)


def prior_candidates(model: HandModel, mean: Tensor, cov: Tensor, N: int,
                     generator: torch.Generator, *, spread: float = 1.5,
                     min_std: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """N candidates per sequence around a prediction, most probable first.

    Args:
        mean: (B, n), cov: (B, n, n) the motion prediction.
        N: candidates per sequence.
        spread, min_std: of the :class:`SearchPrior`.

    Returns:
        ``(x (B, N, n), prior (B, N))`` with ``prior = -|z|²/2`` the log prior of each draw.
    """
    return SearchPrior(model, mean, cov, spread=spread, min_std=min_std).draw(N, generator)


def initial_candidates(model: HandModel, wrist: Tensor, direction: Tensor, scale: Tensor,
                       N: int, generator: torch.Generator, *, yaw_deg: float = 80.0,
                       tilt_deg: float = 35.0, shift_px: float = 8.0,
                       base_quat=(0.0, 1.0, 0.0, 0.0), shape: Tensor | None = None
                       ) -> Tensor:
    """N first-frame candidates per sequence from the silhouette alone and a rough model.

    The hand's in-image direction and size come from the features; what a silhouette hides is
    drawn: the palm's turn about the finger direction (``±yaw_deg``, palm or back to the
    camera alike), its tilt (``±tilt_deg``), every joint angle uniformly inside its limits.

    Args:
        wrist: (B, 2) image point of the wrist; direction: (B, 2) unit wrist -> fingers;
        scale: (B,) image px per model px.
        shape: (S + 3,) or (B, S + 3) the shape (default: the model file's rough shape).
        base_quat: the model's pose with the palm facing the camera and the fingers pointing
            up in the image (image y down).

    Returns:
        (B, N, n) candidates, inside the constraints.
    """
    L = model.layout
    B = wrist.shape[0]
    dt, dev = wrist.dtype, wrist.device
    shape = model.rough_shape() if shape is None else shape
    u = normal_draws(N, 3 + 2 + len(model.joint_names), generator, torch.float64)
    u = (0.5 * (1 + torch.erf(u / math.sqrt(2)))).to(dt).to(dev)  # (N, ·) in (0, 1), even
    u[0] = 0.5
    lo, hi = (v.to(dt).to(dev) for v in model.joint_limits())
    theta = lo + (hi - lo) * u[:, 5:]  # (N, J)
    yaw = math.radians(yaw_deg) * (2 * u[:, 0] - 1)
    yaw = torch.where(u[:, 2] < 0.5, yaw, yaw + math.pi)  # palm or back toward the camera
    tilt = math.radians(tilt_deg) * (2 * u[:, 1] - 1)
    rv = torch.zeros(N, 3, dtype=dt, device=dev)
    rv[:, 0], rv[:, 1] = tilt, yaw
    base = torch.tensor(base_quat, dtype=dt, device=dev)
    q_local = quat_mul(base.expand(N, 4), axis_angle_to_quat(rv))  # (N, 4) fingers up
    # roll in the image so the fingers point along `direction` (up is (0, -1))
    roll = torch.atan2(direction[:, 0], -direction[:, 1])  # (B,) clockwise from up
    rz = torch.zeros(B, 3, dtype=dt, device=dev)
    rz[:, 2] = roll
    q = quat_mul(axis_angle_to_quat(rz)[:, None].expand(B, N, 4), q_local[None].expand(B, N, 4))
    q = q * scale.sqrt()[:, None, None]
    x = torch.zeros(B, N, L.n, dtype=dt, device=dev)
    shift = shift_px * (2 * u[:, 3:5] - 1)  # (N, 2)
    x[..., L.t] = wrist[:, None] + shift[None]
    x[..., L.q] = q
    x[..., L.theta] = theta[None].expand(B, N, -1)
    shape = shape.to(dt).to(dev)
    x[..., L.shape] = shape[:, None] if shape.dim() == 2 else shape
    return project_to_constraints(model, x)
