"""Small linear-algebra helpers."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["symmetrize", "matvec", "on_whole_blocks"]


def symmetrize(P: Tensor) -> Tensor:
    """(..., n, n) -> 0.5 (P + Pᵀ): removes the asymmetry round-off adds."""
    return 0.5 * (P + P.mT)


def matvec(A: Tensor, v: Tensor) -> Tensor:
    """``A v``: (..., n, m) and (..., m) -> (..., n), as a product and a sum over m.

    Not through BLAS: MKL's batched matrix-vector kernels pick their code path by each
    matrix's memory alignment, i.e. by its place in the batch, so a sequence's numbers would
    move with the other sequences of its batch; torch's own reduction sums each row in an order
    set by m alone.
    """
    return (A * v.unsqueeze(-2)).sum(-1)


_BLOCK = 64  # elements: whole steps of the widest vectorised loop (2 × 16 float32 on AVX-512)


def on_whole_blocks(fn, *xs: Tensor):
    """``fn(*xs)`` for an elementwise ``fn`` and tensors of one shape, evaluated on flat
    copies padded with zeros to a whole number of 64-element blocks, and cut back.

    A torch elementwise kernel runs its vectorised body over whole steps and a scalar loop
    over the rest, and the two round transcendental functions (exp, erfc, sin, atan2, ...)
    differently. On a tensor whose size depends on the batch (a gathered subset, a few values
    per sequence) an element would land in one or the other by its batch. Padded, every
    element takes the vectorised body (one thread, or two on sizes of whole blocks); inputs
    are made contiguous, since a strided one takes the scalar loop whatever its size.
    """
    shape = xs[0].shape
    n = xs[0].numel()
    pad = -n % _BLOCK
    flat = [x.reshape(-1).contiguous() for x in xs]
    if pad:
        flat = [torch.cat([x, x.new_zeros(pad)]) for x in flat]
    out = fn(*flat)
    if isinstance(out, tuple):
        return tuple(o[:n].view(shape) for o in out)
    return out[:n].view(shape)
