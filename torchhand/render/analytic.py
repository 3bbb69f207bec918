"""The score's gradient by hand: the fast path forward, an analytic backward.

Autograd through the general rasteriser records every (hand, tile, part) triple's distance and
the ``index_reduce`` that merges them, and its backward replays all of it: in the coarse
refinement that backward was ~60 % of a tracked frame. Here the forward is the no-grad fast path
of :mod:`torchhand.render.fast` (same numbers as ranking), and the backward needs only, per
pixel, the slope of the five sums in the union's sdf and the part that is the union there:

* ``∂E/∂sdf`` from the soft mask's slope ``m'`` and the truncated distance's ``[0 ≤ sdf ≤ τ]``;
* a capsule's ``sdf = |(e, w)| - r`` with ``e = max(|s| - half, 0)``, ``(s, w)`` affine in the
  pixel (the frame rows ``F``): ``∂/∂F = (sign(s) e, w) / |(e, w)| ⊗ (1, x, y)``,
  ``∂/∂half = -e / |(e, w)|``, ``∂/∂r = -1``;
* the palm's ``sdf = max_i |n_i · (p - c)| - half_i``: the winning slab's row gets
  ``sign(u_i) (1, x, y)``, its half-width ``-1``.

Those sum to gradients of the part tables ``(Fc, hr, Fp, ph)`` (:func:`~.fast._part_tables`), and
autograd takes them on through the frames to the primitives and the states. Where two parts tie
exactly, one of them takes the pixel (the palm before a capsule): a one-sided derivative.
Only pixels with a slope are visited, about a quarter of the reached ones on the coarse grid.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .fast import (
    _EPS,
    _STRETCH,
    _flat_tiles,
    _pair_sums,
    _pairs,
    _part_tables,
    _tables,
    _union,
)
from .primitives import Primitives
from .soft import _EPS2, TILE

__all__ = ["analytic_energy_sums"]


def analytic_energy_sums(pr: Primitives, seq: Tensor, target, sharpness: float,
                         cutoff: float) -> Tensor:
    """The sums (M, 5) of :func:`~torchhand.render.fast.fast_energy_sums`, differentiable w.r.t.
    ``pr`` by the analytic backward (module docstring); ``seq`` (M,) each hand's target."""
    Fc, hr, Fp, ph = _part_tables(pr)
    bare = Primitives(pr.a.detach(), pr.b.detach(), pr.radius.detach(), pr.centre.detach(),
                      pr.gen.detach(), pr.finger)
    return _Sums.apply(Fc, hr, Fp, ph, bare, seq, target, float(sharpness), float(cutoff))


