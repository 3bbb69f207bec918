#!/usr/bin/env python
"""Candidate silhouettes rendered *and* scored against one observed mask, per second.

    python scripts/bench_render.py --json OUT.json [--quick] [--threads 2]

What is timed, at 64×64 and 128×128, for N = 4096 candidates of ``two_finger`` (random poses
around one true pose: wrist ±3 px, joint angles ±0.1 rad, a little rotation and scale), scored
against one ragged OpenCV-rendered mask of the true pose. The palm is drawn as the silhouette
tracker draws it: its corners cut by ``--palm-corner`` (default the pipeline's starting
``PipelineConfig.palm_corner``, 0.1; an octagonal prism of five slabs), 0 for the model
file's box (three slabs):

* ``torchhand``: ``energy_of_primitives`` (tiled soft raster fused with the IoU + truncated
  distance-transform score) from the candidates' projected primitives, float32, eager, under
  ``torch.no_grad()``, i.e. the default no-grad fast path of ``torchhand.render.fast``.
* ``torchhand_compiled``: the same with ``compiled=True`` (the fused ``torch.compile`` kernel,
  one call per group of pairs that the same parts reach; opt-in, ``CoarseConfig.compiled`` in
  the tracker); its one-off compile time (first call minus a steady call) is reported
  separately as ``compile_s_{res}`` and is not in the rate: ~25 s with an empty inductor
  cache, a few seconds once the cache on disk holds the kernels. ``--no-compile`` skips it.
* ``torchhand_general``: the general (autograd-capable) path on the same input, for reference.
* ``torchhand_from_states``: ``silhouette_scores`` from the states, i.e. with the forward
  kinematics (pytorch-kinematics) and projection included (default fast path).
* ``torchhand_grad``: value *and* gradient w.r.t. the primitives (energy, then ``backward``),
  by the analytic backward of ``torchhand.render.analytic``, as each gradient step of the
  coarse refinement needs it; ``torchhand_general_grad`` the same through autograd of the
  general path, its peer in the same run (``grad_ratio_analytic_vs_autograd_{64,128}``).
* ``opencv``: the peer, one image at a time: ``cv2.fillConvexPoly`` of the same primitives
  (6 stadium polygons and the palm's ``cv2.convexHull`` of its 8 or 16 corners, 8-bit
  sub-pixel coordinates prepared beforehand, as the torchhand row gets its primitives) and
  IoU against the mask in NumPy.

``render_ratio_vs_opencv_{64,128}`` = torchhand / opencv (both from primitives, default path);
``render_ratio_vs_opencv_compiled_{64,128}`` the same for the compiled kernel. Every figure
is a median of repeats measured in this run (the machine is shared and 2 OpenMP threads
sometimes stall, so medians, not means). Rows are images/s. Each measurement is a function
returning its row; ``rows`` and the top-level keys are merged into an existing ``--json`` file,
so other benchmarks (e.g. tracking fps) can add their rows to the same file.

``track_fps_B1`` and ``track_fps_B256``: end-to-end tracked frames per second from 240×320
masks (features, coarse stage, filter), aggregate over B sequences, as
``scripts/bench_track.py`` measures them (``--no-track`` skips them).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from torchhand.experiments.paper import USERS
from torchhand.model.hand import load_model
from torchhand.render import prepare_target, silhouette_scores
from torchhand.render.fast import fast_chunk
from torchhand.render.primitives import Primitives
from torchhand.render.score import energy_of_primitives
from torchhand.render.soft import auto_chunk, grid_primitives
from torchhand.synth import Motion, synthesize_motion
from torchhand.synth.silhouettes import SHIFT, fixed_point, primitive_polygons, render_masks
from torchhand.track import PipelineConfig

MODEL = "two_finger"
N = 4096
IMAGE = 256  # the full image (px); grids of RES px cover it at scale RES / IMAGE
RESOLUTIONS = (64, 128)
SEED = 20261213


def time_call(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, after one warm-up call."""
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def scene(model, n: int, seed: int):
    """True state (1, n) and n candidate states (1, N, n) around it, float32."""
    g = torch.Generator().manual_seed(seed)
    shape = torch.tensor(USERS["r13_35"], dtype=torch.float64)
    x0 = synthesize_motion(model, shape, 20, g, Motion(wrist=(IMAGE / 2, IMAGE - 20.0)))[:, 10]
    L = model.layout
    x = x0[:, None].repeat(1, n, 1)
    x[..., L.t] += 3.0 * torch.randn(1, n, 2, generator=g, dtype=torch.float64)
    x[..., L.q] += 0.03 * torch.randn(1, n, 4, generator=g, dtype=torch.float64)
    x[..., L.theta] += 0.1 * torch.randn(1, n, len(model.joint_names), generator=g,
                                         dtype=torch.float64)
    return x0.float(), x.float()


