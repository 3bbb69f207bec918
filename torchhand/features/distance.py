"""Signed distance to a silhouette's boundary, sampled at sub-pixel points: the image side of a
contour observation.

``sdt > 0`` outside the silhouette, ``< 0`` inside, in pixels, with its gradient (the outward
normal near the boundary). Sampling is bilinear with pixel centres at integer coordinates.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as Fn
from torch import Tensor

__all__ = ["SignedDistance"]


class SignedDistance:
    """Signed distance maps of B masks and their gradients.

    Args:
        masks: (B, H, W) masks, the observed silhouettes as they are: holes and gaps between
            fingers are boundary too (a hole-filled mask would hide the inner sides of two
            fingers that touch at their tips).
        dtype: float dtype of the maps.
        smooth_sigma: a Gaussian of this std (px) is applied before thresholding at 0.5, so
            ±1 px raggedness does not bend the distance field (0: none).
    """

    def __init__(self, masks: Tensor, dtype=torch.float32, smooth_sigma: float = 1.0):
        m = torch.as_tensor(masks).cpu().numpy() != 0
        if smooth_sigma > 0 and m.ndim == 3:
            m = np.stack([cv2.GaussianBlur(mi.astype(np.float32), (0, 0), smooth_sigma) > 0.5
                          for mi in m]) if len(m) else m
        if m.ndim != 3:
            raise ValueError(f"masks: expected (B, H, W), got shape {m.shape}")
        B, H, W = m.shape
        maps = np.zeros((B, 3, H, W), np.float32)
        self.empty = torch.from_numpy(~m.reshape(B, -1).any(1))
        for i in range(B):  # OpenCV per image
            if not m[i].any() or m[i].all():
                continue
            inside = m[i].astype(np.uint8)
            d_out = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            d_in = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            # the boundary lies half way between an inside and an outside pixel centre
            sdt = np.where(inside > 0, 0.5 - d_in, d_out - 0.5).astype(np.float32)
            maps[i, 0] = sdt
            maps[i, 1] = cv2.Sobel(sdt, cv2.CV_32F, 1, 0, ksize=3) / 8.0
            maps[i, 2] = cv2.Sobel(sdt, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        self.maps = torch.from_numpy(maps).to(dtype)
        self.H, self.W = H, W

    def sample(self, p: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Distance and gradient at points ``p`` (B, K, 2) (x, y image px).

        Returns:
            ``(d (B, K), grad (B, K, 2), inside_image (B, K))``.
        """
        B, K, _ = p.shape
        grid = torch.stack([(2 * p[..., 0] + 1) / self.W - 1, (2 * p[..., 1] + 1) / self.H - 1],
                           -1).to(self.maps.dtype)
        out = Fn.grid_sample(self.maps, grid[:, None], mode="bilinear", padding_mode="border",
                             align_corners=False)[:, :, 0]  # (B, 3, K)
        ok = (p[..., 0] >= 0) & (p[..., 0] <= self.W - 1) & (p[..., 1] >= 0) \
            & (p[..., 1] <= self.H - 1) & ~self.empty.to(p.device)[:, None]
        out = out.to(p.dtype)
        return out[:, 0], out[:, 1:].mT, ok