class _Sums(torch.autograd.Function):
    @staticmethod
    def forward(ctx, Fc, hr, Fp, ph, pr, seq, target, sharpness, cutoff):
        grid = target.grid
        out = Fc.new_zeros(pr.M, 5)
        pairs = _pairs(pr, grid, cutoff + grid.half_diagonal, Fc, hr, Fp, ph)
        ctx.pairs = pairs
        ctx.save_for_backward(Fc, hr, Fp, ph)
        if pairs is None:
            return out
        sdf, palm, caps = _union(grid, Fc, hr, Fp, ph, pairs, parts=True)
        flat = _flat_tiles(target, seq, pairs[0], pairs[1])
        out.index_add_(0, pairs[0], _pair_sums(sdf.clone(), pairs[1], flat, target, sharpness))
        ctx.values = sdf, palm, caps
        ctx.flat, ctx.target, ctx.k = flat, target, sharpness
        return out

    @staticmethod
    def backward(ctx, G):
        none = (None,) * 5
        Fc, hr, Fp, ph = ctx.saved_tensors
        if ctx.pairs is None:  # no part reaches the grid: no slope anywhere
            return tuple(torch.zeros_like(v) for v in (Fc, hr, Fp, ph)) + none
        sdf, palm, caps = ctx.values
        hand, tile, Kp, _, tri_hp, tri_tile, tri_row = ctx.pairs
        gs = _sdf_slope(sdf, hand, tile, ctx.flat, ctx.target, ctx.k, G)  # (K, TILE²)
        # most pixels have no slope (deep inside, far outside, no target near): NaN there
        # leaves them out of the equality tests below
        live = torch.where(gs != 0, sdf, float("nan"))
        corners, basis = _tables(ctx.target.grid, Fc.dtype, Fc.device)
        gFp, gph = torch.zeros_like(Fp), torch.zeros_like(ph)
        gFc, ghr = torch.zeros_like(Fc), torch.zeros_like(hr)
        # each live pixel's gradient goes to the part whose value the union took there
        if palm is not None:
            k, j = (palm == live[:Kp]).nonzero(as_tuple=True)
            h = hand.index_select(0, k)
            p1 = _pixels(corners, basis, tile.index_select(0, k), j)  # (n, 3): 1, x, y
            u = (Fp.index_select(0, h) * p1[:, None]).sum(-1)  # (n, 3) slab coordinates
            slab = (u.abs() - ph.index_select(0, h)).argmax(1, keepdim=True)
            flat_kj = k * (TILE * TILE) + j
            g = gs.view(-1).index_select(0, flat_kj)
            row = h * 3 + slab[:, 0]
            gFp.view(-1, 3).index_add_(0, row, (g * u.gather(1, slab)[:, 0].sign())[:, None] * p1)
            gph.view(-1).index_add_(0, row, -g)
            live.view(-1).index_fill_(0, flat_kj, float("nan"))  # taken
        if caps is not None:
            q, j = (caps == live.index_select(0, tri_row)).nonzero(as_tuple=True)
            pix = tri_row.index_select(0, q) * TILE * TILE + j
            ids = torch.arange(q.numel(), device=q.device)
            first = torch.full((live.numel(),), q.numel(), dtype=torch.long, device=q.device)
            first.scatter_reduce_(0, pix, ids, "amin")
            one = first.index_select(0, pix) == ids
            q, j, pix = q[one], j[one], pix[one]  # two capsules tie: the first takes it
            hp = tri_hp.index_select(0, q)
            p1 = _pixels(corners, basis, tri_tile.index_select(0, q), j)
            F = Fc.view(-1, 2, 3).index_select(0, hp)
            sw = (F * p1[:, None]).sum(-1)  # (n, 2): along and across the axis
            s, w = sw[:, 0], sw[:, 1]
            e = (s.abs() - hr.view(-1).index_select(0, 2 * hp)).clamp_min(0)
            g = gs.view(-1).index_select(0, pix)
            gr = g * (e * e + w * w + _EPS2).rsqrt()  # the general path's sqrt(· + ε)
            ge = gr * e
            dsw = torch.stack([ge * s.sign(), gr * w], -1)  # (n, 2)
            gFc.view(-1, 2, 3).index_add_(0, hp, dsw[:, :, None] * p1[:, None, :])
            ghr.view(-1, 2).index_add_(0, hp, torch.stack([-ge, -g], -1))
        return (gFc, ghr, gFp, gph) + none


def _pixels(corners: Tensor, basis: Tensor, tile: Tensor, j: Tensor) -> Tensor:
    """Homogeneous grid points (n, 3) ``(1, x, y)`` of pixel ``j`` of tiles ``tile`` (n,)."""
    c = corners.index_select(0, tile)
    b = basis.index_select(1, j)
    return torch.stack([b[0], c[:, 0] + b[1], c[:, 1] + b[2]], -1)


def _sdf_slope(sdf: Tensor, hand: Tensor, tile: Tensor, flat: Tensor, target, k: float,
               G: Tensor) -> Tensor:
    """``Σ_j G[hand, j] ∂sum_j/∂sdf`` at every pixel of the K pairs: (K, TILE²).

    The sums are ``Σ m t, Σ m, Σ m dt, Σ t clamp(sdf, 0, τ)/τ`` (and a count, constant) with the
    stretched, clamped soft mask ``m`` of :func:`~torchhand.render.soft.soft_mask`."""
    grid, tau = target.grid, target.truncation
    maps = target.maps.view(-1, 2, TILE * TILE).index_select(0, flat)
    t, dt = maps[:, 0], maps[:, 1]
    g = G.index_select(0, hand)  # (K, 5)
    sig = torch.sigmoid(sdf * -k)
    raw = (sig - _EPS) * _STRETCH
    dm = torch.where((raw > 0) & (raw < 1), sig * (1 - sig) * (-k * _STRETCH), 0.0)
    if not grid.all_valid:
        dm = torch.where(grid.valid.index_select(0, tile), dm, 0.0)
    slope = dm * (g[:, 0, None] * t + g[:, 1, None] + g[:, 2, None] * dt)
    near = (sdf >= 0) & (sdf <= tau)
    return slope + torch.where(near, t * (g[:, 3, None] / tau), 0.0)
