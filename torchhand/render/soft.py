"""Soft silhouettes: signed distances of the primitives, culled per 8×8 tile, through a sigmoid.

Signed distance (grid pixels, negative inside) of the union of parts is the min over parts:
a capsule's is ``|p - a - h (b - a)| - r`` with ``h`` the clamped projection; the palm
zonotope's is the polygon form ``max_i (|n_i · (p - c)| - ½ Σ_j |n_i · g_j|)`` over the unit
normals ``n_i ⟂ g_i`` (three slabs whose intersection is the hexagon, five for a palm with its
corners cut; exact inside and across edges, a slight underestimate outside near a corner).

The soft mask is ``sigmoid(-sharpness · sdf)``, stretched affinely so that it is exactly 0
beyond ``sdf = CUT / sharpness`` and exactly 1 below ``-CUT / sharpness`` (the hard mask as
``sharpness → ∞``). That compact support makes culling exact: every sdf here is
1-Lipschitz, so a part whose sdf at a tile's centre exceeds the cut-off plus the tile's
half-diagonal contributes nothing anywhere in that tile and is never evaluated there. Only the
(hand, tile, part) triples that survive are rasterised, as flat ``(Q, 64)`` batches, and merged
per (hand, tile) with an ``amin`` reduction.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from ..core import check_float, check_shape
from ..model.hand import HandModel
from ..model.palm import slab_normals
from .primitives import Primitives, project_primitives

__all__ = [
    "CUT",
    "TILE",
    "Grid",
    "auto_chunk",
    "dense_sdf",
    "grid_for",
    "soft_mask",
    "soft_silhouettes",
    "tiled_sdf",
]

TILE = 8  # tile side, grid pixels
CUT = 6.0  # the mask is exactly 0 beyond sdf = CUT / sharpness (sigmoid(-6) ≈ 2.5e-3)
_EPS2 = 1e-12  # inside the sqrt: a finite gradient for a pixel centre on a segment



def _merge_min(sdf: Tensor, rows: Tensor, v: Tensor) -> Tensor:
    """``sdf[rows[q]] = min(sdf[rows[q]], v[q])`` (out of place, differentiable)."""
    with warnings.catch_warnings():  # flagged beta, but the one-index amin autograd supports
        warnings.filterwarnings("ignore", message=r"index_reduce\(\) is in beta")
        return sdf.index_reduce(0, rows, v, "amin")


@dataclass(frozen=True)
class Grid:
    """A raster of ``height × width`` pixels cut into ``TILE × TILE`` tiles.

    Attributes:
        tx, ty: (n_t,) tile corners (the first pixel centre of each tile).
        basis: (3, TILE²) homogeneous pixel offsets ``(1, dx, dy)`` inside a tile, row-major.
        centres: (3, n_t) homogeneous tile centres ``(1, cx, cy)``.
        valid: (n_t, TILE²) bool, the pixel lies inside the raster (tiles overhang the edge).
    """

    height: int
    width: int
    ntx: int
    nty: int
    tx: Tensor
    ty: Tensor
    basis: Tensor
    centres: Tensor
    valid: Tensor

    @property
    def n_tiles(self) -> int:
        return self.ntx * self.nty

    @property
    def all_valid(self) -> bool:
        return self.height % TILE == 0 and self.width % TILE == 0

    @property
    def half_diagonal(self) -> float:
        """Largest distance from a tile centre to one of its pixel centres."""
        return (TILE - 1) / math.sqrt(2)

    def to_tiles(self, img: Tensor) -> Tensor:
        """(..., H, W) -> (..., n_t, TILE²), zero-padded to whole tiles."""
        H, W = self.height, self.width
        pad = (0, self.ntx * TILE - W, 0, self.nty * TILE - H)
        img = torch.nn.functional.pad(img, pad) if any(pad) else img
        lead = img.shape[:-2]
        t = img.reshape(*lead, self.nty, TILE, self.ntx, TILE).movedim(-3, -2)
        return t.reshape(*lead, self.n_tiles, TILE * TILE)

    def from_tiles(self, tiles: Tensor) -> Tensor:
        """(..., n_t, TILE²) -> (..., H, W)."""
        lead = tiles.shape[:-2]
        img = tiles.reshape(*lead, self.nty, self.ntx, TILE, TILE).movedim(-2, -3)
        img = img.reshape(*lead, self.nty * TILE, self.ntx * TILE)
        return img[..., :self.height, :self.width]


_GRIDS: dict[tuple, Grid] = {}


def grid_for(height: int, width: int, dtype: torch.dtype, device: torch.device) -> Grid:
    """The (cached) tiled grid of a ``height × width`` raster."""
    for nm, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"{nm}: expected a positive int, got {v!r}")
    key = (height, width, dtype, device)
    if key not in _GRIDS:
        ntx, nty = -(-width // TILE), -(-height // TILE)
        kw = dict(dtype=dtype, device=device)
        ox = torch.arange(TILE, **kw).repeat(TILE)  # (TILE²,) x offset, row-major in a tile
        oy = torch.arange(TILE, **kw).repeat_interleave(TILE)
        tx = (torch.arange(ntx, **kw) * TILE).repeat(nty)  # (n_t,) tile corners
        ty = (torch.arange(nty, **kw) * TILE).repeat_interleave(ntx)
        c = 0.5 * (TILE - 1)
        _GRIDS[key] = Grid(height, width, ntx, nty, tx, ty,
                           torch.stack([torch.ones_like(ox), ox, oy]),
                           torch.stack([torch.ones_like(tx), tx + c, ty + c]),
                           (tx[:, None] + ox < width) & (ty[:, None] + oy < height))
    return _GRIDS[key]


# ------------------------------------------------------------------------------- distances
# A part is stored as affine "frames" F (..., k, 3) acting on homogeneous points (1, x, y): a
# capsule's rows give its along-axis and across-axis coordinates (s, w), the palm's the three
# slab coordinates n_i · (p - c). Evaluating on a tile is then one small matmul with the tile's
# (3, TILE²) pixel basis after moving F's origin to the tile corner.
def _capsule_frames(pr: Primitives) -> tuple[Tensor, Tensor]:
    """Capsule frames (M, S, 2, 3) (rows: s along the axis from the segment's midpoint, w
    across it) and half-lengths (M, S)."""
    d = pr.b - pr.a
    dd = (d * d).sum(-1)
    ok = dd > 1e-20  # a zero-length link is a disc: any unit axis will do
    ln = torch.sqrt(dd.clamp_min(1e-20))
    u = torch.where(ok[..., None], d / ln[..., None], torch.ones_like(d) * d.new_tensor([1.0, 0]))
    n = torch.stack([-u[..., 1], u[..., 0]], -1)
    rows = torch.stack([u, n], -2)  # (M, S, 2, 2)
    off = -(rows @ (0.5 * (pr.a + pr.b))[..., None])  # (M, S, 2, 1)
    return torch.cat([off, rows], -1), torch.where(ok, 0.5 * ln, torch.zeros_like(ln))


def _capsule_sdf(sw: Tensor, half: Tensor, radius: Tensor) -> Tensor:
    """Signed distance from frame coordinates sw (2, ..., P); half-length, radius (...) ->
    (..., P): ``|(max(|s| - half, 0), w)| - radius``."""
    s, w = sw[0], sw[1]
    if torch.is_grad_enabled() and sw.requires_grad:  # sqrt(· + ε): finite on the axis itself
        e = (s.abs() - half[..., None]).clamp_min(0)
        return torch.sqrt(e * e + w * w + _EPS2) - radius[..., None]
    e = s.abs().sub_(half[..., None]).clamp_min_(0)  # in place: no autograd to feed
    return e.mul_(e).addcmul_(w, w).sqrt_().sub_(radius[..., None])  # hypot is slow on CPU


def _palm_frames(centre: Tensor, gen: Tensor) -> tuple[Tensor, Tensor]:
    """Slab frames (M, G, 3) (rows: n_i · (p - c), n_i unit ⟂ g_i) and half-widths (M, G) of
    the palm zonotopes of G generators (3 for the box, :mod:`torchhand.model.palm`).

    Small generators borrow a normal (:func:`~torchhand.model.palm.slab_normals`).
    """
    n = slab_normals(gen)
    half = 0.5 * (n @ gen.mT).abs().sum(-1)  # (M, G): ½ Σ_j |n_i · g_j|
    return torch.cat([-(n @ centre[..., None]), n], -1), half


def _palm_sdf(v: Tensor, half: Tensor) -> Tensor:
    """max over slabs of ``|n_i · (p - c)| - half_i``: v (G, ..., P), half (..., G) -> (..., P)."""
    h = half.movedim(-1, 0)[..., None]  # (G, ..., 1)
    if torch.is_grad_enabled() and v.requires_grad:
        return (v.abs() - h).amax(0)
    return v.abs_().sub_(h).amax(0)


def _apply(F: Tensor, pts: Tensor) -> Tensor:
    """Frames (..., k, 3) at homogeneous points (3, P) -> (k, ..., P), row-major per frame row,
    as one flat GEMM (a batched matmul of 3-wide matrices costs more in calls than in flops)."""
    Fk = F.movedim(-2, 0)  # (k, ..., 3)
    return (Fk.reshape(-1, 3) @ pts).view(*Fk.shape[:-1], pts.shape[-1])


def _at_corner(F: Tensor, tx: Tensor, ty: Tensor) -> Tensor:
    """Frames (Q, k, 3) re-expressed for pixel offsets from tile corners (tx, ty) (Q,)."""
    c0 = F[..., 0] + F[..., 1] * tx[:, None] + F[..., 2] * ty[:, None]
    return torch.cat([c0[..., None], F[..., 1:]], -1)


def soft_mask(sdf: Tensor, sharpness: float) -> Tensor:
    """``sigmoid(-sharpness sdf)`` stretched to be exactly 0 from ``sdf = CUT / sharpness`` on
    and exactly 1 from ``-CUT / sharpness`` down (continuous; the hard mask as sharpness → ∞)."""
    eps = 1.0 / (1.0 + math.exp(CUT))
    m = torch.sigmoid(sdf * -sharpness)
    if torch.is_grad_enabled() and sdf.requires_grad:
        return ((m - eps) * (1.0 / (1.0 - 2 * eps))).clamp(0, 1)
    return m.sub_(eps).mul_(1.0 / (1.0 - 2 * eps)).clamp_(0, 1)


def tiled_sdf(pr: Primitives, grid: Grid, cutoff: float) -> tuple[Tensor, Tensor, Tensor]:
    """Signed distance of the union, clamped at ``cutoff``, on the tiles where it is below it.

    Args:
        pr: M hands in grid pixels.
        grid: the raster.
        cutoff: grid px; every pixel of a tile left out has sdf >= cutoff.

    Returns:
        ``(hand (K,), tile (K,), sdf (K, TILE²))`` long, long, float: the K (hand, tile) pairs
        that some part reaches (in no particular order), and the clamped signed distance on
        their pixels.

    Without autograd this is :func:`~torchhand.render.fast.fast_tiled_sdf`.
    """
    from .fast import fast_tiled_sdf, needs_grad  # fast builds on this module

    if not needs_grad(pr):
        return fast_tiled_sdf(pr, grid, cutoff)
    return general_tiled_sdf(pr, grid, cutoff)


def general_tiled_sdf(pr: Primitives, grid: Grid, cutoff: float) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`tiled_sdf` through autograd: a flat (hand, tile, part) list, merged by
    ``index_reduce``."""
    M, n_t = pr.M, grid.n_tiles
    Fc, length = _capsule_frames(pr)
    Fp, half = _palm_frames(pr.centre, pr.gen)
    reach = cutoff + grid.half_diagonal
    with torch.no_grad():  # which parts reach which tiles: a discrete, conservative choice
        cap_on = _capsule_sdf(_apply(Fc, grid.centres), length, pr.radius) < reach  # (M, S, n_t)
        palm_on = _palm_sdf(_apply(Fp, grid.centres), half) < reach  # (M, n_t)
        pair_on = cap_on.any(1) | palm_on
        hand, tile = pair_on.nonzero(as_tuple=True)
        pair_id = torch.full((M, n_t), -1, dtype=torch.long, device=pr.a.device)
        pair_id[hand, tile] = torch.arange(hand.numel(), device=pr.a.device)
        cm, cs, ct = cap_on.nonzero(as_tuple=True)
        pm, pt = palm_on.nonzero(as_tuple=True)
    sdf = pr.a.new_full((hand.numel(), TILE * TILE), cutoff)
    corner = torch.stack([grid.tx, grid.ty], -1)  # (n_t, 2)
    if cm.numel():  # one gather of packed parameters per kind of part
        P = torch.cat([Fc.flatten(-2), length[..., None], pr.radius[..., None]], -1)[cm, cs]
        c = corner[ct]
        sw = _apply(_at_corner(P[:, :6].view(-1, 2, 3), c[:, 0], c[:, 1]), grid.basis)
        v = _capsule_sdf(sw, P[:, 6], P[:, 7])  # (Qc, TILE²)
        sdf = _merge_min(sdf, pair_id[cm, ct], v)
    if pm.numel():
        G = Fp.shape[1]
        P = torch.cat([Fp.flatten(-2), half], -1)[pm]
        c = corner[pt]
        v = _palm_sdf(_apply(_at_corner(P[:, :3 * G].view(-1, G, 3), c[:, 0], c[:, 1]),
                             grid.basis), P[:, 3 * G:])
        sdf = _merge_min(sdf, pair_id[pm, pt], v)
    return hand, tile, sdf


