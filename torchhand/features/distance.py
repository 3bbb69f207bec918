"""Signed distance to a silhouette's boundary, sampled at sub-pixel points: the image side of a
contour observation.

``sdt > 0`` outside the silhouette, ``< 0`` inside, in pixels, with its gradient (the outward
normal near the boundary). Sampling is bilinear with pixel centres at integer coordinates.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from ..core.distance import exact_distance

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
        margin: None keeps maps of the whole image. A number keeps only a window around each
            silhouette, its bounding box grown by ``margin`` px (one window size for the
            batch, placed per image): within ``margin - 2`` px of the silhouette the values
            are those of the whole image, farther out they are at least ``margin - 3``. A
            hand covers a small part of its frame, so this is several times faster and
            smaller, for a caller that ignores samples far from the boundary.
        workspace: a float32 buffer from an earlier one (its ``workspace``) that the maps may
            reuse: ``maps`` is then a view of it (float32), valid until the buffer is reused.
    """

    def __init__(self, masks: Tensor, dtype=torch.float32, smooth_sigma: float = 1.0,
                 margin: int | None = None, workspace: Tensor | None = None):
        masks = torch.as_tensor(masks).cpu()
        if masks.ndim != 3:
            raise ValueError(f"masks: expected (B, H, W), got shape {tuple(masks.shape)}")
        B, H, W = masks.shape
        self.H, self.W = H, W
        if margin is not None and not (isinstance(margin, int) and margin >= 4):
            raise ValueError(f"margin: expected None or an int >= 4 (px), got {margin!r}")
        # the window: every silhouette's bounding box grown by margin, one size for all
        on_y = masks.any(2).numpy().astype(bool)  # (B, H); any() reads nonzero as on
        on_x = masks.any(1).numpy().astype(bool)  # (B, W)
        empty = ~on_y.any(1)
        if margin is None or empty.all():
            h, w = H, W
            oy = np.zeros(B, int)
            ox = np.zeros(B, int)
        else:
            def extent(on):
                first = np.where(on.any(1), on.argmax(1), 0)
                last = np.where(on.any(1), on.shape[1] - 1 - on[:, ::-1].argmax(1), 0)
                return first, last
            y0, y1 = extent(on_y)
            x0, x1 = extent(on_x)
            h = int(min(H, (y1 - y0).max() + 1 + 2 * margin))
            w = int(min(W, (x1 - x0).max() + 1 + 2 * margin))
            oy = np.clip(y0 - margin, 0, H - h)
            ox = np.clip(x0 - margin, 0, W - w)
        self.offset = torch.from_numpy(np.stack([ox, oy], 1).astype(np.float64))  # (B, 2) x, y
        # fresh memory is slow to touch on some machines (page faults): the maps reuse the
        # caller's workspace where it is large enough, and the masks are read one at a time
        size = B * 3 * h * w
        if workspace is None or workspace.dtype != torch.float32 or workspace.numel() < size:
            workspace = torch.empty(size, dtype=torch.float32)
        self.workspace = workspace  # (≥ B·3·h·w,) float32: pass it to the next one to reuse
        maps_t = workspace[:size].view(B, 3, h, w)
        maps = maps_t.numpy()
        for i in range(B):  # OpenCV per image
            mi = masks[i, oy[i]:oy[i] + h, ox[i]:ox[i] + w].numpy() != 0
            if smooth_sigma > 0:
                mi = cv2.GaussianBlur(mi.astype(np.float32), (0, 0), smooth_sigma) > 0.5
            empty[i] = not mi.any()
            if empty[i] or mi.all():
                maps[i] = 0.0
                continue
            inside = mi.astype(np.uint8)
            d_out = exact_distance(1 - inside)
            d_in = exact_distance(inside)
            # the boundary lies half way between an inside and an outside pixel centre
            sdt = maps[i, 0]
            np.subtract(0.5, d_in, out=sdt, where=inside > 0)
            np.subtract(d_out, 0.5, out=sdt, where=inside == 0)
            cv2.Sobel(sdt, cv2.CV_32F, 1, 0, dst=maps[i, 1], ksize=3, scale=0.125)
            cv2.Sobel(sdt, cv2.CV_32F, 0, 1, dst=maps[i, 2], ksize=3, scale=0.125)
        self.maps = maps_t.to(dtype)
        self.empty = torch.from_numpy(empty)

    def sample(self, p: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Distance and gradient at points ``p`` (B, K, 2) (x, y image px).

        Bilinear in the maps' own pixel coordinates, clamped to the window's border (what
        ``grid_sample`` with ``padding_mode="border"`` gives), with weights in ``p``'s dtype.
        Not through ``grid_sample``: its normalised coordinates round-trip through the window
        size, which is the batch's, so a sequence's samples would move in the last bits with
        the other silhouettes of its batch (and a float32 track with them, chaotically).

        Returns:
            ``(d (B, K), grad (B, K, 2), inside_image (B, K))``.
        """
        B, K, _ = p.shape
        h, w = self.maps.shape[-2:]
        q = p - self.offset.to(p)[:, None]  # window coordinates (integer offsets: exact)
        q = q.nan_to_num(nan=0.0)  # (a NaN point is not inside the image: ok says so)
        ix, iy = q[..., 0].clamp(0, w - 1), q[..., 1].clamp(0, h - 1)
        x0, y0 = ix.floor().clamp(max=max(w - 2, 0)), iy.floor().clamp(max=max(h - 2, 0))
        fx, fy = ix - x0, iy - y0  # (B, K) in [0, 1]
        i0 = (y0.long() * w + x0.long())  # (B, K) top-left neighbour
        dx, dy = int(w > 1), w * int(h > 1)
        flat = self.maps.reshape(B, 3, h * w)
        corner = lambda off: flat.gather(  # noqa: E731
            2, (i0 + off)[:, None].expand(B, 3, K)).to(p.dtype)  # (B, 3, K)
        gx, gy = fx[:, None], fy[:, None]
        top = torch.lerp(corner(0), corner(dx), gx)
        bottom = torch.lerp(corner(dy), corner(dy + dx), gx)
        out = torch.lerp(top, bottom, gy)  # (B, 3, K)
        ok = (p[..., 0] >= 0) & (p[..., 0] <= self.W - 1) & (p[..., 1] >= 0) \
            & (p[..., 1] <= self.H - 1) & ~self.empty.to(p.device)[:, None]
        return out[:, 0], out[:, 1:].mT, ok
