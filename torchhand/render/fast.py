"""The no-grad fast path of the tiled rasteriser and of the fused score (ranking candidates).

Same numbers as the general path of :mod:`~torchhand.render.soft` and
:mod:`~torchhand.render.score` (up to round-off), organised for eager CPU throughput instead of
autograd:

* **Coarse window.** The union of the chunk's part bounding boxes, grown by the culling reach,
  picks a window of tiles; tile centres outside it are never tested.
* **Cheap culling.** The test at the window's tile centres is one GEMM per kind of part and
  compares squared distances (no sqrt); parameters are gathered with ``index_select``.
* **Rank blocks instead of a scatter-min.** The (hand, tile) pairs are sorted by (palm reaches
  it, number of capsules that reach it), descending. The r-th reaching capsule of every pair
  then forms two contiguous row ranges of the pair table (one among the pairs the palm reaches,
  one among the rest), so merging the union's minimum is a few in-place ``minimum`` on slices;
  the palm writes the first rows directly.
* **In place, float dtype of the input.** Temporaries are reused; nothing records autograd.

Opt-in, :func:`compiled_kernel` fuses everything after the culling (the parts that reach a pair
at each of its pixels, union, soft mask and the four sums) into one ``torch.compile`` kernel,
called once per group of pairs that the same number of capsules (and the palm or not) reach;
under autograd torch.compile derives its backward (:func:`compiled_energy_sums`).
``tiled_sdf`` / ``energy_of_primitives`` dispatch here when no gradient is needed.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from .primitives import Primitives
from .soft import CUT, TILE, Grid, _capsule_frames, _palm_frames

__all__ = ["compiled_energy_sums", "compiled_kernel", "fast_chunk", "fast_energy_sums",
           "fast_tiled_sdf", "needs_grad"]

_EPS = 1.0 / (1.0 + math.exp(CUT))
_BROKEN: list = []  # the error that disabled the compiled kernel, if one did
_STRETCH = 1.0 / (1.0 - 2 * _EPS)


def needs_grad(pr: Primitives) -> bool:
    """Whether autograd would record through ``pr`` (then the general path is used)."""
    return torch.is_grad_enabled() and any(
        t.requires_grad for t in (pr.a, pr.b, pr.radius, pr.centre, pr.gen))


def fast_chunk(grid: Grid, compiled: bool = False) -> int:
    """Hands per chunk of the fast path. Tuned on two_finger (2 cores, 4096 candidates): eager,
    512 at 64², 256 at 128² were fastest (per-call overhead dominates below, cache misses and
    page faults above: at 128² a chunk's capsule values are ~10 MiB); the compiled kernel keeps
    no per-pixel temporaries and liked 4096 at 64², 2048 at 128² (fewer calls per group)."""
    if compiled:
        return int(min(4096, max(64, 2**19 // grid.n_tiles)))
    return int(min(512, max(32, 2**16 // grid.n_tiles)))


# --------------------------------------------------------------------------- per-grid tables
_TABLES: dict[tuple, tuple[Tensor, Tensor]] = {}


def _tables(grid: Grid, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """Tile corners (n_t, 2) ``(tx, ty)`` and the in-tile pixel basis (3, TILE²) ``(1, dx, dy)``."""
    key = (grid.height, grid.width, dtype, device)
    if key not in _TABLES:
        _TABLES[key] = (torch.stack([grid.tx, grid.ty], -1).to(dtype),
                        grid.basis.to(dtype).contiguous())
    return _TABLES[key]


def _part_tables(pr: Primitives) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Capsule frames (M, S, 2, 3) (rows s, w; columns 1, x, y) with ``[half, radius]`` (M, S, 2);
    palm slab frames (M, G, 3) with half-widths (M, G) (G slabs: 3 for the box)."""
    Fc, half = _capsule_frames(pr)
    Fp, phalf = _palm_frames(pr.centre, pr.gen)
    return (Fc.contiguous(), torch.stack([half, pr.radius], -1), Fp.contiguous(),
            phalf.contiguous())


def _window(pr: Primitives, grid: Grid, reach: float) -> tuple[int, int, int, int]:
    """Tile rows [y0, y1) and columns [x0, x1) whose centres can be within ``reach`` of a part of
    any hand (bounding boxes; the exact test follows)."""
    if pr.M == 0:
        return 0, 0, 0, 0
    lo = torch.minimum(pr.a, pr.b) - pr.radius[..., None]  # (M, S, 2)
    hi = torch.maximum(pr.a, pr.b) + pr.radius[..., None]
    ext = 0.5 * pr.gen.abs().sum(1)  # (M, 2) half-extent of the zonotope
    lo = torch.minimum(lo.amin((0, 1)), (pr.centre - ext).amin(0)) - reach
    hi = torch.maximum(hi.amax((0, 1)), (pr.centre + ext).amax(0)) + reach
    c = 0.5 * (TILE - 1)  # tile i's centre is i·TILE + c
    b = torch.cat([((lo - c) / TILE).floor(), ((hi - c) / TILE).ceil() + 1]).tolist()
    if not all(math.isfinite(v) for v in b):
        return 0, grid.nty, 0, grid.ntx
    x0, y0, x1, y1 = (int(v) for v in b)
    return (max(y0, 0), min(y1, grid.nty), max(x0, 0), min(x1, grid.ntx))


def _shifted(F: Tensor, corner: Tensor) -> Tensor:
    """Frames (Q, k, 3) re-expressed for offsets from tile corners (Q, 2), as a (Q k, 3) matrix."""
    c0 = torch.addcmul(F[..., 0], F[..., 1], corner[:, None, 0]).addcmul_(F[..., 2],
                                                                         corner[:, None, 1])
    return torch.cat([c0[..., None], F[..., 1:]], -1).view(-1, 3)


# --------------------------------------------------------------------------- the rasteriser
def _pairs(pr: Primitives, grid: Grid, reach: float, Fc: Tensor, hr: Tensor, Fp: Tensor,
           ph: Tensor):
    """Culling at tile centres and the rank-block layout of the surviving pairs.

    Returns ``(hand, tile, Kp, blocks, tri_hand_part, tri_tile, tri_row)`` or None when
    nothing is reached: pairs sorted with the palm's first (``Kp`` of them), ``blocks`` the
    (start, end) pair-row ranges of the capsule triples in order, ``tri_*`` the triples (flat
    hand·S + part, tile, and pair row) in that order.
    """
    M, S = Fc.shape[:2]
    y0, y1, x0, x1 = _window(pr, grid, reach)
    if y0 >= y1 or x0 >= x1:
        return None
    ntx = grid.ntx
    wtiles = (torch.arange(y0, y1, device=Fc.device)[:, None] * ntx
              + torch.arange(x0, x1, device=Fc.device)).view(-1)  # window tiles, row-major
    nw = wtiles.numel()
    centres = grid.centres.to(Fc.dtype).index_select(1, wtiles)  # (3, nw)
    sw = (Fc.view(-1, 3) @ centres).view(M, S, 2, nw)
    e = sw[:, :, 0].abs_().sub_(hr[..., 0, None]).clamp_min_(0)
    d2 = e.mul_(e).addcmul_(sw[:, :, 1], sw[:, :, 1])  # (M, S, nw) squared distance
    rr = hr[..., 1] + reach
    cap_on = d2 < (rr * rr)[..., None]
    v = (Fp.view(-1, 3) @ centres).view(M, -1, nw).abs_().sub_(ph[..., None]).amax(1)
    key = cap_on.sum(1, dtype=torch.int32).add_(v < reach, alpha=S + 1)  # (M, nw)
    kv, order = key.view(-1).sort(descending=True, stable=True)
    K = int((kv > 0).sum())
    if K == 0:
        return None
    kv, order = kv[:K], order[:K]
    on_pal = kv > S
    Kp = int(on_pal.sum())
    cc = kv - on_pal * (S + 1)  # capsules per pair, descending within each group
    hand = order // nw
    tile = wtiles.index_select(0, order - hand * nw)
    # the capsules reaching each pair, packed to the front
    rows = cap_on.transpose(1, 2).reshape(M * nw, S).index_select(0, order)  # (K, S) bool
    packed = rows.to(torch.int8).sort(dim=1, descending=True, stable=True).indices
    ranks = torch.arange(S, device=cc.device)
    sel = ranks[:, None] < cc  # (S, K): slot r of pair row k exists
    r_i, k_i = sel.nonzero(as_tuple=True)  # rank-major, rows ascending: the blocks in order
    a = sel[:, :Kp].sum(1).tolist()  # rows per rank among the palm pairs
    b = sel[:, Kp:].sum(1).tolist()
    blocks = []
    for ar, br in zip(a, b):
        if ar:
            blocks.append((0, ar))
        if br:
            blocks.append((Kp, Kp + br))
    tri_hp = hand.index_select(0, k_i) * S + packed[k_i, r_i]
    return hand, tile, Kp, blocks, tri_hp, tile.index_select(0, k_i), k_i


def _raster(pr: Primitives, grid: Grid, reach: float):
    """Unclamped union sdf (K, TILE²) on the reached pairs, with hand (K,) and tile (K,)."""
    Fc, hr, Fp, ph = _part_tables(pr)
    got = _pairs(pr, grid, reach, Fc, hr, Fp, ph)
    if got is None:
        return None
    return got[0], got[1], _union(grid, Fc, hr, Fp, ph, got)


def _union(grid: Grid, Fc: Tensor, hr: Tensor, Fp: Tensor, ph: Tensor, pairs,
           winner: bool = False):
    """The union's sdf (K, TILE²) on the pairs of :func:`_pairs` (``pairs``, its result), from
    the part tables of :func:`_part_tables`. ``winner``: ``(sdf, win)`` instead, ``win``
    (K, TILE²) int32 the part whose value the union took at each pixel: -1 the palm, else the
    capsule triple's index (into ``pairs``' ``tri_*``). Ties go to the palm, then to the
    triple first in order (the lowest rank), as a strict ``<`` over the blocks gives them."""
    hand, tile, Kp, blocks, tri_hp, tri_tile, _ = pairs
    K = hand.numel()
    corners, basis = _tables(grid, Fc.dtype, Fc.device)
    sdf = Fc.new_empty(K, TILE * TILE)
    win = torch.full((K, TILE * TILE), -1, dtype=torch.int32, device=Fc.device) \
        if winner else None
    if Kp:
        h = hand[:Kp]
        F = _shifted(Fp.index_select(0, h), corners.index_select(0, tile[:Kp]))
        v = (F @ basis).view(Kp, Fp.shape[1], -1).abs_().sub_(ph.index_select(0, h)[..., None])
        torch.amax(v, 1, out=sdf[:Kp])
    Q = tri_hp.numel()
    if Q:
        F = _shifted(Fc.view(-1, 2, 3).index_select(0, tri_hp), corners.index_select(0, tri_tile))
        P = hr.view(-1, 2).index_select(0, tri_hp)  # (Q, 2): half, radius
        sw = (F @ basis).view(Q, 2, -1)
        s, w = sw[:, 0], sw[:, 1]
        e = s.abs_().sub_(P[:, 0, None]).clamp_min_(0)
        d = e.mul_(e).addcmul_(w, w).sqrt_().sub_(P[:, 1, None])  # (Q, TILE²)
        q, fresh = 0, True  # the non-palm rows hold nothing until their first block
        ids = torch.arange(Q, dtype=torch.int32, device=Fc.device)[:, None] if winner else None
        for lo, hi in blocks:
            n = hi - lo
            if lo == Kp and fresh:
                sdf[lo:hi].copy_(d[q:q + n])
                if winner:
                    win[lo:hi] = ids[q:q + n]
                fresh = False
            else:
                if winner:
                    won = d[q:q + n] < sdf[lo:hi]
                    torch.where(won, ids[q:q + n], win[lo:hi], out=win[lo:hi])
                torch.minimum(sdf[lo:hi], d[q:q + n], out=sdf[lo:hi])
            q += n
    return (sdf, win) if winner else sdf


def fast_tiled_sdf(pr: Primitives, grid: Grid, cutoff: float) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`~torchhand.render.soft.tiled_sdf` without autograd (pairs in another order)."""
    got = _raster(pr, grid, cutoff + grid.half_diagonal)
    if got is None:
        e = torch.zeros(0, dtype=torch.long, device=pr.a.device)
        return e, e, pr.a.new_zeros(0, TILE * TILE)
    hand, tile, sdf = got
    return hand, tile, sdf.clamp_max_(cutoff)


# --------------------------------------------------------------------------- the score
def fast_energy_sums(pr: Primitives, seq: Tensor, target, sharpness: float, cutoff: float, *,
                     compiled: bool = False) -> Tensor:
    """Per hand ``[Σ m t, Σ m, Σ m dt, Σ t clamp(sdf, 0, τ)/τ, target px in reached tiles]``
    (M, 5), the sums of :func:`~torchhand.render.score.energy_of_primitives`; ``seq`` (M,) is
    each hand's target. ``compiled``: the fused ``torch.compile`` kernel (see
    :func:`compiled_kernel`) instead of the eager rank blocks."""
    if compiled:
        got = compiled_energy_sums(pr, seq, target, sharpness, cutoff)
        if got is not None:
            return got
    grid = target.grid
    out = pr.a.new_zeros(pr.M, 5)
    got = _raster(pr, grid, cutoff + grid.half_diagonal)
    if got is None:
        return out
    hand, tile, sdf = got
    return out.index_add_(0, hand, _pair_sums(sdf, tile, _flat_tiles(target, seq, hand, tile),
                                              target, sharpness))


def _pair_sums(sdf: Tensor, tile: Tensor, flat: Tensor, target, sharpness: float,
               with_mask: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """The five sums (K, 5) of each pair from its union sdf (K, TILE²), which is overwritten;
    ``flat`` (K,) the pairs' target rows (:func:`_flat_tiles`). ``with_mask``: also the soft
    mask (K, TILE²), for the analytic backward's slopes."""
    grid, tau = target.grid, target.truncation
    maps = target.maps.view(-1, 2, TILE * TILE).index_select(0, flat)  # (K, 2, TILE²): t, dt
    m = torch.mul(sdf, -sharpness).sigmoid_().sub_(_EPS).mul_(_STRETCH).clamp_(0, 1)
    if not grid.all_valid:
        m.mul_(grid.valid.index_select(0, tile))
    md = torch.bmm(maps, m[:, :, None])[..., 0]  # (K, 2): Σ m t, Σ m dt
    sums = torch.stack([md[:, 0], m.sum(-1), md[:, 1],
                        torch.linalg.vecdot(maps[:, 0], sdf.clamp_(0, tau)) * (1.0 / tau),
                        target.count.view(-1).index_select(0, flat)], -1)
    return (sums, m) if with_mask else sums


