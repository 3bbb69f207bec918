"""The silhouette's outline as an observation: an iterated EKF update whose Gauss–Newton steps
are checked against the robust cost they minimise.

Each visible outline sample's signed distance ``d`` to the mask boundary should be 0, with a
variance ``s² (1 + d²/c²)``, ``c = 3 s``, that grows with ``|d|`` so a part the mask does not
show pulls gently; samples at ``|d| >= saturation`` are dropped. Iterating the update is
Gauss–Newton (with those weights, iteratively reweighted) on

    J(x) = (x - x̄)ᵀ P̄⁻¹ (x - x̄) + Σ_k ρ(d_k(x)),   ρ(d) = (c/s)² log(1 + min(|d|, sat)²/c²)

over the visible samples (one off the image counts as saturated): ``ρ'(d)/d`` is the weight
``1/var`` the update uses, and flat beyond the saturation.

Gauss–Newton has no step control of its own. Where the outline is far from linear over a step
(a linearisation point far from the prior, or a direction the silhouette hardly sees, such as
the palm's size against the image scale ``|q|²``) one step can overshoot by many σ. So a step
is taken only where it lowers J; else it is halved, up to ``backtracks`` times; else the mean
stays. A belief given a start (a coarse match) is iterated twice, from its prior mean and from
the start, and keeps the end with the lower J: the start helps where the prediction is far
off the silhouette, and cannot drag a belief that the prior holds well to a worse fit.
``backtracks=0`` is the unchecked update: every step taken, the start alone iterated.

Each step is solved in the state's dimension (:func:`~torchhand.filter.ekf._update_whitened`,
from the prior's Cholesky factor): there are more samples than states (78 against 31 for
two_finger), and the inner steps need their means alone.

Two points are compared on the same samples, those visible at either: a step that uncovers
samples (a finger moved off the palm) would otherwise pay for each of them as if it had made
the fit worse, and one that hides samples would be paid for hiding them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

from ..core.linalg import matvec
from ..filter.ekf import UpdateInfo, _update_whitened

__all__ = ["OutlineUpdate", "outline_cost", "outline_update"]

# a step that raises J by less than this (χ² units) is a converged step's round-off
_COST_SLACK = 1e-3


@dataclass
class _Linearisation:
    """The outline at some states, rows ``(R,)``: distances ``d`` (R, K), their Jacobian
    ``Hm`` (R, K, n) and derivatives ``Hf``, ``Ho`` (R, K) with respect to the fingers'
    thickness (as a multiple of the model file's) and their tips' overhang (in tip radii), the
    samples visible ``vis`` and inside the image ``inside`` (R, K), and the prior part of J,
    ``prior`` (R,)."""

    d: Tensor
    Hm: Tensor
    Hf: Tensor
    Ho: Tensor
    vis: Tensor
    inside: Tensor
    prior: Tensor

    def put(self, idx: Tensor, other: "_Linearisation", take: Tensor,
            names: tuple = None) -> None:
        """Rows ``idx[take]`` of the fields ``names`` (all) from ``other``'s rows ``take``, in
        place."""
        at = idx[take]
        for name in names or _FIELDS:
            getattr(self, name)[at] = getattr(other, name)[take]

    def rows_at(self, idx: Tensor) -> "_Linearisation":
        return _Linearisation(*(getattr(self, name)[idx] for name in _FIELDS))


_FIELDS = ("d", "Hm", "Hf", "Ho", "vis", "inside", "prior")
_FIELDS_AT = ("d", "vis", "inside", "prior")  # all but the derivatives


def _no_worse(a: _Linearisation, b: _Linearisation, std: float, saturation: float) -> Tensor:
    """(R,) bool: J at ``a`` is at most J at ``b`` (plus a round-off slack), both over the
    samples visible at either."""
    both = a.vis | b.vis
    ja = a.prior + outline_cost(a.d, both, a.inside, std, saturation)
    jb = b.prior + outline_cost(b.d, both, b.inside, std, saturation)
    return ja <= jb + _COST_SLACK


@dataclass
class OutlineUpdate:
    """The result: ``mean`` (R, n), ``cov`` (R, n, n), the last linearisation's ``info``,
    Jacobian ``Hm`` (R, K, n) and the distances' derivatives ``Hf`` and ``Ho`` (R, K) with
    respect to the fingers' thickness and their tips' overhang (the consider parameters of
    :mod:`torchhand.filter.consider`), per row how many steps were ``halved`` and
    ``refused`` (R,) long, and per mask whether the start's chain was kept, ``from_start``
    (B,) bool (None without a start or unchecked)."""

    mean: Tensor
    cov: Tensor
    info: UpdateInfo
    Hm: Tensor
    Hf: Tensor
    Ho: Tensor
    halved: Tensor
    refused: Tensor
    from_start: Tensor | None = None


def outline_cost(d: Tensor, visible: Tensor, inside: Tensor, std: float,
                 saturation: float) -> Tensor:
    """The data part of J: ``(R, K)`` distances, the samples counted, and which are inside the
    image -> (R,)."""
    c = 3.0 * std
    dd = torch.where(inside, d.abs().clamp(max=saturation), saturation)
    rho = (c / std) ** 2 * torch.log1p((dd / c) ** 2)
    return torch.where(visible, rho, 0.0).sum(-1)


def outline_update(outline, sd, prior_mean: Tensor, prior_cov: Tensor, *, std: float,
                   saturation: float, iterations: int, backtracks: int, retract,
                   start: Tensor | None = None, start_belief: Tensor | None = None,
                   cov_factor: float = 1.0, finger_scale: Tensor | None = None,
                   link_factor: Tensor | None = None) -> OutlineUpdate:
    """Iterated, cost-checked outline update of B × H beliefs.

    Args:
        outline: :class:`~torchhand.model.outline.OutlineSamples` (``K`` samples).
        sd: the masks' :class:`~torchhand.features.distance.SignedDistance`, B of them.
        prior_mean: (B, H, n), H beliefs per mask; prior_cov: (B, H, n, n).
        std, saturation: the samples' ``s`` and the distance beyond which they are dropped (px).
        iterations: Gauss–Newton iterations (>= 1).
        backtracks: halvings of a step that raises J before it is refused (0: unchecked).
        retract: ``(prior (R, n), post (R, n)) -> (R, n)``, the state's retraction after a
            linear step (the quaternion's scale).
        start: (B, n) a first linearisation point for belief ``start_belief`` (B,) of each
            mask, or None.
        cov_factor: the samples' variance the posterior covariance assumes, as a multiple of
            the gain's (Joseph form; 1: the same).
        finger_scale: (B,) each mask's hand's finger radii as a multiple of the model's, or
            None for 1.
        link_factor: (B, S) each mask's hand's link radii besides (a tapered finger), or
            None for 1.

    Returns:
        An :class:`OutlineUpdate`, rows ``B·H`` (belief ``h`` of mask ``b`` at ``b·H + h``).
    """
    if iterations < 1:
        raise ValueError(f"outline_update: iterations: expected an int >= 1, got {iterations}")
    B, H, n = prior_mean.shape
    x0 = prior_mean
    if start is not None:
        if start_belief is None or start.shape != (B, n) or start_belief.shape != (B,):
            raise ValueError(f"outline_update: start: expected (B, n) = {(B, n)} with "
                             f"start_belief (B,), got {tuple(start.shape)} and "
                             f"{None if start_belief is None else tuple(start_belief.shape)}")
        ar = torch.arange(B, device=prior_mean.device)
        sb = start_belief.to(prior_mean.device)
        start = start.to(prior_mean)
        if backtracks == 0:  # the start replaces the prior mean as the first point
            x0 = prior_mean.clone()
            x0[ar, sb] = start
        else:  # the start's chain as one more belief per mask, a copy of its prior
            prior_mean = torch.cat([prior_mean, prior_mean[ar, sb][:, None]], 1)
            prior_cov = torch.cat([prior_cov, prior_cov[ar, sb][:, None]], 1)
            x0 = torch.cat([x0, start[:, None]], 1)
    up, lin = _iterate(outline, sd, prior_mean, prior_cov, x0, std, saturation, iterations,
                       backtracks, retract, cov_factor, finger_scale, link_factor)
    if start is None or backtracks == 0:
        return up
    # per mask, the start's chain (row H) replaces its belief's (row sb) where it ends lower
    Hs = H + 1
    own, alt = ar * Hs + sb, ar * Hs + H
    use = _no_worse(lin.rows_at(alt), lin.rows_at(own), std, saturation)
    keep = (torch.arange(Hs, device=ar.device) < H).repeat(B)
    pick = torch.arange(B * Hs, device=ar.device)
    pick[own] = torch.where(use, alt, own)
    pick = pick[keep]
    info = up.info
    info = UpdateInfo(*(None if (v := getattr(info, f.name)) is None else v[pick]
                        for f in fields(UpdateInfo)))
    return OutlineUpdate(up.mean[pick], up.cov[pick], info, up.Hm[pick], up.Hf[pick],
                         up.Ho[pick], up.halved[pick], up.refused[pick], use)


def _iterate(outline, sd, prior_mean, prior_cov, x0, std, saturation, iterations, backtracks,
             retract, cov_factor, finger_scale, link_factor=None
             ) -> tuple[OutlineUpdate, _Linearisation]:
    """The iterations of :func:`outline_update` from ``x0`` (B, H, n); also, where checked, the
    outline at the means they end at (its Jacobian: at the last linearisation)."""
    B, H, n = prior_mean.shape
    BH, K = B * H, outline.K
    m = prior_mean.reshape(BH, n)
    P = prior_cov.reshape(BH, n, n)
    dev = m.device
    # the prior's factor: the update's (solved in the state's dimension) and J's prior term
    L, bad = torch.linalg.cholesky_ex(P)
    pd = bad == 0  # (a row whose prior has no factor keeps it)
    L = torch.where(pd[:, None, None], L, torch.eye(n, dtype=m.dtype, device=dev))
    checked = pd if backtracks > 0 else torch.zeros_like(pd)  # the rows whose steps are checked
    fs = None if finger_scale is None else finger_scale.to(m).repeat_interleave(H, 0)  # (BH,)
    lf = None if link_factor is None else link_factor.to(m).repeat_interleave(H, 0)  # (BH, S)

    def linearise(x: Tensor, idx: Tensor | None) -> _Linearisation:
        """The outline at states ``x`` (R, n) of rows ``idx`` (R,) (None: all BH, in order)."""
        fs_x = fs if fs is None or idx is None else fs[idx]  # (R,) those rows' scales
        lf_x = lf if lf is None or idx is None else lf[idx]
        # (R, K, 2), (R, K, 2, n), (R, K), (R, K, 2)
        p, J, vis, dp_df, dp_do = outline.points_and_jacobian(
            x, fs_x, thickness=True, link_factor=lf_x, overhang=True)
        if idx is not None:  # the maps are per mask: place the rows among all B·H
            p_all = p.new_zeros(BH, K, 2)
            p_all[idx] = p
        else:
            p_all = p
        d, g, ok = sd.sample(p_all.reshape(B, H * K, 2))
        d, g, ok = d.reshape(BH, K), g.reshape(BH, K, 2), ok.reshape(BH, K)
        if idx is not None:
            d, g, ok = d[idx], g[idx], ok[idx]
        # (R, K, n): ∂d/∂x = ∇dᵀ ∂p/∂x, written out (a broadcast product summed over the 2
        # image axes is ~3× slower)
        Hm = torch.addcmul(g[..., 0, None] * J[..., 0, :], g[..., 1, None], J[..., 1, :])
        Hf = (g * dp_df).sum(-1)
        Ho = (g * dp_do).sum(-1)
        prior = d.new_zeros(len(d))
        if backtracks > 0:  # (the unchecked update never compares costs)
            Li = L if idx is None else L[idx]
            e = x - (m if idx is None else m[idx])
            prior = torch.linalg.solve_triangular(Li, e[..., None], upper=False)[..., 0] \
                .square().sum(-1)
        return _Linearisation(d, Hm, Hf, Ho, vis, ok, prior)

    x = x0.reshape(BH, n).clone()
    lin = linearise(x, None)
    halved = torch.zeros(BH, dtype=torch.long, device=dev)
    refused = torch.zeros(BH, dtype=torch.long, device=dev)
    every = torch.arange(BH, device=dev)
    for it in range(iterations):
        last = it == iterations - 1
        rows = lin.vis & lin.inside & (lin.d.abs() < saturation)  # the samples that count
        var = std ** 2 * (1 + (lin.d / (3 * std)) ** 2)
        # h linearised at x, evaluated at the prior mean: h(x) + H (x̄ - x)
        y_hat = lin.d + matvec(lin.Hm, m - x)
        x_new, cov, info = _update_whitened(
            m, P, y_hat, lin.Hm, var, rows, chol=(L, pd), need_cov=last,
            cov_R=var * cov_factor if cov_factor != 1 else None)
        x_new = retract(m, x_new)
        Hm_used, Hf_used, Ho_used = lin.Hm, lin.Hf, lin.Ho
        if backtracks == 0:
            x = x_new
            if not last:
                lin = linearise(x, None)
            continue
        step = x_new - x
        pend, alpha = every, 1.0
        tries = torch.zeros(BH, dtype=torch.long, device=dev)  # halvings before it was taken
        for k in range(backtracks + 1):
            trial = x_new[pend] if k == 0 else x[pend] + alpha * step[pend]
            at = linearise(trial, None if k == 0 else pend)
            here = lin if k == 0 else lin.rows_at(pend)
            good = _no_worse(at, here, std, saturation) | ~checked[pend]
            x[pend[good]] = trial[good]
            if k == 0 and bool(good.all()):
                lin = at
            else:  # (on the last step, the Jacobian used stays: the rest is of the means)
                lin.put(pend, at, good, _FIELDS if not last else _FIELDS_AT)
            tries[pend[good]] = k
            pend = pend[~good]
            if not len(pend):
                break
            alpha *= 0.5
        halved += (tries > 0).long()
        refused[pend] += 1
    return OutlineUpdate(x, cov, info, Hm_used, Hf_used, Ho_used, halved, refused), lin
