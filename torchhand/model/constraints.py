"""Compile a model's constraint knowledge (digest eqs. 12-16) to rows ``lower <= A x <= upper``.

Sources, in this order: joint limits, link-length ranges, palm ranges, then the file's
``constraints:`` rules. Rules are written in degrees and pixels; angle rows are converted to
radians so that ``A`` acts on the state directly. A two-sided rule stays one row (the filter cuts
it once with the doubly truncated moments).

Feasibility is checked by interval propagation (bounds tightened row by row until nothing
changes): sound, so a reported conflict is real, and it names the rule that emptied a range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..core.errors import ConstraintError
from .expr import parse_rule
from .layout import ParameterLayout

__all__ = ["ConstraintSet", "compile_constraints"]


@dataclass(frozen=True)
class ConstraintSet:
    """Rows ``lower_k <= A_k x <= upper_k`` over the state, in state units (rad, px)."""

    A: np.ndarray  # (K, n) float64
    lower: np.ndarray  # (K,)
    upper: np.ndarray  # (K,)
    names: tuple[str, ...]  # the rule each row came from, as written

    @property
    def K(self) -> int:
        return len(self.names)

    def tensors(self, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(A (K, n), upper (K,), lower (K,))`` in ``like``'s dtype and device."""
        kw = dict(dtype=like.dtype, device=like.device)
        return torch.tensor(self.A, **kw), torch.tensor(self.upper, **kw), torch.tensor(self.lower, **kw)

    def select(self, mask: np.ndarray) -> "ConstraintSet":
        idx = np.flatnonzero(mask)
        return ConstraintSet(self.A[idx], self.lower[idx], self.upper[idx],
                             tuple(self.names[i] for i in idx))

    def violation(self, x: np.ndarray) -> np.ndarray:
        """(..., K) amount by which each row is violated at ``x`` (..., n); 0 inside."""
        v = x @ self.A.T
        return np.maximum(v - self.upper, 0) + np.maximum(self.lower - v, 0)


def compile_constraints(layout: ParameterLayout, rules: list[tuple[str, str]]) -> ConstraintSet:
    """Compile ``(label, rule text)`` pairs; raise :class:`ConstraintError` naming the rule."""
    rows, lo, hi, names = [], [], [], []
    for label, text in rules:
        try:
            coefs, a, b = parse_rule(text)
        except ValueError as e:
            raise ConstraintError(f"constraint {label!r}: malformed ({e})") from None
        if not coefs:
            raise ConstraintError(f"constraint {label!r}: names no parameter")
        unknown = [c for c in coefs if c not in layout.names]
        if unknown:
            raise ConstraintError(f"constraint {label!r}: unknown parameter {unknown[0]!r} "
                                  f"(see the model's layout.names)")
        kinds = {layout.is_angle(c) for c in coefs}
        if len(kinds) > 1:
            raise ConstraintError(f"constraint {label!r}: mixes angles (degrees) and lengths "
                                  f"(pixels) in one row")
        if a > b:
            raise ConstraintError(f"constraint {label!r}: empty range [{a}, {b}]")
        row = np.zeros(layout.n)
        for c, v in coefs.items():
            row[layout.index(c)] = v
        scale = math.pi / 180 if kinds.pop() else 1.0
        rows.append(row)
        lo.append(a * scale)
        hi.append(b * scale)
        names.append(label)
    A = np.stack(rows) if rows else np.zeros((0, layout.n))
    cs = ConstraintSet(A, np.array(lo, dtype=float), np.array(hi, dtype=float), tuple(names))
    _check_feasible(cs, layout)
    return cs


def _check_feasible(cs: ConstraintSet, layout: ParameterLayout, sweeps: int = 50) -> None:
    """Interval propagation over the rows; raise naming the rule that empties a range."""
    n = layout.n
    low = np.full(n, -np.inf)
    up = np.full(n, np.inf)
    for _ in range(sweeps):
        changed = False
        for k in range(cs.K):
            a = cs.A[k]
            nz = np.flatnonzero(a)
            for i in nz:
                # a_i x_i = s - sum_{j != i} a_j x_j, with s in [lower_k, upper_k]
                others = [j for j in nz if j != i]
                rest_lo = sum(min(a[j] * low[j], a[j] * up[j]) for j in others)
                rest_hi = sum(max(a[j] * low[j], a[j] * up[j]) for j in others)
                with np.errstate(invalid="ignore"):
                    t_lo, t_hi = cs.lower[k] - rest_hi, cs.upper[k] - rest_lo
                    if a[i] > 0:
                        new_lo, new_hi = t_lo / a[i], t_hi / a[i]
                    else:
                        new_lo, new_hi = t_hi / a[i], t_lo / a[i]
                if np.isnan(new_lo):
                    new_lo = -np.inf
                if np.isnan(new_hi):
                    new_hi = np.inf
                # relative tolerance from the finite bounds only (an infinite one made it inf,
                # so a one-sided row never tightened anything)
                tol = 1e-9 * max([1.0] + [abs(v) for v in (new_lo, new_hi) if np.isfinite(v)])
                if new_lo > low[i] + tol:
                    low[i], changed = new_lo, True
                if new_hi < up[i] - tol:
                    up[i], changed = new_hi, True
                if low[i] > up[i] + 1e-9 * max(1.0, abs(low[i])):
                    raise ConstraintError(
                        f"constraint {cs.names[k]!r}: infeasible together with the others — "
                        f"it leaves {layout.names[i]} no value (needs [{low[i]:.6g}, {up[i]:.6g}] "
                        f"in state units)")
        if not changed:
            return
