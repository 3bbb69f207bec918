"""The palm's solid: the model file's box, its four corners about the palm normal cut or not.

In palm-box units (x across the width in [-½, ½], y from the wrist (0) to the finger bases
(1), z through the thickness in [-½, ½]; times ``(rw, rh, rd)`` in the palm frame), a
``corner`` k > 0 cuts each of the four corners of the palm's outline by k of the width along x
and k of the height along y: an octagonal prism, a round palm's cheapest polygon (k ≈ 0.2
passes through a superellipse of exponent 3 at 45°). It is a zonotope, the box's own as k = 0:

    ``(1 - 2k) g_w,  (1 - 2k) g_h,  k (g_w + g_h),  k (g_w - g_h),  g_d``

with ``g_w, g_h, g_d`` the box's width, height and thickness edges, so its image is the
zonotope of those five vectors' images (exact for the affine cameras) and every renderer's
slab form (``max_i |n_i · (p - c)| - ½ Σ_j |n_i · g_j|``) holds for it unchanged. Everything
here is affine in k (``a + k b``), so k can be a fixed number of the model file or a state
``rc`` with its derivatives. The box (k fixed at 0) keeps its three generators, 8 corners and
12 edges: nothing about it changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor

__all__ = ["PalmSolid", "slab_normals"]

_F64 = torch.float64
# the octagon in palm-box units, in order around: a + k b
_OCT_A = [[-0.5, 0], [0.5, 0], [0.5, 0], [0.5, 1], [0.5, 1], [-0.5, 1], [-0.5, 1], [-0.5, 0]]
_OCT_B = [[1, 0], [-1, 0], [0, 1], [0, -1], [-1, 0], [1, 0], [0, -1], [0, 1]]
# the five generators as combinations of the box's (width, height, thickness) edges: a + k b
_MIX_A = [[1, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0], [0, 0, 1]]
_MIX_B = [[-2, 0, 0], [0, -2, 0], [1, 1, 0], [1, -1, 0], [0, 0, 0]]


@dataclass(frozen=True)
class PalmSolid:
    """The palm prism of chamfer ``corner`` (a fraction in [0, 0.5)); ``estimated``: the
    chamfer is the state ``rc`` (``corner`` its initial value), so the prism is kept even at
    k = 0.

    Attributes (cached, float64; the ``*_terms`` pairs ``(a, b)`` give ``a + k b``):
        mix: (G, 3) the generators as combinations of the box's width, height and thickness
            edges at ``corner`` (G = 3 for the box, 5 with the corners cut; thickness last).
        vertices: (V, 3) corners in palm-box units (8 or 16).
        edges: (E, 2, 3) edges' ends in palm-box units (12 or 24).
    """

    corner: float = 0.0
    estimated: bool = False

    def __post_init__(self):
        if not 0.0 <= self.corner < 0.5:
            raise ValueError(f"PalmSolid: corner must be in [0, 0.5), got {self.corner!r}")

    @property
    def is_box(self) -> bool:
        return self.corner == 0.0 and not self.estimated

    @cached_property
    def mix_terms(self) -> tuple[Tensor, Tensor]:
        return torch.tensor(_MIX_A, dtype=_F64), torch.tensor(_MIX_B, dtype=_F64)

    @cached_property
    def mix(self) -> Tensor:
        if self.is_box:
            return torch.eye(3, dtype=_F64)
        a, b = self.mix_terms
        return a + self.corner * b

    @cached_property
    def vertex_terms(self) -> tuple[Tensor, Tensor]:
        """(16, 3) each: the prism's corners, the face z = -½ then z = ½, each in order."""
        a, b = torch.tensor(_OCT_A, dtype=_F64), torch.tensor(_OCT_B, dtype=_F64)
        z = torch.full((8, 1), 0.5, dtype=_F64)
        zero = torch.zeros(8, 1, dtype=_F64)
        return (torch.cat([torch.cat([a, -z], 1), torch.cat([a, z], 1)]),
                torch.cat([torch.cat([b, zero], 1), torch.cat([b, zero], 1)]))

    @cached_property
    def edge_terms(self) -> tuple[Tensor, Tensor]:
        """(24, 2, 3) each: the two faces' rings, then the 8 edges through the thickness."""
        i = torch.arange(8)
        j = (i + 1) % 8
        pairs = torch.cat([torch.stack([i, j], 1), torch.stack([i + 8, j + 8], 1),
                           torch.stack([i, i + 8], 1)])
        a, b = self.vertex_terms
        return a[pairs], b[pairs]

    @cached_property
    def vertices(self) -> Tensor:
        if self.is_box:  # x slowest, then y, then z: the order the box always had
            return torch.tensor([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (0.0, 1.0)
                                 for sz in (-0.5, 0.5)], dtype=_F64)
        a, b = self.vertex_terms
        return a + self.corner * b

    @cached_property
    def edges(self) -> Tensor:
        if self.is_box:  # corner pairs that differ in one coordinate, in the box's order
            v = self.vertices
            return torch.stack([torch.stack([v[i], v[j]]) for i in range(8)
                                for j in range(i + 1, 8) if (v[i] != v[j]).sum() == 1])
        a, b = self.edge_terms
        return a + self.corner * b


def slab_normals(gen: Tensor) -> Tensor:
    """Unit normals (..., G, 2) of the slabs of a zonotope's generators (..., G, 2).

    A generator near zero (the thickness edge seen end-on, the palm facing the camera; a
    corner cut of 0) has no normal of its own: it borrows the next generator's, or where that
    is small too the longest's. Any normal makes a supporting slab (``½ Σ_j |n · g_j|`` wide)
    that leaves the polygon as it is; a borrowed one repeats a slab.
    """
    g2 = (gen * gen).sum(-1)  # (..., G)
    small = g2 <= 1e-8 * g2.sum(-1, keepdim=True)
    g = torch.where(small[..., None], gen.roll(-1, dims=-2), gen)
    longest = gen.gather(-2, g2.argmax(-1)[..., None, None].expand(*gen.shape[:-2], 1, 2))
    g = torch.where((small & small.roll(-1, dims=-1))[..., None], longest, g)
    n = torch.stack([-g[..., 1], g[..., 0]], -1)
    return n / torch.sqrt((n * n).sum(-1, keepdim=True))
