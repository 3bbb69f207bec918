"""Fit pose and individual shape to every sequence of the inputs.

INPUT is a video file, a folder of PNG masks, an `.npz` (`masks (T, H, W)` and/or
`keypoints (T, K, 2)` with `visible (T, K)`) or a data-set folder of such files. Results go
to `OUT/<name>.npz` per sequence, `OUT/summary.json` and `OUT/config.yaml` (the resolved
config). Run again with the same arguments, a fit resumes: finished sequences are skipped.
"""

from __future__ import annotations

import argparse
import sys

from ..io.config import FitConfig, load_config, parse_override
from ._common import say

HELP = "fit sequences (videos, PNG folders, .npz, data sets) into result files"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("inputs", nargs="+", metavar="INPUT", help="video, PNG folder, .npz or "
                    "data-set folder")
    ap.add_argument("--out", required=True, help="result folder")
    ap.add_argument("--model", default=None, help="model name or model-file path (overrides "
                    "the config's; default two_finger)")
    ap.add_argument("--config", default=None, help="fit config YAML (a path, or a shipped one "
                    "such as fit/keypoints); fields it leaves out keep their defaults")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a config field, e.g. --set keypoints.hypotheses=4 "
                    "(repeatable)")
    ap.add_argument("--engine", choices=["local", "ray"], default="local",
                    help="run chunks in this process or as Ray tasks")
    ap.add_argument("--address", default=None, help="Ray cluster to join (default: start a "
                    "local one)")
    ap.add_argument("--workers", type=int, default=None, help="CPUs of a local Ray cluster "
                    "(default: all)")
    ap.add_argument("--batch", type=int, default=None, help="sequences per batched fit "
                    "(overrides the config's)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads per worker "
                    "(overrides the config's)")
    ap.add_argument("--save-cov", action="store_true", help="also store each frame's full "
                    "covariance")
    ap.add_argument("--use", choices=["auto", "keypoints", "masks"], default=None,
                    help="which input to fit where a file has both (default auto: keypoints)")
    ap.add_argument("--online", action="store_true", help="silhouette input: one forward "
                    "pass, as a live track would see the frames, instead of the offline fit "
                    "(a forward and a backward pass; silhouettes.offline) at half the time")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")


def resolve_config(args: argparse.Namespace) -> FitConfig:
    """The config file, then `--set` overrides, then the dedicated options."""
    overrides = dict(parse_override(s) for s in args.set)
    for field, v in (("model", args.model), ("batch", args.batch), ("threads", args.threads),
                     ("use", args.use)):
        if v is not None:
            overrides[field] = v
    if args.save_cov:
        overrides["save_cov"] = True
    if args.online:
        overrides["silhouettes.offline"] = False
    return load_config(args.config, overrides)  # a path, or a shipped name (fit/keypoints)


def run(args: argparse.Namespace) -> int:
    from ..fitting.dataset import fit_dataset

    cfg = resolve_config(args)
    p = say(args)
    p(f"fit: model {cfg.model}, batch {cfg.batch}, engine {args.engine}")
    s = fit_dataset(args.inputs, args.out, cfg, engine=args.engine, address=args.address,
                    workers=args.workers, quiet=args.quiet)
    msg = (f"{s['done']} of {s['total']} sequences done ({s['skipped']} already done, "
           f"{s['fitted_now']} fitted now"
           + (f", {s['frames_per_s']:.0f} frames/s" if s["fitted_now"] else "") + f") in {args.out}")
    print(msg)
    warned = [k for k, v in s["sequences"].items() if v.get("warnings")]
    if warned:  # (each was also printed as it was written, unless --quiet)
        n = len(warned)
        print(f"torchhand fit: {n} sequence{'s' if n > 1 else ''} with warnings, first "
              f"{warned[0]}: "
              f"{s['sequences'][warned[0]]['warnings'][0]} (see {args.out}/summary.json)",
              file=sys.stderr)
    if s["failed"]:
        bad = [k for k, v in s["sequences"].items() if v.get("status") == "failed"]
        first = s["sequences"][bad[0]]["error"]
        print(f"torchhand fit: {s['failed']} sequences failed, first {bad[0]}: {first} (see "
              f"{args.out}/summary.json)", file=sys.stderr)
        return 1
    return 0
