"""Data-set fitting speed: a synthetic keypoint data set fitted end to end (load, fit, write)
through the command line, against the bare batched fit of the same data in memory, and with
`--ray` also on a local Ray cluster.
"""

from __future__ import annotations

import argparse
import json

from ..io.results import atomic_write_text
from ._common import say

HELP = "data-set fitting speed (end to end vs the bare filter; optionally Ray)"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--sequences", type=int, default=64, help="sequences in the data set")
    ap.add_argument("--frames", type=int, default=100, help="frames per sequence")
    ap.add_argument("--model", default="five_finger", help="model name or path")
    ap.add_argument("--batch", type=int, default=None, help="sequences per batched fit "
                    "(default: sequences / 4, so that Ray has chunks to share)")
    ap.add_argument("--ray", action="store_true", help="also run the Ray engine")
    ap.add_argument("--workers", type=int, default=2, help="Ray workers")
    ap.add_argument("--repeats", type=int, default=1, help="repeats (medians are reported)")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--quiet", action="store_true", help="only the result line")


def run(args: argparse.Namespace) -> int:
    from ..experiments.dataset_bench import DatasetBench, run_dataset_bench

    b = DatasetBench(sequences=args.sequences, frames=args.frames, model=args.model,
                     batch=args.batch, ray=args.ray, workers=args.workers, repeats=args.repeats)
    res = run_dataset_bench(b, progress=say(args))
    if args.json:
        atomic_write_text(args.json, json.dumps(res, indent=1) + "\n")
    line = (f"local {res['local_seq_per_s']:.1f} seq/s, bare filter "
            f"{res['bare_filter_seq_per_s']:.1f} seq/s, overhead "
            f"{100 * res['overhead_vs_bare_filter']:.1f} %")
    if res.get("ray_seq_per_s") is not None:
        line += f", ray {res['ray_seq_per_s']:.1f} seq/s"
    print(line)
    return 0