def dense_sdf(pr: Primitives, height: int, width: int) -> Tensor:
    """Reference: every part at every pixel, (M, H, W), not clamped. For tests and small M."""
    kw = dict(dtype=pr.a.dtype, device=pr.a.device)
    py, px = torch.meshgrid(torch.arange(height, **kw), torch.arange(width, **kw), indexing="ij")
    pts = torch.stack([torch.ones_like(px), px, py]).reshape(3, -1)  # (3, HW)
    Fc, length = _capsule_frames(pr)
    Fp, half = _palm_frames(pr.centre, pr.gen)
    caps = _capsule_sdf(_apply(Fc, pts), length, pr.radius).amin(1)  # (M, HW)
    palm = _palm_sdf(_apply(Fp, pts), half)  # (M, HW)
    return torch.minimum(caps, palm).reshape(-1, height, width)


def hard_silhouettes(pr: Primitives, height: int, width: int) -> Tensor:
    """The primitives' hard masks (M, H, W) bool: pixel centres where the union's signed
    distance is negative (the soft mask's limit). ``pr`` in grid pixels."""
    grid = grid_for(height, width, pr.a.dtype, pr.a.device)
    with torch.no_grad():
        hand, tile, sdf = tiled_sdf(pr, grid, 1.0)
        tiles = pr.a.new_zeros(pr.M * grid.n_tiles, TILE * TILE)
        tiles[hand * grid.n_tiles + tile] = (sdf < 0).to(tiles)
        return grid.from_tiles(tiles.view(pr.M, grid.n_tiles, -1)) > 0.5