def compiled_energy_sums(pr: Primitives, seq: Tensor, target, sharpness: float,
                         cutoff: float) -> Tensor | None:
    """The sums of :func:`fast_energy_sums` by the compiled kernel, differentiable w.r.t. ``pr``
    where it needs a gradient (torch.compile derives the fused backward: a gradient step of
    refinement costs ~2/3 of the autograd path's). None where compiling failed (warned once;
    the caller then takes an eager path)."""
    if _BROKEN:
        return None
    try:
        return _compiled_sums(pr, seq, target, sharpness, cutoff)
    except Exception as err:  # no C++ compiler, an unsupported platform: score eagerly
        _BROKEN.append(err)
        warnings.warn(f"torchhand.render: the compiled kernel failed ({type(err).__name__}:"
                      f" {str(err)[:200]}); scoring with the eager path from now on",
                      RuntimeWarning, stacklevel=3)
        return None


def _flat_tiles(target, seq: Tensor, hand: Tensor, tile: Tensor) -> Tensor:
    """Rows of the (B · n_t) target tables of each pair."""
    if target.maps.shape[0] == 1:
        return tile
    return seq.index_select(0, hand) * target.grid.n_tiles + tile


# --------------------------------------------------------------------------- compiled kernel
def _fused_sums(capF: Tensor, hr: Tensor, idx: Tensor, palF: Tensor, ph: Tensor,
                palm: Tensor | None, corners: Tensor, basis: Tensor, maps: Tensor,
                count: Tensor, valid: Tensor | None, flat: Tensor, tile: Tensor,
                sharpness: float, tau: float) -> Tensor:
    """Per pair sums (K, 5) of a group of pairs that c capsules (and the palm, where ``palm`` is
    given) each reach, in one pass for torch.compile (the gathers fuse into the loads).

    capF (R, 2, 3), hr (R, 2): capsule rows (hand · S + part); idx (K, c) the rows reaching each
    pair; palF (M, G, 3), ph (M, G), palm (K,) the pair's hand or None; corners (n_t, 2),
    basis (3, TILE²) as :func:`_tables`; maps (R', 2, TILE²), count (R',) target tables with
    flat (K,) the pair's row; tile (K,); valid (n_t, TILE²) float, or None where every pixel
    of every tile is on the raster.
    """
    F = capF[idx]  # (K, c, 2, 3)
    h = hr[idx]
    c = corners[tile]
    Xb = (c[:, 0, None] + basis[1])[:, None, :]  # (K, 1, TILE²) absolute pixel centres
    Yb = (c[:, 1, None] + basis[2])[:, None, :]
    s = F[..., 0, 0, None] + F[..., 0, 1, None] * Xb + F[..., 0, 2, None] * Yb  # (K, c, T²)
    w = F[..., 1, 0, None] + F[..., 1, 1, None] * Xb + F[..., 1, 2, None] * Yb
    e = (s.abs() - h[..., 0, None]).clamp_min(0)
    sdf = (torch.sqrt(e * e + w * w) - h[..., 1, None]).amin(1)  # (K, T²)
    if palm is not None:
        P = palF[palm]  # (K, G, 3)
        v = P[..., 0, None] + P[..., 1, None] * Xb + P[..., 2, None] * Yb
        sdf = torch.minimum(sdf, (v.abs() - ph[palm][..., None]).amax(1))
    m = ((torch.sigmoid(sdf * -sharpness) - _EPS) * _STRETCH).clamp(0, 1)
    if valid is not None:  # tiles overhang the raster's edge
        m = m * valid[tile]
    mp = maps[flat]
    t, dt = mp[:, 0], mp[:, 1]
    return torch.stack([(m * t).sum(-1), m.sum(-1), (m * dt).sum(-1),
                        (t * sdf.clamp(0, tau)).sum(-1) * (1.0 / tau), count[flat]], -1)


