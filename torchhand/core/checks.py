"""Argument checks that fail early, in the caller's words.

``check_shape(x, "B n n", name="cov", dims=dims)`` binds letters across calls: a letter seen
before must match, a new one is recorded. A spec token may be an integer (exact size) or a
letter; a leading ``*`` in the spec allows any number of leading dims (not bound).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .errors import DeviceError, DTypeError, ShapeError

__all__ = ["check_shape", "check_float", "check_same_device", "as_batched",
           "check_config_numbers"]


def _fmt(spec_tokens: list[str], dims: dict[str, int]) -> str:
    letters = ", ".join(spec_tokens)
    sizes = [str(dims[t]) if t in dims else (t if t.isdigit() else "?") for t in spec_tokens]
    if all(s.isdigit() for s in sizes) and any(not t.isdigit() for t in spec_tokens):
        return f"({letters}) = ({', '.join(sizes)})"
    return f"({letters})"


def check_shape(
    x: object, spec: str, *, name: str, dims: dict[str, int] | None = None, hint: str = ""
) -> dict[str, int]:
    """Check ``x`` is a tensor shaped like ``spec``; return the (updated) letter bindings."""
    dims = {} if dims is None else dims
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor shaped ({', '.join(spec.split())}), "
                        f"got {type(x).__name__}.")
    tokens = spec.split()
    if len(tokens) != x.dim() or any(
        (t.isdigit() and int(t) != s) or (not t.isdigit() and t in dims and dims[t] != s)
        for t, s in zip(tokens, x.shape)
    ):
        # bind what we can so the message shows expected sizes
        msg = f"{name}: expected {_fmt(tokens, dims)}, got {tuple(x.shape)}."
        if hint:
            msg += f"\n  Hint: {hint}"
        raise ShapeError(msg)
    for t, s in zip(tokens, x.shape):
        if not t.isdigit():
            dims[t] = s
    return dims


def check_float(x: Tensor, *, name: str, dtype: torch.dtype | None = None) -> None:
    """``x`` must be float32 or float64 (and equal to ``dtype`` when given)."""
    if x.dtype not in (torch.float32, torch.float64):
        raise DTypeError(f"{name}: expected float32 or float64, got {x.dtype}.")
    if dtype is not None and x.dtype != dtype:
        raise DTypeError(f"{name}: expected {dtype} to match the mean, got {x.dtype}.")


def check_same_device(ref: Tensor, *others: tuple[str, Tensor | None]) -> None:
    """Every named tensor must live on ``ref``'s device."""
    for nm, t in others:
        if isinstance(t, Tensor) and t.device != ref.device:
            raise DeviceError(f"{nm}: on {t.device}, but the mean is on {ref.device}.")


def as_batched(
    x: Tensor, B: int, spec_one: str, spec_batched: str, *, name: str, dims: dict[str, int]
) -> Tensor:
    """Accept ``x`` shaped ``spec_one`` (shared by all) or ``spec_batched``; return batched.

    The shared form is expanded (a view, no copy).
    """
    if isinstance(x, Tensor) and x.dim() == len(spec_one.split()):
        check_shape(x, spec_one, name=name, dims=dims)
        return x.expand(B, *x.shape)
    try:
        check_shape(x, spec_batched, name=name, dims=dims)
    except ShapeError:
        raise ShapeError(
            f"{name}: expected ({', '.join(spec_one.split())}) or "
            f"({', '.join(spec_batched.split())}) with "
            + ", ".join(f"{k}={v}" for k, v in dims.items())
            + f", got {tuple(x.shape)}."
        ) from None
    return x


def check_config_numbers(config, skip: tuple[str, ...] = ()) -> None:
    """Every field of a settings dataclass (except ``skip``) is a number >= 0; the error names
    the class and the field: ``CoarseConfig.keep: expected a number >= 0, got -1``."""
    from dataclasses import fields

    for f in fields(config):
        if f.name in skip:
            continue
        v = getattr(config, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
            raise ValueError(f"{type(config).__name__}.{f.name}: expected a number >= 0, "
                             f"got {v!r}")
