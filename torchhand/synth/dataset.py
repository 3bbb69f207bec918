"""A synthetic data set on disk with ground truth (what ``torchhand synth`` writes).

``OUT/<name>.npz`` per sequence: ``keypoints (T, K, 2)`` (noisy), ``visible (T, K)``, with
``masks=True`` also ``masks (T, H, W)`` uint8 (the independent OpenCV renderer, ragged edges);
and the truth ``truth_mean (T, n)``, ``truth_names (n,)``, ``truth_keypoints (T, K, 2)``
(noise-free). ``OUT/dataset.json`` lists the sequences and settings. Each sequence's hand has
its own size (the rough shape times a factor in ``1 ± size_spread``) and its own motion.
With ``focal_px`` both are seen through a pinhole of that focal length, its principal point at
the image's centre (:class:`~torchhand.model.Camera` ``"perspective"``; the masks by
:func:`~torchhand.synth.render_tapered_masks` with neither taper nor rounding, the primary
renderer's hand through the pinhole).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..io.results import atomic_write_text, save_npz
from ..model.camera import camera_for
from ..model.hand import HandModel, load_model
from .rotation import axis_angle_to_quat, quat_mul
from .sequences import Motion, synthesize_motion
from .silhouettes import render_masks
from .tapered import TaperedHand, render_tapered_masks

__all__ = ["SynthSettings", "write_synthetic_dataset", "dataset_motion"]


@dataclass(frozen=True)
class SynthSettings:
    model: str = "two_finger"
    sequences: int = 8
    frames: int = 55
    seed: int = 0
    masks: bool = False
    size: tuple[int, int] = (240, 320)
    keypoint_noise_px: float = 1.0
    size_spread: float = 0.06
    yaw_deg: float = 45.0
    scale: float = 0.8
    focal_px: float = 0.0
    """a pinhole camera's focal length (px), principal point the image's centre; 0: weak
    perspective."""

    def __post_init__(self):
        for k in ("sequences", "frames"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{k}: expected an int >= 1, got {v!r}")
        if len(self.size) != 2 or min(self.size) < 16:
            raise ValueError(f"size: expected H W >= 16, got {self.size!r}")
        if not (self.keypoint_noise_px >= 0 and 0 <= self.size_spread < 0.5):
            raise ValueError(f"keypoint_noise_px >= 0 and 0 <= size_spread < 0.5 expected, got "
                             f"{self.keypoint_noise_px!r}, {self.size_spread!r}")
        f = self.focal_px
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not (
                f == 0 or 20 <= f < math.inf):
            raise ValueError(f"focal_px: expected 0 (weak perspective) or a focal length >= 20 "
                             f"px, got {f!r}")


def dataset_motion(s: SynthSettings) -> Motion:
    """The view of the data set: palm turned ``yaw_deg`` (three-quarter), centred low."""
    yaw = torch.tensor([0.0, math.radians(s.yaw_deg), 0.0], dtype=torch.float64)
    base = quat_mul(torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64),
                    axis_angle_to_quat(yaw))
    H, W = s.size
    return Motion(scale=s.scale, base_quat=tuple(base.tolist()), wrist=(W / 2, 0.9 * H))


def _shapes(model: HandModel, B: int, g: torch.Generator, spread: float) -> torch.Tensor:
    """(B, S + 3) hands of different sizes that satisfy the model's shape constraints."""
    r = model.rough_shape()
    f = 1 + spread * (2 * torch.rand(B, 1, generator=g, dtype=torch.float64) - 1)
    shapes = r * f
    L = model.layout
    A, upper, lower = model.constraints.tensors(shapes)
    x = torch.zeros(B, L.n, dtype=torch.float64)
    x[:, L.shape] = shapes
    Ax = x @ A.mT
    shape_rows = (A[:, L.pose] == 0).all(-1)
    bad = (((Ax > upper + 1e-9) | (Ax < lower - 1e-9)) & shape_rows).any(-1)
    return torch.where(bad[:, None], r.expand(B, -1), shapes)  # the rough shape is feasible


def write_synthetic_dataset(out: str | Path, settings: SynthSettings = SynthSettings(),
                            progress=None) -> list[Path]:
    """Write the data set; returns the sequence files. ``progress(done, total)`` per chunk."""
    s = settings
    model = load_model(s.model)
    H, W = s.size
    seen = model.with_camera(camera_for(s.focal_px, ((W - 1) / 2, (H - 1) / 2)))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    g = torch.Generator().manual_seed(s.seed)
    shapes = _shapes(model, s.sequences, g, s.size_spread)
    motion = dataset_motion(s)
    names = [f"seq_{i:05d}" for i in range(s.sequences)]
    L = model.layout
    paths = []
    chunk = 16 if s.masks else 256  # masks are large: render a few sequences at a time
    for c0 in range(0, s.sequences, chunk):
        c1 = min(c0 + chunk, s.sequences)
        x = synthesize_motion(model, shapes[c0:c1], s.frames, g, motion)  # (b, T, n)
        b = c1 - c0
        kp = seen.keypoints_2d(x.reshape(b * s.frames, -1)).reshape(b, s.frames, -1, 2)
        noisy = kp + s.keypoint_noise_px * torch.randn(kp.shape, generator=g,
                                                       dtype=torch.float64)
        masks = None
        if s.masks and s.focal_px:
            masks = render_tapered_masks(model, x, H, W, seed=s.seed + c0, look=TaperedHand(
                taper=0.0, palm_round=0.0, focal_px=float(s.focal_px)))
        elif s.masks:
            masks = render_masks(model, x, H, W, seed=s.seed + c0)
        for i in range(b):
            arrays = {"keypoints": noisy[i].numpy(),
                      "visible": np.ones(kp.shape[1:3], dtype=bool),
                      "truth_mean": x[i].numpy(), "truth_names": np.array(L.names),
                      "truth_keypoints": kp[i].numpy()}
            if masks is not None:
                arrays["masks"] = masks[i].astype(np.uint8)
            paths.append(save_npz(out / f"{names[c0 + i]}.npz", **arrays))
        if progress:
            progress(c1, s.sequences)
    meta = {"model": model.name, "frames": s.frames, "sequences": names, "seed": s.seed,
            "size": list(s.size) if s.masks else None, "settings": asdict(s)}
    atomic_write_text(out / "dataset.json", json.dumps(meta, indent=1) + "\n")
    return paths