_COMPILED: list = []


def compiled_kernel():
    """The ``torch.compile``-d :func:`_fused_sums`, compiled on first use (seconds; once with and
    once without the palm per grid and dtype) and cached by inductor on disk across processes.
    Call it through :func:`_run_kernel`, which marks the sizes that change between calls."""
    if not _COMPILED:
        _COMPILED.append(torch.compile(_fused_sums, dynamic=None))
    return _COMPILED[0]


# the arguments of _fused_sums whose first size changes from call to call (pairs, capsule
# slots, hands, target rows); the grid's tables keep theirs
_DYNAMIC = {"capF": (0,), "hr": (0,), "idx": (0, 1), "palF": (0,), "ph": (0,), "palm": (0,),
            "maps": (0,), "count": (0,), "flat": (0,), "tile": (0,)}


def _run_kernel(**args) -> Tensor:
    for name, dims in _DYNAMIC.items():
        if args[name] is not None:
            for d in dims:
                torch._dynamo.maybe_mark_dynamic(args[name], d)
    # no "duck" sizes: equal sizes of unrelated arguments (pairs and hands, say) must not be
    # tied by a guard, which would fail, and recompile, at the next call
    with torch.fx.experimental._config.patch(use_duck_shape=False):
        return compiled_kernel()(**args)


