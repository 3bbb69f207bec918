"""A forearm is not part of the hand model: cut it off the silhouette at the wrist.

A hand model ends at the wrist, a real silhouette often goes on along the arm and out of the
image, or for a stretch before a sleeve or a crop ends it. Left in, the arm's pixels are
silhouette that no pose of the model explains (every candidate's overlap suffers, and the palm
is pulled toward the arm). Where the features saw a forearm, the pixels beyond the line across
the hand's direction through the wrist are cleared, so the wrist becomes the silhouette's end,
as for a hand without one.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .types import HandFeatures

__all__ = ["cut_forearm"]


def cut_forearm(masks: Tensor, feats: HandFeatures, margin: float = 0.0) -> Tensor:
    """Masks (N, H, W) without their forearms.

    Args:
        masks: (N, H, W) bool or 0/1 silhouettes, the ones ``feats`` were extracted from.
        feats: their features; an image is cut where ``forearm`` and ``wrist_valid``.
        margin: px of arm kept past the wrist line.

    Returns:
        (N, H, W) masks of ``masks``' dtype; images without a forearm are returned as given.
    """
    N, H, W = masks.shape
    if feats.forearm.shape[0] != N:
        raise ValueError(f"feats: expected the features of N = {N} masks, got "
                         f"{feats.forearm.shape[0]}")
    u, w = feats.direction.double(), feats.wrist.double()
    cut = (feats.forearm & feats.wrist_valid & torch.isfinite(u).all(-1)
           & torch.isfinite(w).all(-1)).to(masks.device)
    if not bool(cut.any()):
        return masks
    u, w = torch.nan_to_num(u).to(masks.device), torch.nan_to_num(w).to(masks.device)
    # pixel (i, j) is image point (x, y) = (j, i)
    ys = torch.arange(H, dtype=torch.float64, device=masks.device)
    xs = torch.arange(W, dtype=torch.float64, device=masks.device)
    along = ((xs[None, None, :] - w[:, 0, None, None]) * u[:, 0, None, None]
             + (ys[None, :, None] - w[:, 1, None, None]) * u[:, 1, None, None])  # (N, H, W)
    drop = cut[:, None, None] & (along < -margin)
    return torch.where(drop, torch.zeros((), dtype=masks.dtype, device=masks.device), masks)
