"""Offline fitting: a forward pass, then a backward pass over the same masks, combined.

An online track must find each sequence's first frames from nothing: the first frame by a
global search with the rough shape, the next ones from a belief that has seen a few frames.
That is where its coarse candidates miss the truth most often. Where the whole sequence is
at hand (fitting a data set), a second pass can run backwards in time from the first pass's
last belief: it reaches the first frames from a track that has already settled, with the
shape learnt from every frame. Per frame the pass whose best coarse candidate fits the
silhouette better gives the estimate::

    forward   frames 0 .. T-1 from the first-frame search (or a given belief)
    backward  frames T-2 .. 0 from the forward pass's belief after frame T-1, its joint
              velocities reversed (the constant-velocity model runs backwards alike)
    combine   per frame: the pose (t, q, θ, θ̇) of the pass with the lower best coarse energy;
              the kept candidates: the K of lowest energy among both passes'; the shape at
              every frame: the forward pass's after the last frame

The shape comes from the forward pass alone because the backward pass starts from a belief
that has seen every frame and then sees them again: its shape's variance counts the data
twice. The forward pass's last shape has seen every frame once. Frame T-1 is the forward
pass's (the backward pass starts after it).

Sequences of different lengths ``L`` (B,) padded to T frames run in one batch: each one's
backward pass starts from its belief after its own frame L - 1 over its frames L - 2 .. 0,
then blank padding; a sequence's result over its frames is what it alone gives.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from .model.layout import ParameterLayout
from .tracker import HypothesisSet

if TYPE_CHECKING:
    from .track import SilhouetteTrack

__all__ = ["combine_passes", "reverse_belief", "reverse_track", "reversed_frames",
           "where_sequences"]


def _time_sign(layout: ParameterLayout, like: Tensor) -> Tensor:
    """(n,) +1, and -1 on the joint velocities: a state's sign under time reversal."""
    s = torch.ones(layout.n, dtype=like.dtype, device=like.device)
    s[layout.dtheta] = -1
    return s


def _backward_index(lengths: Tensor, T: int) -> tuple[Tensor, Tensor]:
    """(B, T - 1) for each backward step k of each sequence the forward frame it sees,
    L - 2 - k, clamped to 0, and whether it is one of the sequence's frames (k < L - 1)."""
    k = torch.arange(T - 1, device=lengths.device)
    src = lengths[:, None] - 2 - k
    return src.clamp(min=0), src >= 0


def reversed_frames(masks: Tensor, lengths: Tensor) -> Tensor:
    """(B, T - 1, H, W): each sequence's frames ``L - 2 .. 0`` of ``masks`` (B, T, H, W),
    ``lengths`` L (B,), then blank frames."""
    B, T = masks.shape[:2]
    src, real = _backward_index(lengths.to(masks.device), T)
    out = masks[torch.arange(B, device=masks.device)[:, None], src]
    return torch.where(real[..., None, None], out, torch.zeros((), dtype=masks.dtype,
                                                                device=masks.device))


def where_sequences(sel: Tensor, a: HypothesisSet, b: HypothesisSet) -> HypothesisSet:
    """The hypotheses of ``a`` for the sequences where ``sel`` (B,) is True, else of ``b``
    (fresh tensors: neither is aliased)."""
    def pick(x: Tensor | None, y: Tensor | None) -> Tensor | None:
        if x is None:
            return None
        return torch.where(sel.view(-1, *([1] * (x.dim() - 1))), x, y)

    return a.replace(**{f.name: pick(getattr(a, f.name), getattr(b, f.name))
                        for f in dataclasses.fields(a)})


def reverse_belief(hs: HypothesisSet, layout: ParameterLayout) -> HypothesisSet:
    """The hypotheses ``hs`` (mean (B, H, n), cov (B, H, n, n)) with time running the other
    way: the joint velocities and their covariances' signs flipped, as the rows of
    ``bias_gain`` (B, H, n, k). Weights and slots unchanged."""
    s = _time_sign(layout, hs.mean)
    return hs.replace(mean=hs.mean * s, cov=hs.cov * s[:, None] * s,
                      bias_gain=None if hs.bias_gain is None else hs.bias_gain * s[:, None])