def _grouped_pairs(pr: Primitives, grid: Grid, reach: float, Fc: Tensor, hr: Tensor,
                   Fp: Tensor, ph: Tensor):
    """The reached (hand, tile) pairs grouped by what reaches them: returns ``(hand, tile,
    rows, groups)`` or None, pairs sorted by (palm reaches, capsules reaching) ascending,
    ``rows`` (K, S) bool the capsules reaching each pair and ``groups`` a list of
    ``(start, end, c, palm)``."""
    M, S = Fc.shape[:2]
    y0, y1, x0, x1 = _window(pr, grid, reach)
    if y0 >= y1 or x0 >= x1:
        return None
    wtiles = (torch.arange(y0, y1, device=Fc.device)[:, None] * grid.ntx
              + torch.arange(x0, x1, device=Fc.device)).view(-1)
    nw = wtiles.numel()
    centres = grid.centres.to(Fc.dtype).index_select(1, wtiles)
    sw = (Fc.view(-1, 3) @ centres).view(M, S, 2, nw)
    e = sw[:, :, 0].abs_().sub_(hr[..., 0, None]).clamp_min_(0)
    d2 = e.mul_(e).addcmul_(sw[:, :, 1], sw[:, :, 1])
    rr = hr[..., 1] + reach
    on = (d2 < (rr * rr)[..., None]).transpose(1, 2).reshape(M * nw, S)  # (M nw, S)
    v = (Fp.view(-1, 3) @ centres).view(M, -1, nw).abs_().sub_(ph[..., None]).amax(1)
    key = on.sum(1, dtype=torch.int32).add_((v < reach).view(-1), alpha=S + 1)
    p = key.nonzero()[:, 0]
    if not p.numel():
        return None
    kv, order = key.index_select(0, p).sort(stable=True)
    p = p.index_select(0, order)
    hand = p // nw
    tile = wtiles.index_select(0, p - hand * nw)
    groups, s0 = [], 0
    for k, n in enumerate(torch.bincount(kv, minlength=2 * S + 2).tolist()):
        if n:
            groups.append((s0, s0 + n, k % (S + 1), k > S))
            s0 += n
    return hand, tile, on.index_select(0, p), groups


