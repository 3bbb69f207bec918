"""Intel MKL's strict reproducibility mode: a sequence's numbers independent of its batch, for
certain, at a price.

PyTorch's BLAS and LAPACK on x86 are Intel MKL's, and MKL picks its code paths by each
matrix's memory alignment. In a batched matrix-vector product or an upper triangular solve a
matrix's alignment is set by its place in the batch, so the same sequence rounds differently
beside other sequences, and the silhouette tracker's discrete choices (which candidate is
best, which step is kept) can carry the last bits into a different track within a few frames.
torchhand keeps those products off BLAS (:func:`~torchhand.core.linalg.matvec`) where its
tests saw them matter; MKL's *strict conditional numerical reproducibility*
(``MKL_CBWR=AUTO,STRICT``) removes the cause everywhere, but the default tracker ran 2.3×
slower under it (B = 256, 2 threads), so it is opt-in: :func:`enable_strict_mkl` before the
process's first computation, or the environment variable. The mode is the whole process's.
"""

from __future__ import annotations

import ctypes
import functools
import os

import torch

__all__ = ["enable_strict_mkl", "mkl_reproducibility"]

_AUTO, _STRICT = 2, 0x10000  # MKL_CBWR_AUTO, MKL_CBWR_STRICT (mkl_service.h)
_ALL = -1  # MKL_CBWR_ALL: query the whole mode


@functools.lru_cache(maxsize=1)
def _mkl_functions():
    """MKL's (get, set) of the reproducibility mode, or None where torch has no MKL."""
    if not torch.backends.mkl.is_available():
        return None
    try:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), "lib",
                                       "libtorch_cpu.so"))
        get, set_ = lib.mkl_serv_cbwr_get, lib.mkl_serv_cbwr_set
    except (OSError, AttributeError):
        return None
    get.argtypes, get.restype = [ctypes.c_int], ctypes.c_int
    set_.argtypes, set_.restype = [ctypes.c_int], ctypes.c_int
    return get, set_


def mkl_reproducibility() -> str:
    """``"strict"`` (MKL's results do not depend on alignment or threads), ``"default"``, or
    ``"no mkl"`` (torch does not use MKL here, or its mode functions are not where a Linux
    build keeps them, in ``libtorch_cpu.so``)."""
    fns = _mkl_functions()
    if fns is None:
        return "no mkl"
    return "strict" if fns[0](_ALL) & _STRICT else "default"


def enable_strict_mkl() -> bool:
    """Turns MKL's strict mode on (see the module docstring). It must come before the
    process's first MKL computation: returns False where it is too late (or there is no MKL),
    True where the mode is on."""
    fns = _mkl_functions()
    if fns is None:
        return False
    get, set_ = fns
    return bool(get(_ALL) & _STRICT) or set_(_AUTO | _STRICT) == 0
