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
exactly, one of them takes the pixel (the palm before a capsule, then the first capsule): a
one-sided derivative. The forward records which part the union took at each pixel (the
``winner`` map of :func:`~.fast._union`), so the backward looks nothing up by comparing values.
Only pixels in the soft edge and the distance band are evaluated, and only those with a slope
are visited, about a quarter of the reached ones on the coarse grid.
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
from .soft import _EPS2, CUT, TILE

__all__ = ["analytic_energy_sums"]

_T2_BITS = (TILE * TILE).bit_length() - 1  # a flat (pair, pixel) index >> this is the pair
assert 1 << _T2_BITS == TILE * TILE, "TILE² must be a power of two"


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
        sdf, win = _union(grid, Fc, hr, Fp, ph, pairs, winner=True)
        flat = _flat_tiles(target, seq, pairs[0], pairs[1])
        sums, mask = _pair_sums(sdf.clone(), pairs[1], flat, target, sharpness, with_mask=True)
        out.index_add_(0, pairs[0], sums)
        ctx.values = sdf, win, mask
        ctx.flat, ctx.target, ctx.k = flat, target, sharpness
        return out

    @staticmethod
    def backward(ctx, G):
        none = (None,) * 5
        Fc, hr, Fp, ph = ctx.saved_tensors
        if ctx.pairs is None:  # no part reaches the grid: no slope anywhere
            return tuple(torch.zeros_like(v) for v in (Fc, hr, Fp, ph)) + none
        sdf, win, mask = ctx.values
        hand, tile, Kp, _, tri_hp, tri_tile, _ = ctx.pairs
        # most pixels have no slope (deep inside, far outside, no target near); each of the
        # others sends its slope to the part whose value the union took there
        T2 = TILE * TILE
        pix, g_all = _slopes(sdf, mask, hand, ctx.flat, ctx.target, ctx.k, G)  # (n,) each
        part = win.view(-1).index_select(0, pix).long()  # -1 the palm, else a triple
        corners, basis = _tables(ctx.target.grid, Fc.dtype, Fc.device)
        gFp, gph = torch.zeros_like(Fp), torch.zeros_like(ph)
        gFc, ghr = torch.zeros_like(Fc), torch.zeros_like(hr)
        on_palm = part < 0
        # (one nonzero per set, then gathers: each boolean index would scan again)
        i_palm, i_cap = on_palm.nonzero()[:, 0], (~on_palm).nonzero()[:, 0]
        if Kp and i_palm.numel():
            at = pix.index_select(0, i_palm)
            k, j = at >> _T2_BITS, at & (T2 - 1)
            h = hand.index_select(0, k)
            p1 = _pixels(corners, basis, tile.index_select(0, k), j)  # (n, 3): 1, x, y
            u = _rows_at(Fp.index_select(0, h), p1)  # (n, slabs) slab coordinates
            slab = (u.abs() - ph.index_select(0, h)).argmax(1, keepdim=True)
            g = g_all.index_select(0, i_palm)
            row = h * Fp.shape[1] + slab[:, 0]
            gFp.view(-1, 3).index_add_(0, row, (g * u.gather(1, slab)[:, 0].sign())[:, None] * p1)
            gph.view(-1).index_add_(0, row, -g)
        if tri_hp.numel() and i_cap.numel():
            q, j = part.index_select(0, i_cap), pix.index_select(0, i_cap) & (T2 - 1)
            hp = tri_hp.index_select(0, q)
            p1 = _pixels(corners, basis, tri_tile.index_select(0, q), j)
            F = Fc.view(-1, 2, 3).index_select(0, hp)
            sw = _rows_at(F, p1)  # (n, 2): along and across the axis
            s, w = sw[:, 0], sw[:, 1]
            e = (s.abs() - hr.view(-1).index_select(0, 2 * hp)).clamp_min(0)
            g = g_all.index_select(0, i_cap)
            gr = g * (e * e + w * w + _EPS2).rsqrt()  # the general path's sqrt(· + ε)
            ge = gr * e
            dsw = torch.stack([ge * s.sign(), gr * w], -1)  # (n, 2)
            # dsw ⊗ (1, x, y), stacked (a broadcast product of these shapes is ~3× slower)
            outer = torch.stack([dsw, dsw * p1[:, 1:2], dsw * p1[:, 2:3]], -1)  # (n, 2, 3)
            gFc.view(-1, 2, 3).index_add_(0, hp, outer)
            ghr.view(-1, 2).index_add_(0, hp, torch.stack([-ge, -g], -1))
        return (gFc, ghr, gFp, gph) + none