def _compiled_sums(pr: Primitives, seq: Tensor, target, sharpness: float,
                   cutoff: float) -> Tensor:
    """:func:`fast_energy_sums` by the compiled kernel, one call per group of pairs that the
    same number of capsules (and the palm or not) reach, so only reaching parts are evaluated.
    Groups are padded to at least two pairs and two capsule slots (duplicates, or a dummy
    capsule that is far everywhere), and the palm table to two rows: torch.compile specialises
    a size of 1, and would compile again for it."""
    grid = target.grid
    out = pr.a.new_zeros(pr.M, 5)
    Fc, hr, Fp, ph = _part_tables(pr)
    got = _grouped_pairs(pr, grid, cutoff + grid.half_diagonal, Fc, hr, Fp, ph)
    if got is None:
        return out
    hand, tile, rows, groups = got
    M, S = Fc.shape[:2]
    far = M * S  # the dummy capsule: sdf = 1e9 everywhere
    capF = torch.cat([Fc.view(-1, 2, 3), Fc.new_zeros(1, 2, 3)])
    hrr = torch.cat([hr.view(-1, 2), Fc.new_tensor([[0.0, -1e9]])])
    Fp = torch.cat([Fp, Fp.new_zeros(1, *Fp.shape[1:])])  # the padding row
    ph = torch.cat([ph, ph.new_zeros(1, ph.shape[1])])
    corners, basis = _tables(grid, Fc.dtype, Fc.device)
    valid = None if grid.all_valid else _valid(grid, Fc.dtype)
    flat = _flat_tiles(target, seq, hand, tile)
    maps, count = target.maps.view(-1, 2, TILE * TILE), target.count.view(-1)
    per = []
    for lo, hi, c, palm in groups:
        n = hi - lo
        sel = torch.arange(lo, max(hi, lo + 2), device=hand.device).clamp_max_(hi - 1)
        h = hand.index_select(0, sel)
        if c:  # the c reaching capsules of each pair, in part order
            idx = rows[lo:hi].nonzero()[:, 1].view(n, c).index_select(0, sel - lo)
            idx = idx.add_(h[:, None] * S)
            if c == 1:
                idx = idx.expand(-1, 2).contiguous()
        else:
            idx = torch.full((sel.numel(), 2), far, dtype=torch.long, device=hand.device)
        got = _run_kernel(capF=capF, hr=hrr, idx=idx, palF=Fp, ph=ph, palm=h if palm else None,
                          corners=corners, basis=basis, maps=maps, count=count, valid=valid,
                          flat=flat.index_select(0, sel), tile=tile.index_select(0, sel),
                          sharpness=float(sharpness), tau=float(target.truncation))
        per.append(got[:n])
    return out.index_add_(0, hand, torch.cat(per))


_VALID: dict[tuple, Tensor] = {}


def _valid(grid: Grid, dtype: torch.dtype) -> Tensor:
    key = (grid.height, grid.width, dtype, grid.valid.device)
    if key not in _VALID:
        _VALID[key] = grid.valid.to(dtype)
    return _VALID[key]