def measure_torchhand(model, x, target_mask: np.ndarray, res: int, repeats: int,
                      compiled: bool) -> dict:
    scale = res / IMAGE
    target = prepare_target(torch.from_numpy(target_mask)[None])
    pr = grid_primitives(model, x, scale, None)
    prg = Primitives(*(t.detach().clone().requires_grad_(True)
                       for t in (pr.a, pr.b, pr.radius, pr.centre, pr.gen)), pr.finger)
    out = {"chunk": fast_chunk(target.grid)}
    with torch.no_grad():
        out["torchhand"] = N / time_call(lambda: energy_of_primitives(pr, 1, target), repeats)
        out["torchhand_from_states"] = N / time_call(
            lambda: silhouette_scores(model, x, target, scale=scale), repeats)
    # the general path (autograd recorded, as in refinement) for reference: fewer repeats
    chunk = auto_chunk(model, target.grid)
    out["torchhand_general"] = N / time_call(
        lambda: energy_of_primitives(prg, 1, target, chunk=chunk), max(1, repeats // 2))
    # value and gradient w.r.t. the primitives (what each step of the refinement needs): the
    # analytic backward (default) against autograd through the general path
    def grad_step(analytic: bool) -> None:
        p = Primitives(*(t.detach().clone().requires_grad_(True)
                         for t in (pr.a, pr.b, pr.radius, pr.centre, pr.gen)), pr.finger)
        energy_of_primitives(p, 1, target, analytic=analytic,
                             chunk=None if analytic else chunk).sum().backward()

    out["torchhand_grad"] = N / time_call(lambda: grad_step(True), repeats)
    out["torchhand_general_grad"] = N / time_call(lambda: grad_step(False),
                                                  max(1, repeats // 2))
    with torch.no_grad():
        fk = time_call(lambda: grid_primitives(model, x, scale, None), repeats)
    out["fk_projection_ms"] = 1e3 * fk
    if compiled:
        with torch.no_grad():
            t0 = time.perf_counter()
            energy_of_primitives(pr, 1, target, compiled=True)  # compiles (or loads the cache)
            first = time.perf_counter() - t0
            t = time_call(lambda: energy_of_primitives(pr, 1, target, compiled=True), repeats)
        out["torchhand_compiled"] = N / t
        out["compile_s"] = max(first - t, 0.0)
    return out


def measure_opencv(model, x, target_mask: np.ndarray, res: int, repeats: int) -> dict:
    stad, corners, _ = primitive_polygons(model, x[0], res / IMAGE)
    stad, corners = fixed_point(stad), fixed_point(corners)
    tgt = target_mask.astype(bool)

    def run():
        out = np.empty(N)
        for i in range(N):
            img = np.zeros((res, res), np.uint8)
            for poly in stad[i]:
                cv2.fillConvexPoly(img, poly, 1, cv2.LINE_8, SHIFT)
            cv2.fillConvexPoly(img, cv2.convexHull(corners[i]), 1, cv2.LINE_8, SHIFT)
            m = img.view(bool)
            out[i] = np.count_nonzero(m & tgt) / max(np.count_nonzero(m | tgt), 1)
        return out

    return {"opencv": N / time_call(run, repeats)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, help="write (merge) results into this file")
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--palm-corner", type=float, default=PipelineConfig().palm_corner[0],
                    help="the palm's corners cut by this fraction (default: the silhouette "
                         "pipeline's start, %(default)s; 0: the model file's box)")
    ap.add_argument("--no-compile", action="store_true",
                    help="skip the opt-in torch.compile kernel (compiling takes seconds)")
    ap.add_argument("--no-track", action="store_true",
                    help="skip the end-to-end tracking rows (scripts/bench_track.py)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    repeats = 3 if a.quick else 7
    if not 0 <= a.palm_corner < 0.5:
        ap.error(f"--palm-corner: expected a fraction in [0, 0.5), got {a.palm_corner}")
    file_model = load_model(MODEL)
    # fixed, not a state: the candidates' states stay the file's
    model = file_model.with_palm_corner(a.palm_corner) if a.palm_corner > 0 else file_model
    x0, x = scene(model, N, SEED)
    rows, res_out = {}, {}
    for res in RESOLUTIONS:
        mask = render_masks(model, x0[:, None].double(), res, res, seed=SEED,
                            scale=res / IMAGE)[0, 0]
        r = {**measure_torchhand(model, x, mask, res, repeats, not a.no_compile),
             **measure_opencv(model, x, mask, res, repeats)}
        rows[f"render_score_torchhand_{res}"] = r["torchhand"]
        rows[f"render_score_torchhand_from_states_{res}"] = r["torchhand_from_states"]
        rows[f"render_score_torchhand_general_{res}"] = r["torchhand_general"]
        rows[f"render_score_opencv_{res}"] = r["opencv"]
        rows[f"render_grad_torchhand_{res}"] = r["torchhand_grad"]
        rows[f"render_grad_torchhand_general_{res}"] = r["torchhand_general_grad"]
        res_out[f"grad_ratio_analytic_vs_autograd_{res}"] = (r["torchhand_grad"]
                                                             / r["torchhand_general_grad"])
        res_out[f"render_ratio_vs_opencv_{res}"] = r["torchhand"] / r["opencv"]
        res_out[f"fk_projection_ms_{res}"] = r["fk_projection_ms"]
        line = (f"{res}x{res}: torchhand {r['torchhand']:.0f}/s (from states "
                f"{r['torchhand_from_states']:.0f}/s, FK+projection {r['fk_projection_ms']:.0f} "
                f"ms, general path {r['torchhand_general']:.0f}/s, chunk {r['chunk']}), opencv "
                f"{r['opencv']:.0f}/s, ratio {res_out[f'render_ratio_vs_opencv_{res}']:.2f}; "
                f"value and gradient {r['torchhand_grad']:.0f}/s (autograd through the general "
                f"path {r['torchhand_general_grad']:.0f}/s, ratio "
                f"{res_out[f'grad_ratio_analytic_vs_autograd_{res}']:.2f})")
        if "torchhand_compiled" in r:
            rows[f"render_score_torchhand_compiled_{res}"] = r["torchhand_compiled"]
            res_out[f"render_ratio_vs_opencv_compiled_{res}"] = r["torchhand_compiled"] / r["opencv"]
            res_out[f"compile_s_{res}"] = r["compile_s"]
            line += (f"; compiled {r['torchhand_compiled']:.0f}/s, ratio "
                     f"{res_out[f'render_ratio_vs_opencv_compiled_{res}']:.2f} "
                     f"(compile {r['compile_s']:.1f} s)")
        print(line, flush=True)
    if not a.no_track:  # end-to-end tracked frames per second from masks, coarse stage included
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_track import measure as measure_track

        frames, reps = (3, 1) if a.quick else (5, 3)
        # the file's model: the pipeline adds its own estimated corner cut
        measure_track(file_model, 1, 1, 1, PipelineConfig())  # untimed: the first call's set-up
        for B in (1, 256):
            t = measure_track(file_model, B, frames, reps, PipelineConfig())
            rows[f"track_B{B}"] = t
            res_out[f"track_fps_B{B}"] = t["fps"]
            print(f"tracking from masks, B={B}: {t['fps']:.1f} frames/s aggregate", flush=True)
    result = {**res_out, "rows": rows, "units": "images/s (candidates rendered and scored)",
              "config": {"model": MODEL, "candidates": N, "image_px": IMAGE,
                         "palm_corner": a.palm_corner,
                         "threads": a.threads, "repeats": repeats, "statistic": "median",
                         "torch": torch.__version__, "opencv": cv2.__version__,
                         "python": platform.python_version(), "cpus": os.cpu_count()}}
    if a.json:
        old = json.loads(a.json.read_text()) if a.json.is_file() else {}
        old_rows = old.get("rows", {})
        merged = {**old, **result, "rows": {**old_rows, **rows}}
        a.json.write_text(json.dumps(merged, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
