"""Metrics of a fit against a synthetic data set's ground truth, and an error report.

Prints the data-set metrics (joint RMSE, personalised-shape error and its ±2σ coverage,
keypoint error), writes `DIR/eval.json` (and `--json`) and `DIR/eval_report.png`
(error histograms).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..io.results import atomic_write_text
from ._common import say

HELP = "metrics of a fit against ground truth, with an error-histogram report"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("dir", metavar="DIR", help="result folder of a fit")
    ap.add_argument("--truth", required=True, metavar="DATASET",
                    help="the data set written by torchhand synth")
    ap.add_argument("--json", default=None, help="also write the metrics here")
    ap.add_argument("--skip-frames", type=int, default=19,
                    help="frames left out of the joint RMSE at the start (convergence)")
    ap.add_argument("--no-report", action="store_true", help="skip the PNG report")
    ap.add_argument("--quiet", action="store_true", help="only the metrics line")


def run(args: argparse.Namespace) -> int:
    from ..evaluate import evaluate

    res = evaluate(args.dir, args.truth, args.skip_frames)
    errors = res.pop("_errors")
    text = json.dumps(res, indent=1) + "\n"
    for dest in filter(None, [Path(args.dir) / "eval.json", args.json]):
        atomic_write_text(dest, text)
    if not args.no_report:
        from ..plots import eval_report
        png = eval_report(errors, Path(args.dir) / "eval_report.png",
                          title=f"{res['sequences']} sequences")
        say(args)(f"wrote {png}")
    line = (f"{res['sequences']} sequences: joint RMSE {res['joint_rmse_deg']:.2f} deg, "
            f"|shape error| median {res['shape_abs_err_median_px']:.2f} px, "
            f"shape 2-sigma coverage {res['shape_coverage_2sigma']:.2f}")
    if "keypoint_err_median_px" in res:
        line += f", keypoint error median {res['keypoint_err_median_px']:.2f} px"
    if res["mirror_labelled_fraction"] > 0:  # silhouette fits of a mirror-symmetric hand
        line += (f"; {res['mirror_labelled_fraction']:.2f} of the sequences scored in the "
                 f"other labelling of the fingers (a silhouette cannot tell them apart)")
    print(line)
    return 0
