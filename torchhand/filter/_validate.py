"""Argument validation shared by the public filter functions (the ``_impl`` twins trust inputs)."""

from __future__ import annotations

import os

import torch
from torch import Tensor

from ..core import as_batched, check_float, check_same_device, check_shape
from ..core.errors import ShapeError

__all__ = ["check_belief", "check_psd", "full_checks"]


def full_checks() -> bool:
    """Value checks (PSD, finiteness) run unless ``TORCHHAND_CHECKS=off``; they sync a GPU."""
    return os.environ.get("TORCHHAND_CHECKS", "on").lower() not in ("off", "0", "false")


def check_psd(P: Tensor, *, name: str) -> None:
    """(B, n, n) must be symmetric positive semi-definite (up to round-off)."""
    if not full_checks():
        return
    scale = P.diagonal(dim1=-2, dim2=-1).abs().amax(-1).clamp(min=1.0)  # (B,)
    eps = 1e3 * torch.finfo(P.dtype).eps
    asym = (P - P.mT).abs().amax((-2, -1)) > eps * scale
    bad = asym | ~torch.isfinite(P).all(-1).all(-1)
    n = P.shape[-1]
    jitter = (eps * scale)[:, None, None] * torch.eye(n, dtype=P.dtype, device=P.device)
    _, info = torch.linalg.cholesky_ex(0.5 * (P + P.mT) + jitter)
    bad = bad | (info != 0)
    if bad.any():
        idx = bad.nonzero().flatten()[:5].tolist()
        lam = torch.linalg.eigvalsh(0.5 * (P[idx] + P[idx].mT)).amin(-1).tolist()
        raise ValueError(
            f"{name}: not symmetric positive semi-definite for batch element(s) {idx} "
            f"(smallest eigenvalues {[f'{v:.3g}' for v in lam]}, asymmetric: "
            f"{asym[idx].tolist()}).\n  Hint: pass a covariance, e.g. torch.diag_embed(std**2)."
        )


def check_belief(mean: object, cov: object) -> dict[str, int]:
    """mean (B, n), cov (B, n, n), same float dtype and device; returns dims."""
    dims = check_shape(mean, "B n", name="mean", hint="batch first: use mean[None] for one.")
    check_shape(cov, "B n n", name="cov", dims=dims,
                hint="pass full covariances; use torch.diag_embed(variances).")
    check_float(mean, name="mean")
    check_float(cov, name="cov", dtype=mean.dtype)
    check_same_device(mean, ("cov", cov))
    check_psd(cov, name="cov")
    return dims


def batched_matrix(x: object, spec_one: str, spec_b: str, *, name: str, dims: dict[str, int],
                   like: Tensor) -> Tensor:
    """A matrix shared by the batch or one per element, checked and expanded to batched."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}.")
    check_float(x, name=name, dtype=like.dtype)
    check_same_device(like, (name, x))
    return as_batched(x, dims["B"], spec_one, spec_b, name=name, dims=dims)


def check_vector_out(y: Tensor, spec: str, *, name: str, dims: dict[str, int]) -> None:
    """Check the output of a user callable and say which callable produced it."""
    try:
        check_shape(y, spec, name=name, dims=dims)
    except ShapeError as e:
        raise ShapeError(str(e) + "\n  Hint: callables take (B, n) and return batched output.") \
            from None