def auto_chunk(model: HandModel, grid: Grid) -> int:
    """Hands per chunk: temporaries of ~1 MiB (float32) and cache-resident per-tile work.

    Tuned on two_finger (2 cores): 128 at 64², 64–128 at 128² were fastest; fewer hands pay
    per-call overhead, more spill the cache and page-fault on fresh allocations.
    """
    S = sum(j.link is not None for f in model.spec.fingers for j in f.joints)
    return int(min(256, max(16, 2**17 // (grid.n_tiles * (S + 1)))))


def check_states(model: HandModel, x: Tensor) -> tuple[int, int]:
    """``x`` must be (B, N, n) float states; returns (B, N)."""
    check_shape(x, "B N n", name="x", dims={"n": model.n},
                hint=f"B sequences × N candidate states of the {model.name!r} model "
                     f"(n = {model.n})")
    check_float(x, name="x")
    return x.shape[0], x.shape[1]


def check_positive(name: str, v: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or math.isinf(v):
        raise ValueError(f"{name}: expected a positive finite number, got {v!r}")
    return float(v)


def grid_primitives(model: HandModel, x: Tensor, scale: float, origin: Tensor | None) -> Primitives:
    """(B, N, n) states -> primitives of the B·N hands in grid pixels."""
    B, N = check_states(model, x)
    check_positive("scale", scale)
    if origin is not None:
        check_shape(origin, "B 2", name="origin", dims={"B": B},
                    hint="the image point of each sequence's grid corner")
        origin = origin.to(x.dtype)[:, None].expand(B, N, 2).reshape(B * N, 2)
    return project_primitives(model, x.reshape(B * N, -1)).to_grid(scale, origin)


def soft_silhouettes(model: HandModel, x: Tensor, height: int, width: int, *,
                     sharpness: float = 2.0, scale: float = 1.0, origin: Tensor | None = None,
                     chunk: int | None = None) -> Tensor:
    """Soft silhouettes of B sequences × N candidate states.

    Args:
        model: the hand.
        x: (B, N, n) states.
        height, width: the raster (grid pixels).
        sharpness: 1 / grid px; the mask is ``sigmoid(-sharpness · sdf)`` (see :func:`soft_mask`).
        scale: grid pixels per image pixel (< 1 renders a coarse grid; module convention of
            :mod:`torchhand.render.primitives`).
        origin: (B, 2) image point of each sequence's grid corner (a crop), or None for 0.
        chunk: hands per chunk (None: :func:`auto_chunk`). Results do not depend on it.

    Returns:
        (B, N, height, width) in [0, 1], x's dtype, differentiable w.r.t. ``x``.
    """
    B, N = check_states(model, x)
    k = check_positive("sharpness", sharpness)
    grid = grid_for(height, width, x.dtype, x.device)
    pr = grid_primitives(model, x, scale, origin)
    chunk = auto_chunk(model, grid) if chunk is None else chunk
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk <= 0:
        raise ValueError(f"chunk: expected a positive int or None, got {chunk!r}")
    out = []
    for s in range(0, B * N, chunk):
        part = pr.select(slice(s, s + chunk))
        hand, tile, sdf = tiled_sdf(part, grid, CUT / k)
        tiles = x.new_zeros(part.M * grid.n_tiles, TILE * TILE)
        tiles = tiles.index_put((hand * grid.n_tiles + tile,), soft_mask(sdf, k))
        out.append(grid.from_tiles(tiles.view(part.M, grid.n_tiles, -1)))
    if not out:
        return x.new_zeros(B, N, height, width)
    return torch.cat(out).view(B, N, height, width)
