#!/usr/bin/env python
"""End-to-end tracked frames per second from masks (features, coarse stage, filter).

    python scripts/bench_track.py --json OUT.json [--quick]

(``scripts/bench_render.py`` runs the same measurement and merges its keys.) Sequences of the
two_finger model in the silhouette experiment's motion and view, rendered by OpenCV
(240×320); the tracker continues from a
belief at the first frame (the first-frame search is a one-off and timed apart), then tracks
``--frames`` frames; reported as aggregate frames per second (B · frames / seconds), median of
repeats, for B = 1 and B = 256. Keys: ``track_fps_B1``, ``track_fps_B256`` (the default
pipeline, the palm's corner cut estimated), ``track_fps_box_palm_B1``,
``track_fps_box_palm_B256`` (the model file's box palm, ``palm_corner`` None: what the cut
costs), ``track_fps_no_taper_B1``, ``track_fps_no_taper_B256`` (``adapt_finger_taper``
off: what reading the fingers' taper costs), ``track_fps_compiled_B1``,
``track_fps_compiled_B256`` (the same with ``CoarseConfig.compiled``, compiled before the
timed calls; its backward too, for the refinement's gradient steps), ``track_fps_no_turns_B1``, ``track_fps_no_turns_B256`` (the
default with ``track_palm_turns = 0``: what the turns cost), ``track_fps_no_refine_B1``,
``track_fps_no_refine_B256`` (no turns and ``track_refine_steps = 0``: what the refinement
costs), ``track_fps_kept8_B1``, ``track_fps_kept8_B256`` (8 candidates kept by the search and
after the refinement, ``coarse.keep`` and ``kept_candidates``, instead of 16 and 32),
``track_fps_steps16_B1``, ``track_fps_steps16_B256`` (16 gradient steps on the tracked
frames instead of 24: what the 8 more cost), ``track_fps_no_halving_B1``,
``track_fps_no_halving_B256`` (every refined candidate takes every step,
``track_refine_halvings = 0``: what the successive halving saves), ``track_fps_offline_B1``,
``track_fps_offline_B256`` (``PipelineConfig.offline``, ``torchhand fit``'s default: a
forward and a backward pass, frames counted once), ``rows``. ``--variants``
measures only some.
``--workers`` runs the feature extraction in worker processes (on 2 cores they compete with
the coarse stage's threads and gained nothing).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time

import torch

from torchhand.model import load_model
from torchhand.experiments.silhouettes import SilhouetteExperiment, experiment_motion
from torchhand.synth import render_masks, synthesize_motion
from torchhand.track import PipelineConfig, SilhouetteTracker
from torchhand.tracker import initial_belief
from torchhand.tracker.hypotheses import HypothesisSet


def measure(model, B: int, frames: int, repeats: int, cfg: PipelineConfig) -> dict:
    tracker = SilhouetteTracker(model, cfg)
    model = tracker.model  # the tracked model (with the palm's corner cut where estimated)
    L = model.layout
    g = torch.Generator().manual_seed(B)
    # the silhouette experiment's motion over its 55 frames, of which the first frames + 1
    # (drawn over frames + 1 alone, a sweep would cross a joint's range in two frames)
    exp = SilhouetteExperiment()
    x = synthesize_motion(model, model.rough_shape().expand(B, -1), max(exp.frames, frames + 1),
                          g, experiment_motion(exp))[:, : frames + 1]
    masks = torch.from_numpy(render_masks(model, x, 240, 320, seed=1))
    mean, cov = initial_belief(model, x[:, 0, L.pose].float(), model.rough_shape().float(),
                               cfg.tracker)
    hs = HypothesisSet.from_belief(mean, cov, cfg.tracker.hypotheses)
    times, stages = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = tracker.track(masks[:, 1:], initial=hs)
        times.append(time.perf_counter() - t0)
        stages.append(tr.seconds)
    med = statistics.median(times)
    i = times.index(med) if med in times else 0
    return {"B": B, "frames": frames, "fps": B * frames / med, "median_s": med,
            "min_s": min(times), "max_s": max(times), "repeats": repeats,
            "stage_seconds": stages[i]}


VARIANTS = ("default", "box_palm", "no_taper", "no_halving", "steps16", "kept8", "no_turns",
            "no_refine", "offline", "compiled")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--quick", action="store_true", help="fewer frames and repeats")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1,
                    help="feature worker processes (FeatureConfig.workers; 0: one per CPU)")
    ap.add_argument("--no-compiled", action="store_true",
                    help="skip the rows with the compiled coarse kernel")
    ap.add_argument("--variants", nargs="+", metavar="NAME",
                    help=f"measure only these ({', '.join(VARIANTS)}; default: all)")
    a = ap.parse_args(argv)
    unknown = sorted(set(a.variants or ()) - set(VARIANTS))
    if unknown:
        ap.error(f"--variants: unknown {', '.join(unknown)}; expected some of "
                 f"{', '.join(VARIANTS)}")
    torch.set_num_threads(a.threads)
    model = load_model("two_finger")
    cfg = PipelineConfig(features=dataclasses.replace(PipelineConfig().features,
                                                      workers=a.workers))
    # the default without the palm turns, and without them and the tracked frames' gradient
    # refinement: what each costs
    no_turns = dataclasses.replace(cfg, track_palm_turns=0)
    # and keeping 8 candidates, in the search and after the refinement: what 16 and 32 cost
    kept8 = dataclasses.replace(cfg, kept_candidates=8,
                                coarse=dataclasses.replace(cfg.coarse, keep=8))
    variants = {"default": cfg,
                "box_palm": dataclasses.replace(cfg, palm_corner=None),
                "no_taper": dataclasses.replace(cfg, adapt_finger_taper=False),
                "no_halving": dataclasses.replace(cfg, track_refine_halvings=0),
                "steps16": dataclasses.replace(cfg, track_refine_steps=16),
                "kept8": kept8, "no_turns": no_turns,
                "no_refine": dataclasses.replace(no_turns, track_refine_steps=0),
                "offline": dataclasses.replace(cfg, offline=True)}
    if not a.no_compiled:
        variants["compiled"] = dataclasses.replace(
            cfg, coarse=dataclasses.replace(cfg.coarse, compiled=True))
    if a.variants:
        variants = {k: v for k, v in variants.items() if k in a.variants}
    frames, repeats = (3, 1) if a.quick else (5, 3)
    rows, out = [], {}
    for name, c in variants.items():
        # untimed first: the process's first calls pay for lazy set-up (B = 1 ran up to 2×
        # slower as the first variant than after it)
        measure(model, 256 if name == "compiled" else 1, 1, 1, c)  # (compiles, once)
        for B in (1, 256):
            r = measure(model, B, frames, repeats, c)
            r["variant"] = name
            rows.append(r)
            key = f"track_fps_B{B}" if name == "default" else f"track_fps_{name}_B{B}"
            out[key] = r["fps"]
            print(f"{name:>8s} B={B:4d}: {r['fps']:8.1f} frames/s aggregate "
                  f"({r['median_s']:.2f} s for {frames} frames; stages "
                  + ", ".join(f"{k} {v:.2f} s" for k, v in r["stage_seconds"].items()
                              if isinstance(v, float)) + ")",
                  flush=True)
    out.update(rows=rows, threads=a.threads, workers=a.workers,
               load_average=os.getloadavg(),
               goal="B = 256 aggregate >= 300 frames/s on 2 CPU cores")
    with open(a.json, "w") as fh:
        json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
