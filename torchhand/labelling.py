"""One labelling of the fingers over a whole track.

A mirror-symmetric hand seen through a weak-perspective camera shows the same silhouette in two
labellings of its fingers (:mod:`torchhand.model.symmetry`): ``x`` and ``x' = sym(x)``, the
pose reflected in depth, the fingers and their shapes swapped. The filter may follow either,
and its most probable hypothesis may pass from one to the other between frames (a mirror
hypothesis wins by a hair, a track settles in its first frames). Nothing in the images
can say which labelling is right, so that is a choice of how to report, and reporting each frame
in the labelling nearest the frame before keeps a finger the same finger, with the same link
lengths, from the first frame to the last::

    change_t = d(sym(x_t), x_{t-1}) < d(x_t, x_{t-1})        t >= 1
    flip_t   = change_1 xor ... xor change_t                  (flip_0 = False)

(``d``, the distance of the joint angles and the palm's rotation, and of the link lengths where
the pose is its own mirror, is invariant under applying ``sym`` to both, so choosing frame by
frame against the frame reported before is this running xor; it looks at frames <= t only, as
a live track must.) A
frame with ``flip_t`` is reported as ``sym`` of the filter's: mean, candidates, σ and
covariance alike (a signed permutation, so exactly).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from .core.angles import wrap_angle
from .model.layout import ParameterLayout
from .model.symmetry import MirrorSymmetry

if TYPE_CHECKING:
    from .track import SilhouetteTrack

__all__ = ["labelling_changes", "relabel"]


SHAPE_UNIT_PX = 10.0
"""px of a shape entry that count as much as a radian of a joint or of the palm's rotation
(:func:`_distance`): a mirror's pose is many radians away, so the shape decides only where
the pose is (nearly) its own mirror, and there it keeps each finger's link lengths."""


def _distance(a: Tensor, b: Tensor, layout: ParameterLayout) -> Tensor:
    """(..., n) states -> (...) squared distance of their orientations (the rotation angle
    between them, |q|'s scale left out) and joint angles (rad²), and of their shapes in units
    of :data:`SHAPE_UNIT_PX` (two fingers of different lengths swap their lengths in the
    mirror even where the pose is its own mirror: the palm edge-on, the fingers alike)."""
    dj = wrap_angle(a[..., layout.theta] - b[..., layout.theta]).pow(2).sum(-1)
    qa = torch.nn.functional.normalize(a[..., layout.q], dim=-1)
    qb = torch.nn.functional.normalize(b[..., layout.q], dim=-1)
    dq = 2 * torch.acos((qa * qb).sum(-1).abs().clamp(max=1.0))
    ds = ((a[..., layout.shape] - b[..., layout.shape]) / SHAPE_UNIT_PX).pow(2).sum(-1)
    return dj + dq * dq + ds


def labelling_changes(mean: Tensor, sym: MirrorSymmetry, layout: ParameterLayout) -> Tensor:
    """(B, T) bool: the frames to report in the other labelling than the filter's, so that each
    frame is in the labelling nearest the frame reported before it (module docstring), from
    ``mean`` (B, T, n) the filter's estimates. Frame 0 keeps the filter's."""
    prev, cur = mean[:, :-1], mean[:, 1:]
    change = _distance(sym.apply(cur), prev, layout) < _distance(cur, prev, layout)
    flips = torch.cumsum(change.long(), 1) % 2 == 1
    return torch.cat([flips.new_zeros(mean.shape[0], 1), flips], 1)


def relabel(track: "SilhouetteTrack", flips: Tensor, sym: MirrorSymmetry) -> "SilhouetteTrack":
    """``track`` with the frames ``flips`` (B, T) reported in the other labelling: its mean,
    std, filter_std, candidates and cov mapped by ``sym`` there, ``relabelled`` toggled."""
    out = {}
    sel = lambda v: flips.view(*flips.shape, *([1] * (v.dim() - 2)))  # noqa: E731
    perm, sign = sym.signed_permutation(track.mean.shape[-1])  # sym.apply, exactly
    perm = perm.to(track.mean.device)
    for name, signed in (("mean", True), ("candidates", True), ("std", False),
                         ("filter_std", False)):  # σ is permuted, not signed
        v = getattr(track, name)
        if v is not None:
            mapped = v[..., perm] * sign.to(v) if signed else v[..., perm]
            out[name] = torch.where(sel(v), mapped, v)
    if track.cov is not None:
        out["cov"] = torch.where(sel(track.cov), sym.apply_cov(track.cov), track.cov)
    was = track.relabelled if track.relabelled is not None else torch.zeros_like(flips)
    out["relabelled"] = was ^ flips
    return dataclasses.replace(track, **out)