def reverse_track(track: "SilhouetteTrack", layout: ParameterLayout,
                  lengths: Tensor | None = None) -> "SilhouetteTrack":
    """A backward pass's track (T - 1 frames, of :func:`reversed_frames` of masks of
    ``lengths`` (B,); None: all T) in the masks' own frame order: every per-frame field
    (``(B, T - 1, ...)``) at frame t from the pass's step L - 2 - t (for t >= L - 1, a filler:
    step 0), the joint velocities of ``mean``, ``candidates`` and ``cov`` flipped in sign."""
    s = _time_sign(layout, track.mean)
    B, T1 = track.mean.shape[:2]
    dev = track.mean.device
    L = torch.full((B,), T1 + 1, device=dev) if lengths is None else lengths.to(dev)
    src, _ = _backward_index(L, T1 + 1)  # the map t <-> L - 2 - t is its own inverse
    ar = torch.arange(B, device=dev)[:, None]
    out = {f.name: v[ar, src] for f in dataclasses.fields(track)
           if isinstance(v := getattr(track, f.name), Tensor) and v.dim() >= 2}
    out["mean"] = out["mean"] * s
    out["candidates"] = out["candidates"] * s
    if track.cov is not None:
        out["cov"] = out["cov"] * s[:, None] * s
    return dataclasses.replace(track, **out)


def combine_passes(fwd: "SilhouetteTrack", bwd: "SilhouetteTrack", layout: ParameterLayout,
                   lengths: Tensor | None = None) -> "SilhouetteTrack":
    """The offline track from a forward pass over T frames and a backward pass over the
    first T - 1 (both in the masks' frame order, :func:`reverse_track`), of sequences of
    ``lengths`` (B,) frames (None: all T; at frames t >= L - 1 the forward pass's alone, and
    "last frame" below is frame L - 1).

    Returns:
        A track of T frames: each frame's fields from the pass with the lower
        ``coarse_energy`` there (``backward`` (B, T) marks the backward pass's frames), the
        candidates the ``K`` of lowest ``candidate_energy`` among both passes', the shape
        entries of ``mean``, ``std`` and ``filter_std`` at every frame the forward pass's at
        its last frame. ``cov``, when kept, is the chosen pass's pose block and the forward
        pass's last shape block, their cross-covariance left out (zero). The stage times and
        event counts of ``seconds`` are the two passes' summed.
    """
    B, T = fwd.mean.shape[:2]
    if bwd.mean.shape[:2] != (B, T - 1):
        raise ValueError(f"bwd: expected a track of B = {B} sequences and T - 1 = {T - 1} "
                         f"frames, got {tuple(bwd.mean.shape[:2])}")
    dev = fwd.mean.device
    L = torch.full((B,), T, device=dev) if lengths is None else lengths.to(dev)
    last = L - 1
    real = torch.arange(T, device=dev) < last[:, None]  # (B, T) frames the backward pass saw
    back = real & torch.cat([bwd.coarse_energy < fwd.coarse_energy[:, :-1],
                             torch.zeros(B, 1, dtype=torch.bool, device=dev)], 1)
    ar = torch.arange(B, device=dev)

    def pick(f: Tensor, b: Tensor) -> Tensor:  # (B, T, ...) per frame from one pass
        b = torch.cat([b, f[:, -1:]], 1)
        return torch.where(back.view(B, T, *([1] * (f.dim() - 2))), b, f)

    out = {}
    for fl in dataclasses.fields(fwd):
        f, b = getattr(fwd, fl.name), getattr(bwd, fl.name)
        if isinstance(f, Tensor) and f.dim() >= 2 and fl.name not in (
                "candidates", "candidate_energy"):
            out[fl.name] = pick(f, b)
    # the kept candidates: the K best of both passes' (a stable sort: ties keep the forward's)
    K = fwd.candidates.shape[2]
    e = torch.cat([fwd.candidate_energy, torch.cat([bwd.candidate_energy,
                                                    fwd.candidate_energy[:, -1:]], 1)], 2)
    both = torch.cat([fwd.candidates, torch.cat([bwd.candidates, fwd.candidates[:, -1:]], 1)], 2)
    # the backward pass's filler frames (the forward pass's last frame, or one past a
    # sequence's end) are dropped by an infinite energy
    e[..., K:] = e[..., K:].masked_fill(~real[..., None], torch.inf)
    order = torch.sort(e, dim=2, stable=True).indices[:, :, :K]
    out["candidate_energy"] = e.gather(2, order)
    out["candidates"] = both.gather(2, order[..., None].expand(-1, -1, -1, both.shape[-1]))
    sh = layout.shape
    for name in ("mean", "std", "filter_std"):
        v = out.get(name)
        if v is not None:
            v = v.clone()
            v[..., sh] = getattr(fwd, name)[ar, last][:, None, sh]
            out[name] = v
    if fwd.cov is not None:
        c = out["cov"].clone()
        c[..., sh, :] = 0
        c[..., :, sh] = 0
        c[..., sh, sh] = fwd.cov[ar, last][:, None, sh, sh]
        out["cov"] = c
    secs = {k: fwd.seconds.get(k, 0) + bwd.seconds.get(k, 0)
            for k in dict.fromkeys([*fwd.seconds, *bwd.seconds])}
    return dataclasses.replace(fwd, **out, seconds=secs, backward=back)
