"""``torchhand demo``: the paper's synthetic experiment on bundled settings."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

from ..experiments import PaperExperiment, run_paper_experiment
from ..experiments.figures import paper_figures

HELP = "the paper's synthetic experiment on bundled settings"

TARGETS = {"r13_abs_err_median_px": ("<=", 1.5), "r13_coverage_2sigma": (">=", 0.9),
           "joint_rmse_deg": ("<=", 5.0)}


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", default="results/demo", help="folder for figures and metrics")
    ap.add_argument("--json", default=None, help="also write the metrics JSON here")
    ap.add_argument("--config", default=None, help="experiment YAML (default: the shipped "
                    "experiments/paper); the options below override its fields")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a field, e.g. --set tracker.iterations=2 (repeatable)")
    ap.add_argument("--seeds", type=int, default=None, help="sequences per user (default 200)")
    ap.add_argument("--frames", type=int, default=None, help="frames per sequence (default 55)")
    ap.add_argument("--seed", type=int, default=None, help="base random seed (default 0)")
    ap.add_argument("--dtype", choices=["float64", "float32"], default=None,
                    help="filter dtype (default float64)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ap.add_argument("--quiet", action="store_true", help="print only the table")


def _table(res: dict) -> str:
    rows = [f"{'user':8} {'filter':14} {'|r13 err| med':>14} {'r13 cov 2σ':>11} "
            f"{'joint RMSE°':>12} {'len err px':>11}"]
    for user, by in res["users"].items():
        for filt, m in by.items():
            rows.append(f"{user:8} {filt:14} {m['r13_abs_err_median_px']:14.3f} "
                        f"{m['r13_coverage_2sigma']:11.3f} {m['joint_rmse_deg']:12.2f} "
                        f"{m['length_err_mean_px']:11.3f}")
    return "\n".join(rows)


def _check(res: dict) -> list[str]:
    fails = []
    for user, by in res["users"].items():
        m = by["truncated"]
        for k, (op, v) in TARGETS.items():
            ok = m[k] <= v if op == "<=" else m[k] >= v
            if not ok:
                fails.append(f"{user}: {k} = {m[k]:.3f}, target {op} {v}")
        if not m["length_err_mean_px"] < by["unconstrained"]["length_err_mean_px"]:
            fails.append(f"{user}: length error not below the unconstrained filter's")
    return fails


def run(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    say = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    from ..io.config import dump_config, load_experiment, parse_override

    overrides = dict(parse_override(x) for x in args.set)
    overrides.update({k: getattr(args, k) for k in ("seeds", "frames", "seed", "dtype")
                      if getattr(args, k) is not None})
    exp = load_experiment(args.config or "experiments/paper", PaperExperiment, overrides)
    say(f"paper experiment: 2 users x {exp.seeds} seeds x {exp.frames} frames, {exp.dtype}")
    t0 = time.perf_counter()
    res = run_paper_experiment(exp, progress=say)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dump_config(exp, out / "config.yaml")  # the resolved settings, next to the results
    if not args.no_figures:
        for p in paper_figures(res, out):
            say(f"wrote {p}")
    public = {k: v for k, v in res.items() if not k.startswith("_")}
    public["targets_missed"] = _check(res)
    public["wall_s"] = time.perf_counter() - t0
    for dest in filter(None, [out / "metrics.json", args.json]):
        dest = Path(dest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_suffix(dest.suffix + ".tmp")
        tmp.write_text(json.dumps(public, indent=2))
        os.replace(tmp, dest)  # atomic: a reader never sees half a file
        say(f"wrote {dest}")
    print(_table(res))
    if public["targets_missed"]:
        print("targets missed: " + "; ".join(public["targets_missed"]))
    else:
        print("all targets met (truncated EKF)")
    return 0
