"""The feature extractor's settings and its batched result."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

__all__ = ["FeatureConfig", "HandFeatures"]


@dataclass(frozen=True)
class FeatureConfig:
    """Settings of :func:`torchhand.features.extract_features`. Lengths in pixels.

    Attributes:
        max_protrusions: P, the slots per image (the most confident fingers are kept).
        centreline_points: L, samples of each finger's centreline (evenly spaced, base → tip).
        smooth_sigma: std of the Gaussian that smooths the mask's edges before thresholding
            at 0.5 (removes ±1 px raggedness; shrinks a convex tip of radius R by ~σ²/2R);
            the outline is located to sub-pixel precision on that smoothed mask.
        min_area: a silhouette smaller than this (after cleanup) is "nothing seen".
        palm_open_ratio: the palm is the mask opened by a disk of this times the palm's
            inscribed radius; anything thinner than twice that disk's radius is a protrusion.
        min_confidence: protrusions below this confidence are dropped.
        peak_prominence: a second tip in one protrusion must rise this times the palm radius
            above the valley between them (splits fingers that touch near their bases).
        dtype: floating dtype of the result.
        workers: processes of :class:`~torchhand.features.FeatureWorkers`, which the tracker
            uses (1: none, all in the calling process; 0: one per CPU, at most 8). More than
            one needs the calling script's ``if __name__ == "__main__":`` guard (spawned
            workers import it). Results do not depend on it.
    """

    max_protrusions: int = 8
    centreline_points: int = 24
    smooth_sigma: float = 1.0
    min_area: int = 200
    palm_open_ratio: float = 0.6
    min_confidence: float = 0.3
    peak_prominence: float = 0.15
    dtype: torch.dtype = torch.float32
    workers: int = 1

    def __post_init__(self):
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise ValueError(f"FeatureConfig.workers: expected an int >= 0, got {self.workers!r}.")
        if self.max_protrusions < 1 or self.centreline_points < 2:
            raise ValueError(f"FeatureConfig: need max_protrusions >= 1 and centreline_points "
                             f">= 2, got {self.max_protrusions} and {self.centreline_points}.")
        if not self.smooth_sigma >= 0.5:
            raise ValueError(f"FeatureConfig.smooth_sigma: expected >= 0.5 (the outline is "
                             f"located on the smoothed mask), got {self.smooth_sigma}.")
        if not 0.1 <= self.palm_open_ratio <= 0.95:
            raise ValueError(f"FeatureConfig.palm_open_ratio: expected within [0.1, 0.95], "
                             f"got {self.palm_open_ratio}.")
        if self.dtype not in (torch.float32, torch.float64):
            raise TypeError(f"FeatureConfig.dtype: expected float32 or float64, got {self.dtype}.")


@dataclass
class HandFeatures:
    """Features of N silhouettes, padded to P protrusion slots and L centreline samples.

    Pixel coordinates (x right, y down), pixel centres at integers. A line is (α, ρ) as in
    ``HandObservation``: α = atan2 of its direction, ρ its signed distance from the origin.
    Anything not seen has ``*_valid`` False, confidence 0 and NaN values.

    Protrusion slots hold finger-like protrusions only, sorted by angle about the palm centre,
    sweeping from the hand's left side (``palm_lines[:, 0]``) over the fingers to its right.
    "Left" is the side toward ``(u_y, -u_x)`` for the wrist → fingers direction u: the image's
    left when the fingers point up. A forearm is never a slot; it sets ``forearm``.

    Attributes:
        valid: (N, P) bool, the slot holds a finger-like protrusion.
        confidence: (N, P) in [0, 1] (elongation × width × length plausibility).
        tip: (N, P, 2) the extreme outline point of the protrusion along its distal direction.
        base: (N, P, 2) where the protrusion's centreline enters the palm.
        length: (N, P) centreline length base → tip, px.
        width: (N, P) mean width across the protrusion's straight part, px.
        taper: (N, P) how much the straight part narrows toward the tip: its widths' slope
            along the centreline times ``-length / width`` (0: parallel sides; NaN: too
            short to tell).
        axis: (N, P, 2) (α, ρ) of the TLS line through the centreline, directed base → tip.
        axis_rms: (N, P) RMS distance of the centreline from that line (large = bent).
        centreline: (N, P, L, 2) midpoints of cross-sections, evenly spaced base → tip
            (first = base, last = tip).
        centreline_valid: (N, P, L) bool.
        palm_valid: (N,) bool; palm_center (N, 2), palm_radius (N,) the largest inscribed
            circle; palm_confidence (N,).
        direction: (N, 2) unit wrist → fingers direction u.
        palm_lines: (N, 2, 2) (α, ρ) of the palm's left and right sides, directed
            wrist → fingers; palm_lines_valid (N, 2); palm_lines_confidence (N, 2).
        wrist: (N, 2) point; wrist_valid (N,); wrist_confidence (N,).
        forearm: (N,) bool, the silhouette leaves the image border on the wrist side, or
            goes on past a neck narrower than the palm before it ends (an arm, or one cut
            short by a sleeve or a crop), so the wrist is where the arm joins the palm (the
            neck's first chord, or the narrowest cross-section), not the silhouette's end
            (:func:`~torchhand.features.palm.find_wrist`).
        masks: (N, H, W) bool, the cleaned silhouettes.
        contours: per image, the cleaned outer contour as a (K, 2) float array (x, y), in
            OpenCV's order; (0, 2) for a blank mask. Not batched.
    """

    valid: Tensor
    confidence: Tensor
    tip: Tensor
    base: Tensor
    length: Tensor
    width: Tensor
    taper: Tensor
    axis: Tensor
    axis_rms: Tensor
    centreline: Tensor
    centreline_valid: Tensor
    palm_valid: Tensor
    palm_center: Tensor
    palm_radius: Tensor
    palm_confidence: Tensor
    direction: Tensor
    palm_lines: Tensor
    palm_lines_valid: Tensor
    palm_lines_confidence: Tensor
    wrist: Tensor
    wrist_valid: Tensor
    wrist_confidence: Tensor
    forearm: Tensor
    masks: Tensor
    contours: list[np.ndarray]

    @property
    def n_fingers(self) -> Tensor:
        """(N,) number of valid protrusions per image."""
        return self.valid.sum(-1)

    def tensors(self) -> dict[str, Tensor]:
        """Every tensor field by name (not ``contours``)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if isinstance(getattr(self, f.name), Tensor)}

    def to(self, device: torch.device | str) -> HandFeatures:
        """A copy with every tensor on ``device`` (contours stay NumPy)."""
        return HandFeatures(**{k: v.to(device) for k, v in self.tensors().items()},
                            contours=self.contours)

    def __getitem__(self, i) -> HandFeatures:
        """Images ``i``: a slice, a 1-D index tensor, or one index kept as a batch of one."""
        if isinstance(i, Tensor):
            if i.dim() != 1 or i.dtype not in (torch.int64, torch.int32, torch.bool):
                raise IndexError(f"expected a 1-D integer or bool index tensor, got {i.dtype} "
                                 f"shaped {tuple(i.shape)}.")
            idx = i.nonzero().flatten() if i.dtype == torch.bool else i.long()
            return HandFeatures(**{k: v[idx] for k, v in self.tensors().items()},
                                contours=[self.contours[int(j)] for j in idx])
        sl = slice(i, i + 1) if isinstance(i, int) else i
        if isinstance(i, int) and not -len(self.contours) <= i < len(self.contours):
            raise IndexError(f"image index {i} out of range for {len(self.contours)} images.")
        if isinstance(i, int) and i < 0:
            sl = slice(len(self.contours) + i, len(self.contours) + i + 1)
        return HandFeatures(**{k: v[sl] for k, v in self.tensors().items()},
                            contours=self.contours[sl])

    def __len__(self) -> int:
        return len(self.contours)
