"""Write a synthetic data set with ground truth (keypoints; masks with --masks).

Each sequence is an `OUT/<name>.npz` with `keypoints (T, K, 2)` (noisy), `visible
(T, K)`, optionally `masks (T, H, W)`, and the truth `truth_mean (T, n)`, `truth_names`,
`truth_keypoints`; `OUT/dataset.json` lists the sequences.
"""

from __future__ import annotations

import argparse

from ..synth.dataset import SynthSettings, write_synthetic_dataset
from ._common import say

HELP = "write a synthetic data set with ground truth"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("out", metavar="OUT", help="data-set folder to write")
    ap.add_argument("--model", default="two_finger", help="model name or model-file path")
    ap.add_argument("--sequences", type=int, default=8, help="number of sequences")
    ap.add_argument("--frames", type=int, default=55, help="frames per sequence")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--masks", action="store_true", help="also render silhouette masks")
    ap.add_argument("--size", type=int, nargs=2, metavar=("H", "W"), default=(240, 320),
                    help="mask size in pixels")
    ap.add_argument("--noise", type=float, default=1.0, help="keypoint noise std (px)")
    ap.add_argument("--focal-px", type=float, default=0.0, metavar="F",
                    help="see the hands through a pinhole of focal length F px, principal "
                         "point the image's centre (%(default)s: weak perspective; a webcam's "
                         "is about 0.8 x the image width)")
    ap.add_argument("--quiet", action="store_true", help="no progress output")


def run(args: argparse.Namespace) -> int:
    s = SynthSettings(model=args.model, sequences=args.sequences, frames=args.frames,
                      seed=args.seed, masks=args.masks, size=tuple(args.size),
                      keypoint_noise_px=args.noise, focal_px=args.focal_px)
    p = say(args)
    paths = write_synthetic_dataset(args.out, s, progress=lambda d, n: p(f"synth: {d}/{n}"))
    print(f"wrote {len(paths)} sequences to {args.out}")
    return 0
