#!/usr/bin/env python
"""Track hands from silhouettes rendered by an independent (OpenCV) renderer; report metrics.

    python scripts/track_silhouettes.py --json OUT.json [--seeds 100] [--frames 55]
        [--models two_finger five_finger] [--tapered [--taper 0.4] [--forearm 3] [--thickness 1]
         [--focal-px 250 [--known-camera]]] [--ellipsoids [--thickness 1]] [--organic]
        [--image-scale R] [--yaw DEG] [--motion-speed V] [--quarter-turns K] [--plot PNG]
        [--offline] [--set pipeline.FIELD=VALUE ...]

Writes ``{"two_finger": {"r13_35": {...}, "r13_40": {...}}, "five_finger": {...}}`` with
``joint_rmse_deg`` (frames 20..T), ``r13_abs_err_median_px`` and ``r13_coverage_2sigma`` (last
frame), ``joint_coverage_2sigma`` (joint angles within ±2σ, frames 20..T) and
``candidate_recall`` (and ``candidate_recall_either_labelling``) per model and user, and
``palm_orientation_err_median_deg`` (the palm's rotation error, frames 20..T) and
``palm_corner_last_frame_median`` (the palm's corner cut the tracker estimated).
Where the model has an image symmetry (two_finger: its fingers swap under a reflection in depth
and the silhouette stays the same, pixel for pixel), each sequence is scored against the
labelling of its truth it tracked; ``joint_rmse_deg_labelled`` is the RMSE against the labels
as drawn. Targets (two_finger): joint RMSE <= 8°, median |r13 error| <= 3 px, candidate recall
>= 0.95.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from torchhand.experiments.silhouettes import (COVERAGE_K, RECALL_DEG, SilhouetteExperiment,
                                               run_silhouette_experiment)
from torchhand.io.config import with_overrides
from torchhand.plots import plot_calibration
from torchhand.track import PipelineConfig
from torchhand.synth import EllipsoidHand, OrganicHand, TaperedHand

TARGETS = {"joint_rmse_deg": ("<=", 8.0), "r13_abs_err_median_px": ("<=", 3.0),
           "candidate_recall": (">=", 0.95)}


def _stage(name: str, value) -> str:
    """A stage's seconds, or a count (``redetected``, ``recovered``: sequences)."""
    return f"{name} {value:.1f} s" if isinstance(value, float) else f"{name} {value}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the metrics here")
    ap.add_argument("--seeds", type=int, default=100, help="sequences per user (%(default)s)")
    ap.add_argument("--frames", type=int, default=55, help="frames per sequence (%(default)s)")
    ap.add_argument("--models", nargs="+", default=["two_finger", "five_finger"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--flexion-fraction", type=float, default=1 / 3,
                    help="flexion joints sweep this fraction of their range from straight "
                         "(default 1/3: fingers visible; 1: limit to limit, often curled)")
    ap.add_argument("--tapered", action="store_true",
                    help="render a hand the model's primitives do not match: tapered fingers, "
                         "a rounded palm (torchhand.synth.tapered)")
    ap.add_argument("--ellipsoids", action="store_true",
                    help="render another hand the model's primitives do not match: spheroid "
                         "links, a superellipsoid palm, a blurred edge and specks "
                         "(torchhand.synth.ellipsoids)")
    ap.add_argument("--organic", action="store_true",
                    help="render a third hand, drawn as skin would be: swept-sphere fingers "
                         "with knuckles and a narrowing tip, webbing between them, a "
                         "trapezoid palm and a wrist stub (torchhand.synth.organic)")
    ap.add_argument("--taper", type=float, default=0.4,
                    help="with --tapered: finger radius change from base to tip (%(default)s)")
    ap.add_argument("--forearm", type=float, default=0.0,
                    help="with --tapered: a forearm this many palm heights long (%(default)s)")
    ap.add_argument("--image-scale", type=float, default=1.0, metavar="R",
                    help="masks R times the size, the hand with them (%(default)s): hands of "
                         "other sizes in pixels")
    ap.add_argument("--yaw", type=float, default=45.0, metavar="DEG",
                    help="the palm turned this much about the finger direction (%(default)s: a "
                         "three-quarter view; 0 faces the camera, where flexion shows only as "
                         "foreshortening)")
    ap.add_argument("--motion-speed", type=float, default=1.0, metavar="V",
                    help="joints and palm move V times as fast (%(default)s)")
    ap.add_argument("--quarter-turns", type=int, default=0, metavar="K",
                    help="masks turned K quarter turns in the image plane (%(default)s)")
    ap.add_argument("--thickness", type=float, default=1.0,
                    help="with --tapered or --ellipsoids: finger radii as a multiple of the "
                         "model's (%(default)s)")
    ap.add_argument("--focal-px", type=float, default=0.0, metavar="F",
                    help="with --tapered: a pinhole camera of focal length F px (principal "
                         "point at the image's centre) instead of weak perspective "
                         "(%(default)s: none; a webcam's is 210-280 px across 320)")
    ap.add_argument("--known-camera", action="store_true",
                    help="with --focal-px: track with that pinhole camera (a perspective "
                         "Camera) instead of weak perspective")
    ap.add_argument("--plot", type=Path, default=None, metavar="PNG",
                    help="write the joint angles' calibration curve here (fraction within "
                         "±kσ against k, per model and user, beside a normal error's)")
    ap.add_argument("--offline", action="store_true",
                    help="fit offline: a forward and a backward pass, combined "
                         "(PipelineConfig.offline; twice the time)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a field of the experiment, after the options above, e.g. "
                         "--set pipeline.track_palm_turns=16 --set pipeline.coarse.keep=8 "
                         "(repeatable; the fields of configs/experiments/silhouettes.yaml)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    a = ap.parse_args(argv)
    if a.seeds < 1 or a.frames < 2:
        ap.error(f"--seeds and --frames must be >= 1 and >= 2, got {a.seeds}, {a.frames}")
    if a.tapered + a.ellipsoids + a.organic > 1:
        ap.error("--tapered, --ellipsoids and --organic are looks: pick one")
    if not a.tapered and (a.forearm or a.taper != 0.4 or a.focal_px):
        ap.error("--taper, --forearm and --focal-px need --tapered")
    if not (a.tapered or a.ellipsoids) and a.thickness != 1:
        ap.error("--thickness needs --tapered or --ellipsoids")
    try:
        look = (TaperedHand(taper=a.taper, forearm=a.forearm, thickness=a.thickness,
                            focal_px=a.focal_px) if a.tapered
                else EllipsoidHand(thickness=a.thickness) if a.ellipsoids
                else OrganicHand() if a.organic else None)
    except ValueError as err:
        ap.error(str(err))
    torch.set_num_threads(a.threads)
    try:
        exp = SilhouetteExperiment(seeds=a.seeds, frames=a.frames, models=tuple(a.models),
                                   seed=a.seed, flexion_fraction=a.flexion_fraction, look=look,
                                   image_scale=a.image_scale, yaw_deg=a.yaw,
                                   motion_speed=a.motion_speed, quarter_turns=a.quarter_turns,
                                   known_camera=a.known_camera,
                                   pipeline=PipelineConfig(offline=a.offline),
                                   hidden_frames=min(SilhouetteExperiment.hidden_frames,
                                                     a.frames))
        exp = with_overrides(exp, a.set)
    except ValueError as err:  # a ConfigError too
        ap.error(str(err))

    def progress(msg: str):
        t, T = (int(v) for v in msg.split("frame ")[1].split("/"))
        if not a.quiet and (t == 1 or t % 10 == 0 or t == T):
            print(msg, file=sys.stderr, flush=True)

    res = run_silhouette_experiment(exp, progress=progress)
    for model in a.models:
        for user, m in res[model].items():
            marks = []
            for k, (op, v) in TARGETS.items():
                ok = m[k] <= v if op == "<=" else m[k] >= v
                marks.append(f"{k} {m[k]:.3g} ({'ok' if ok else 'MISSED'} {op} {v})")
            print(f"{model:11s} {user:7s} " + ", ".join(marks)
                  + f", joints within ±2σ {m['joint_coverage_2sigma']:.3f} (the filter's own "
                  f"{m['joint_coverage_2sigma_filter']:.3f})"
                  + f", r13 coverage {m['r13_coverage_2sigma']:.2f} (with the filter's own σ "
                  f"{m['r13_coverage_2sigma_filter']:.2f}), joint RMSE as labelled "
                  f"{m['joint_rmse_deg_labelled']:.3g} ({m['mirror_labelled_fraction']:.2f} "
                  "of the sequences tracked in the mirror labelling), candidate recall in "
                  f"either labelling {m['candidate_recall_either_labelling']:.3g} (within "
                  + "/".join(f"{d:g}" for d in RECALL_DEG) + "°: "
                  + "/".join(f"{v:.3f}" for v in m["candidate_recall_by_deg"]) + "), palm "
                  f"orientation error (median) {m['palm_orientation_err_median_deg']:.3g}°"
                  + ("" if "palm_corner_last_frame_median" not in m else
                     f", the palm's corner cut at the last frame (median) "
                     f"{m['palm_corner_last_frame_median']:.3f}"))
        tm = res["timing"][model]
        print(f"{model:11s} {tm['sequences']} sequences x {tm['frames']} frames in "
              f"{tm['seconds']:.1f} s ({tm['sequences'] * tm['frames'] / tm['seconds']:.1f} "
              f"frames/s; stages {', '.join(_stage(k, v) for k, v in tm['stages'].items())})")
    if a.plot:
        curves = {}
        for model in a.models:
            for user, m in res[model].items():
                curves[f"{model} {user}"] = (COVERAGE_K, m["joint_coverage_by_k"])
                curves[f"{model} {user}, filter's own"] = (COVERAGE_K,
                                                           m["joint_coverage_by_k_filter"])
        print(f"wrote {plot_calibration(curves, a.plot, title='joint angles, frames 20-T')}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