def _rows_at(F: Tensor, p1: Tensor) -> Tensor:
    """Frame rows (n, k, 3) at points (n, 3) ``(1, x, y)``: (n, k). Written out: a broadcast
    product and sum over the last 3 is ~10× slower on CPU."""
    return torch.addcmul(torch.addcmul(F[..., 0], F[..., 1], p1[:, 1:2]), F[..., 2], p1[:, 2:3])


def _pixels(corners: Tensor, basis: Tensor, tile: Tensor, j: Tensor) -> Tensor:
    """Homogeneous grid points (n, 3) ``(1, x, y)`` of pixel ``j`` of tiles ``tile`` (n,)."""
    c = corners.index_select(0, tile)
    b = basis.index_select(1, j)
    return torch.stack([b[0], c[:, 0] + b[1], c[:, 1] + b[2]], -1)


def _slopes(sdf: Tensor, mask: Tensor, hand: Tensor, flat: Tensor, target, k: float,
            G: Tensor) -> tuple[Tensor, Tensor]:
    """``Σ_j G[hand, j] ∂sum_j/∂sdf`` at the pixels of the K pairs where it is not 0:
    ``(pix (n,), slope (n,))``, ``pix`` flat into (K, TILE²); ``mask`` (K, TILE²) the
    forward's soft mask, whose sigmoid is taken back from it (not evaluated again on the band
    alone: a float32 sigmoid rounds differently in a kernel's vectorised body and its scalar
    tail, so a pixel's slope would depend on how many band pixels the batch has).

    The sums are ``Σ m t, Σ m, Σ m dt, Σ t clamp(sdf, 0, τ)/τ`` (and a count, constant) with the
    stretched, clamped soft mask ``m`` of :func:`~torchhand.render.soft.soft_mask`: ``m`` has a
    slope only on the soft edge ``|sdf| < CUT / k`` and the distance term on ``0 <= sdf <= τ``,
    so only the pixels of those bands (1 % wider, for round-off) are evaluated, by
    the same formulas a dense evaluation uses."""
    tau = target.truncation
    T2 = TILE * TILE
    edge = 1.01 * CUT / k + 1e-6
    band = (sdf > -edge) & (sdf <= max(edge, tau))
    pix = band.view(-1).nonzero()[:, 0]
    pair, j = pix >> _T2_BITS, pix & (T2 - 1)
    d = sdf.view(-1).index_select(0, pix)
    row = flat.index_select(0, pair) * (2 * T2) + j  # the pixel's t in the (R, 2, T²) maps
    maps = target.maps.reshape(-1)
    t, dt = maps.index_select(0, row), maps.index_select(0, row + T2)
    # the upstream gradient of each pixel's hand, the four sums that have a slope: (4, n)
    g0, g1, g2, g3 = G[:, :4].T.contiguous().index_select(1, hand.index_select(0, pair))
    m = mask.view(-1).index_select(0, pix)  # clamped (invalid pixels: 0, no slope)
    sig = m * (1.0 / _STRETCH) + _EPS
    dm = torch.where((m > 0) & (m < 1), sig * (1 - sig) * (-k * _STRETCH), 0.0)
    slope = dm * (g0 * t + g1 + g2 * dt)
    slope = slope + torch.where((d >= 0) & (d <= tau), t * (g3 / tau), 0.0)
    keep = (slope != 0).nonzero()[:, 0]
    return pix.index_select(0, keep), slope.index_select(0, keep)
