"""Scores of candidate silhouettes against an observed mask, fused with the tiled rasteriser.

Energy of a hand with soft mask ``m`` and signed distance ``sdf`` against the target ``t``
(all in grid pixels; ``τ`` = ``truncation``)::

    E = (1 - soft IoU) + w · (Σ m · min(D_t, τ)/τ  +  Σ t · clamp(sdf, 0, τ)/τ) / Σ t

``D_t`` is the target's distance transform (distance to the nearest target pixel): the first sum
is model mass outside the target, the second target pixels away from the model. Both are
truncated at τ, so a ragged edge costs at most its own area and a missing finger a bounded
amount. The score is ``-E / temperature`` (higher is better; ``exp(score)`` weights candidates).

Pixels of a tile that no part reaches have ``m = 0`` and ``sdf >= τ``: they add only the target
count of the tile to the second sum, which comes from per-tile counts, so nothing is rasterised
there and the (B, N, H, W) stack is never stored.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from ..core import check_shape
from ..core.distance import exact_distance
from ..model.hand import HandModel
from .analytic import analytic_energy_sums
from .fast import compiled_energy_sums, fast_chunk, fast_energy_sums, needs_grad
from .primitives import Primitives
from .soft import (
    CUT,
    Grid,
    auto_chunk,
    check_positive,
    check_states,
    grid_for,
    grid_primitives,
    soft_mask,
    tiled_sdf,
)

__all__ = [
    "Target",
    "energy_of_primitives",
    "prepare_target",
    "silhouette_energy",
    "silhouette_loss",
    "silhouette_scores",
]


@dataclass(frozen=True)
class Target:
    """Observed masks and their precomputed maps, tiled like the rasteriser's grid.

    Attributes:
        mask: (B, H, W) float {0, 1}.
        t: (B, n_t, TILE²) the mask per tile.
        dt: (B, n_t, TILE²) ``min(D_t, τ) / τ``, 0 on the mask and on padding.
        maps: (B, n_t, 2, TILE²) t and dt packed, for one gather per chunk.
        count: (B, n_t) target pixels per tile; total: (B,) per mask.
        truncation: τ, grid px.
        finger_scale: (B,) the finger capsules' radius for this mask's hand, as a multiple of
            the model's, or (B, S) one per link (a tapered finger:
            :meth:`~torchhand.model.hand.HandModel.finger_taper`), or None for 1 (a hand with
            thinner or thicker fingers than the model file's; :meth:`with_finger_scale`).
    """

    mask: Tensor
    t: Tensor
    dt: Tensor
    maps: Tensor
    count: Tensor
    total: Tensor
    truncation: float
    grid: Grid
    finger_scale: Tensor | None = None

    def with_finger_scale(self, scale: Tensor | None) -> "Target":
        """The same target, its hands' finger radii ``scale`` (B,) or per link (B, S) times
        the model's."""
        if scale is not None:
            check_shape(scale, "B" if scale.dim() == 1 else "B S", name="finger_scale",
                        dims={"B": self.B}, hint="one radius factor per mask, or per mask and "
                        "finger link")
            scale = scale.to(self.t)
        return replace(self, finger_scale=scale)

    @property
    def B(self) -> int:
        return self.mask.shape[0]


def prepare_target(target: Tensor, truncation: float = 3.0, dtype: torch.dtype = torch.float32
                   ) -> Target:
    """Distance maps of B masks (once per frame; reuse the result across calls).

    Args:
        target: (B, H, W) bool, integer or float mask (float: ``> 0.5`` is inside).
        truncation: τ in grid pixels, where the distance terms saturate.
        dtype: float dtype of the maps (that of the states they will score).
    """
    check_shape(target, "B H W", name="target", hint="one observed mask per sequence")
    check_positive("truncation", truncation)
    on = (target > 0.5) if target.is_floating_point() else (target != 0)
    grid = grid_for(on.shape[1], on.shape[2], dtype, target.device)
    # cv2 gives the distance to the nearest zero pixel: zero the target, measure outside it
    outside = (~on).to(torch.uint8).cpu().numpy()
    dist = np.stack([exact_distance(o)
                     for o in outside]) if outside.size else outside.astype(np.float32)
    if not on.any(dim=(1, 2)).all():  # no target pixel: cv2 returns a huge constant
        dist[~on.flatten(1).any(1).cpu().numpy()] = truncation
    dt = torch.from_numpy(np.minimum(dist, truncation) / truncation).to(dtype=dtype,
                                                                       device=target.device)
    mask = on.to(dtype)
    t, dt = grid.to_tiles(mask), grid.to_tiles(dt)
    count = t.sum(-1)
    return Target(mask, t, dt, torch.stack([t, dt], 2), count, count.sum(-1), float(truncation),
                  grid)


def _as_target(target: Tensor | Target, B: int, truncation: float, like: Tensor) -> Target:
    if not isinstance(target, Target):
        target = prepare_target(target, truncation, like.dtype)
    if target.B != B:
        raise ValueError(f"target: expected B = {B} masks (one per sequence of x), "
                         f"got {target.B}")
    if target.t.dtype != like.dtype or target.t.device != like.device:
        raise ValueError(f"target: prepared as {target.t.dtype} on {target.t.device}, but x is "
                         f"{like.dtype} on {like.device}; prepare_target(..., dtype=x.dtype)")
    return target


def silhouette_energy(model: HandModel, x: Tensor, target: Tensor | Target, *,
                      sharpness: float = 2.0, truncation: float = 3.0, dist_weight: float = 1.0,
                      scale: float = 1.0, origin: Tensor | None = None,
                      chunk: int | None = None, compiled: bool = False,
                      analytic: bool = True) -> Tensor:
    """The energy ``E`` (module docstring) of B × N candidates: x (B, N, n) -> (B, N).

    Args:
        target: (B, H, W) masks on the grid, or a :class:`Target` from :func:`prepare_target`
            (its truncation is then used).
        sharpness: 1 / grid px, of the soft mask.
        truncation: τ, grid px (when ``target`` is a tensor).
        dist_weight: w, of the distance terms.
        scale, origin: the grid (as :func:`~torchhand.render.soft.soft_silhouettes`).
        chunk: hands per chunk (None: automatic). Results do not depend on it.
        compiled: score with the fused ``torch.compile`` kernel (compiled on first use,
            seconds; see :func:`~torchhand.render.fast.compiled_kernel`); with autograd its
            backward is compiled too (once more, on the first gradient).
        analytic: with autograd, the hand-written backward (:mod:`torchhand.render.analytic`);
            False: autograd through the general rasteriser, a reference.

    Differentiable w.r.t. ``x``; run under ``torch.no_grad()`` for ranking (then the fast path
    of :mod:`torchhand.render.fast` is taken, same numbers up to round-off).
    """
    B, _ = check_states(model, x)
    target = _as_target(target, B, truncation, x)
    pr = grid_primitives(model, x, scale, origin)
    if chunk is None and needs_grad(pr) and not (compiled or analytic):
        chunk = auto_chunk(model, target.grid)
    return energy_of_primitives(pr, B, target, sharpness=sharpness, dist_weight=dist_weight,
                                chunk=chunk, compiled=compiled, analytic=analytic)


def energy_of_primitives(pr: Primitives, B: int, target: Target, *, sharpness: float = 2.0,
                         dist_weight: float = 1.0, chunk: int | None = None,
                         compiled: bool = False, analytic: bool = True) -> Tensor:
    """:func:`silhouette_energy` of primitives already in grid pixels: B·N hands -> (B, N).

    Without autograd (``torch.no_grad()`` or primitives that need no gradient) this takes the
    fast path of :mod:`torchhand.render.fast` (``compiled``: its fused torch.compile kernel).
    With autograd, ``analytic`` takes the same forward and the hand-written backward of
    :mod:`torchhand.render.analytic`; False records the general rasteriser
    (:func:`~torchhand.render.soft.general_tiled_sdf`) through autograd, a reference ~2× slower.
    ``chunk``: hands per chunk, None for automatic (:func:`~torchhand.render.fast.fast_chunk`,
    128 through autograd).
    """
    k = check_positive("sharpness", sharpness)
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk <= 0):
        raise ValueError(f"chunk: expected a positive int or None, got {chunk!r}")
    if pr.M % B:
        raise ValueError(f"primitives: expected B · N hands for B = {B}, got {pr.M}")
    N = pr.M // B
    grid, tau = target.grid, target.truncation
    seq = torch.arange(B, device=pr.a.device).repeat_interleave(N)  # (B N,) sequence of a hand
    if target.finger_scale is not None:  # each hand's fingers as thick as its mask's hand
        fs = target.finger_scale.to(pr.radius)
        if fs.dim() == 2 and fs.shape[1] != pr.S:
            raise ValueError(f"target.finger_scale: expected one factor per link, (B, {pr.S}), "
                             f"got {tuple(fs.shape)}")
        pr = pr.with_radius_scale(fs[seq])
    cutoff = max(tau, CUT / k)
    sums = []

    def chunked(sums_of, step: int) -> Tensor:  # sums_of(hands, their sequences) -> (M, 5)
        return _energy([sums_of(pr.select(slice(s, s + step)), seq[s:s + step])
                        for s in range(0, B * N, step)], B, N, target, dist_weight, pr)

    if not needs_grad(pr):
        with torch.no_grad():
            return chunked(lambda p, q: fast_energy_sums(p, q, target, k, cutoff,
                                                         compiled=compiled),
                           fast_chunk(grid, compiled) if chunk is None else chunk)
    if compiled:  # the compiled kernel, differentiated by torch.compile
        step = fast_chunk(grid, True) if chunk is None else chunk
        for s in range(0, B * N, step):
            got = compiled_energy_sums(pr.select(slice(s, s + step)), seq[s:s + step], target,
                                       k, cutoff)
            if got is None:  # compiling failed (warned): an eager path below
                sums = []
                break
            sums.append(got)
        else:
            return _energy(sums, B, N, target, dist_weight, pr)
    if analytic:  # the fast path forward, its backward by hand (torchhand.render.analytic)
        return chunked(lambda p, q: analytic_energy_sums(p, q, target, k, cutoff),
                       fast_chunk(grid) if chunk is None else chunk)
    chunk = 128 if chunk is None else chunk
    for s in range(0, B * N, chunk):
        part = pr.select(slice(s, s + chunk))
        hand, tile, sdf = tiled_sdf(part, grid, cutoff)
        b = seq[s:s + part.M][hand]  # (K,)
        t, dt = target.maps[b, tile].unbind(1)  # (K, TILE²) each, one gather
        m = soft_mask(sdf, k)
        if not grid.all_valid:
            m = m * grid.valid[tile]
        per_pair = torch.stack([torch.linalg.vecdot(m, t), m.sum(-1), torch.linalg.vecdot(m, dt),
                                torch.linalg.vecdot(t, sdf.clamp(0, tau)) * (1.0 / tau),
                                target.count[b, tile]], -1)  # (K, 5)
        sums.append(pr.a.new_zeros(part.M, 5).index_add(0, hand, per_pair))
    return _energy(sums, B, N, target, dist_weight, pr)


