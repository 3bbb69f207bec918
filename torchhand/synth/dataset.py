"""A synthetic data set on disk with ground truth (what ``torchhand synth`` writes).

``OUT/<name>.npz`` per sequence: ``keypoints (T, K, 2)`` (noisy), ``visible (T, K)``, with
``masks=True`` also ``masks (T, H, W)`` uint8 (the independent OpenCV renderer, ragged edges);
and the truth ``truth_mean (T, n)``, ``truth_names (n,)``, ``truth_keypoints (T, K, 2)``
(noise-free). ``OUT/dataset.json`` lists the sequences and settings. Each sequence's hand has
its own size (the rough shape times a factor in ``1 ± size_spread``) and its own motion.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..io.results import atomic_write_text, save_npz
from ..model.hand import HandModel, load_model
from .rotation import axis_angle_to_quat, quat_mul
from .sequences import Motion, synthesize_motion
from .silhouettes import render_masks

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
        kp = model.keypoints_2d(x.reshape(b * s.frames, -1)).reshape(b, s.frames, -1, 2)
        noisy = kp + s.keypoint_noise_px * torch.randn(kp.shape, generator=g,
                                                       dtype=torch.float64)
        masks = render_masks(model, x, *s.size, seed=s.seed + c0) if s.masks else None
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
