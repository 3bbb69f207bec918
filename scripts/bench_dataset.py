"""Benchmark: a synthetic keypoint data set fitted end to end (load, fit, write) through
``torchhand fit``, local versus Ray with 2 workers on this machine, and the overhead the store
and command line add over the bare batched filter on the same data and chunks.

    python scripts/bench_dataset.py --json OUT.json [--sequences 1000 --frames 100]

Keys: ``local_seq_per_s``, ``ray_seq_per_s``, ``overhead_vs_bare_filter`` (local time / bare
time - 1; goal <= 0.20), plus ``bare_filter_seq_per_s``, ``ray_start_s``,
``ray_identical_to_local`` and the raw rows (seconds per repeat; medians are reported).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys

import torch

from torchhand.experiments.dataset_bench import DatasetBench, run_dataset_bench


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", type=int, default=1000)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--model", default="five_finger")
    ap.add_argument("--batch", type=int, default=None, help="default: sequences / 4")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    res = run_dataset_bench(DatasetBench(sequences=args.sequences, frames=args.frames,
                                         model=args.model, batch=args.batch, ray=not args.no_ray,
                                         workers=args.workers, repeats=args.repeats),
                            progress=lambda s: print(s, file=sys.stderr, flush=True))
    res["machine"] = {"cpu": platform.processor() or platform.machine(),
                      "torch": torch.__version__, "threads": torch.get_num_threads()}
    text = json.dumps(res, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