def _energy(sums: list[Tensor], B: int, N: int, target: Target, dist_weight: float,
            pr: Primitives) -> Tensor:
    if not sums:
        return pr.a.new_zeros(B, N)
    I, Msum, out, miss_in, covered = torch.cat(sums).view(B, N, 5).unbind(-1)
    T = target.total[:, None]  # (B, 1)
    miss = miss_in + (T - covered)  # target pixels in tiles no part reaches: sdf >= τ
    iou = I / (Msum + T - I).clamp_min(1e-6)
    return (1 - iou) + dist_weight * (out + miss) / T.clamp_min(1.0)


def silhouette_scores(model: HandModel, x: Tensor, target: Tensor | Target, *,
                      temperature: float = 1.0, **kw) -> Tensor:
    """Log-likelihood-like scores ``-E / temperature`` for ranking: x (B, N, n) -> (B, N).

    No gradient (``torch.no_grad``); keyword arguments as :func:`silhouette_energy`.
    """
    temperature = check_positive("temperature", temperature)
    with torch.no_grad():
        return silhouette_energy(model, x, target, **kw) * (-1.0 / temperature)


def silhouette_loss(model: HandModel, x: Tensor, target: Tensor | Target, **kw) -> Tensor:
    """Differentiable scalar loss for gradient refinement: the energy summed over all B × N
    candidates (each candidate's gradient is its own energy's). Keywords as
    :func:`silhouette_energy`."""
    return silhouette_energy(model, x, target, **kw).sum()
