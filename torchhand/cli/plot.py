"""Plots of a fitted sequence: parameters over time with ±2σ bands (truth dashed when given)
and the fitted model drawn over the input silhouettes as a PNG strip or an MP4.

Without `--out`, writes `DIR/plots/<sequence>.png` and `DIR/plots/<sequence>_params.png`.
The silhouettes come from `--truth` or, failing that, from the sequence's input file.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..io.results import read_summary
from ._common import say

HELP = "parameter-vs-time plots and the model over the silhouettes (PNG strip or MP4)"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("dir", metavar="DIR", help="result folder of a fit")
    ap.add_argument("--sequence", default=None, metavar="NAME",
                    help="which sequence (default: the first; 'all' for every one)")
    ap.add_argument("--out", default=None, metavar="PNG|MP4", help="output path (.png strip "
                    "or .mp4 video); default DIR/plots/<sequence>.png")
    ap.add_argument("--truth", default=None, metavar="DATASET",
                    help="synthetic data set whose truth to draw")
    ap.add_argument("--quiet", action="store_true", help="no output but errors")


def _masks_from_source(source: str):
    from ..io.inputs import InputError, load_sequence
    if not source or not Path(source).exists():
        return None
    try:
        return load_sequence(source).masks
    except InputError:
        return None


def run(args: argparse.Namespace) -> int:
    from ..io.config import load_config
    from ..model.hand import load_model
    from ..plots import plot_sequence

    d = Path(args.dir)
    names = sorted(p.stem for p in d.glob("*.npz") if not p.name.startswith("."))
    if not names:
        raise FileNotFoundError(f"{d}: no result files (*.npz); expected a fit's output folder")
    if args.sequence in (None, "all"):
        todo = names if args.sequence == "all" else names[:1]
    elif args.sequence in names:
        todo = [args.sequence]
    else:
        raise KeyError(f"--sequence: no sequence {args.sequence!r} in {d}; have "
                       f"{', '.join(names[:5])}{', ...' if len(names) > 5 else ''}")
    if args.out and len(todo) > 1:
        raise ValueError("--out: one output path given for several sequences; expected "
                         "--sequence NAME")
    model = load_model(load_config(d / "config.yaml").model) if (d / "config.yaml").exists() \
        else None
    sources = {k: v.get("source", "") for k, v in read_summary(d).get("sequences", {}).items()}
    p = say(args)
    for name in todo:
        out = Path(args.out) if args.out else d / "plots" / f"{name}.png"
        truth = None
        if args.truth:
            truth = Path(args.truth) / f"{name}.npz"
            if not truth.exists():
                raise FileNotFoundError(f"--truth: no {truth.name} in {args.truth}")
        masks = None if truth is not None else _masks_from_source(sources.get(name, ""))
        for path in plot_sequence(d / f"{name}.npz", out, masks=masks, truth=truth,
                                  model=model):
            p(f"wrote {path}")
    return 0
