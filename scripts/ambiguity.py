#!/usr/bin/env python
"""Mirror-depth ambiguity (digest §5, Fig. 12): single- vs multi-hypothesis tracking.

    python scripts/ambiguity.py --json OUT.json [--png OUT.png] [--seeds 200] [--seed 0]

Prints the fraction of seeds whose last-frame joint RMSE is <= 5° for both trackers and writes
``{"success_multi": ..., "success_single": ..., "seeds": ...}`` plus details to ``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import torch

from torchhand.experiments.ambiguity import (AmbiguityExperiment, ambiguity_figure,
                                             run_ambiguity_experiment)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--png", type=Path, default=Path("results/ambiguity.png"),
                    help="Fig. 12-style plot of one seed (default: %(default)s)")
    ap.add_argument("--seeds", type=int, default=200, help="sequences (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="base seed (default: %(default)s)")
    ap.add_argument("--hypotheses", type=int, default=None, help="capacity H (default: 8)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default: %(default)s; small batched matrices)")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error(f"--seeds: expected >= 1, got {a.seeds}")
    torch.set_num_threads(a.threads)
    exp = AmbiguityExperiment(seeds=a.seeds, seed=a.seed)
    if a.hypotheses is not None:
        exp = replace(exp, tracker=replace(exp.tracker, hypotheses=a.hypotheses))
    res = run_ambiguity_experiment(exp, progress=lambda s: print(s, file=sys.stderr))
    out = {k: v for k, v in res.items() if not k.startswith("_")}
    print(f"success (last-frame joint RMSE <= {exp.success_deg}°) over {a.seeds} seeds: "
          f"multi-hypothesis {out['success_multi']:.3f}, single-hypothesis "
          f"{out['success_single']:.3f}")
    print(f"seeds with a branch: {out['seeds_with_a_branch']}, with a rejection: "
          f"{out['seeds_with_a_rejection']}; runtime {out['runtime_s']['single']:.1f} s single, "
          f"{out['runtime_s']['multi']:.1f} s multi")
    if a.png:
        a.png.parent.mkdir(parents=True, exist_ok=True)
        s = ambiguity_figure(res, a.png)
        out["figure"] = {"path": str(a.png), "seed": s}
        print(f"figure: {a.png} (seed {s})")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
