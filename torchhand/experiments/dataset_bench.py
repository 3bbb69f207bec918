"""Data-set fitting speed: the store and command line against the bare batched fit.

A synthetic keypoint data set is written once (not timed). Then, on the same data and chunks:

* ``bare``  the batched fit (:func:`torchhand.fit`) of arrays already in memory, chunk by chunk;
* ``local`` ``torchhand fit DATASET --out DIR``: discover, load, fit, write the result files and
  the summary, through the command line in this process;
* ``ray``   the same with ``--engine ray`` on a local cluster of ``workers`` CPUs (the cluster
  start is timed apart: ``ray_start_s``).

``overhead_vs_bare_filter = local time / bare time - 1``. The Ray results are compared for the first
chunk with a local refit at the same thread count (``ray_identical_to_local``, bit for bit),
and over all files with the local run (``ray_max_abs_diff_vs_local``: a Ray task runs one
torch thread, the local run two, and BLAS rounds batched triangular solves by thread count).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..fitting.api import fit
from ..fitting.dataset import fit_chunk, plan_chunks
from ..io.config import FitConfig
from ..io.inputs import discover
from ..io.results import load_result
from ..synth.dataset import SynthSettings, write_synthetic_dataset

__all__ = ["DatasetBench", "run_dataset_bench"]


@dataclass(frozen=True)
class DatasetBench:
    sequences: int = 1000
    frames: int = 100
    model: str = "five_finger"
    batch: int | None = None
    ray: bool = True
    workers: int = 2
    repeats: int = 1
    seed: int = 0


def _max_diff(a: Path, b: Path) -> float:
    """Largest |difference| of ``mean`` over the result files of two folders."""
    names = sorted(p.name for p in a.glob("*.npz"))
    if names != sorted(p.name for p in b.glob("*.npz")):
        return float("inf")
    return max(float(np.abs(load_result(a / n)["mean"] - load_result(b / n)["mean"]).max())
               for n in names)


def _same_arrays(x: dict, y: dict) -> bool:
    return x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)


def run_dataset_bench(b: DatasetBench = DatasetBench(), progress=None) -> dict:
    from ..cli import main

    say = progress or (lambda s: None)
    batch = b.batch or max(1, -(-b.sequences // 4))
    cfg = FitConfig(model=b.model, batch=batch)
    with tempfile.TemporaryDirectory(prefix="torchhand-bench-") as tmp:
        tmp = Path(tmp)
        ds = tmp / "data"
        say(f"bench: writing {b.sequences} x {b.frames} frames of {b.model} keypoints")
        write_synthetic_dataset(ds, SynthSettings(model=b.model, sequences=b.sequences,
                                                  frames=b.frames, seed=b.seed))
        chunks = plan_chunks(discover([ds]), batch)
        data = []
        for c in chunks:
            seqs = [s.load() for s in c]
            data.append((np.stack([s.keypoints for s in seqs]), np.stack([s.visible for s in seqs])))
        bare, local, ray = [], [], []
        for rep in range(b.repeats):
            say(f"bench: bare batched fit, repeat {rep + 1}")
            t0 = time.perf_counter()
            for kp, vis in data:
                fit(keypoints=kp, visible=vis, model=b.model, config=cfg)
            bare.append(time.perf_counter() - t0)
            say(f"bench: torchhand fit (local), repeat {rep + 1}")
            out = tmp / f"local{rep}"
            t0 = time.perf_counter()
            rc = main(["fit", str(ds), "--out", str(out), "--model", b.model, "--batch",
                       str(batch), "--quiet"])
            local.append(time.perf_counter() - t0)
            if rc != 0:
                raise RuntimeError(f"bench: torchhand fit exited with {rc}")
        res = {"bare_filter_seq_per_s": b.sequences / statistics.median(bare),
               "local_seq_per_s": b.sequences / statistics.median(local),
               "overhead_vs_bare_filter": statistics.median(local) / statistics.median(bare) - 1,
               "ray_seq_per_s": None, "ray_start_s": None, "ray_identical_to_local": None,
               "rows": {"bare_s": bare, "local_s": local}}
        if b.ray:
            import ray as _ray
            say(f"bench: starting a local Ray cluster of {b.workers} CPUs")
            t0 = time.perf_counter()
            _ray.init(num_cpus=b.workers, include_dashboard=False, log_to_driver=False,
                      configure_logging=False)
            res["ray_start_s"] = time.perf_counter() - t0
            try:
                for rep in range(b.repeats):
                    say(f"bench: torchhand fit --engine ray, repeat {rep + 1}")
                    out = tmp / f"ray{rep}"
                    t0 = time.perf_counter()
                    rc = main(["fit", str(ds), "--out", str(out), "--model", b.model,
                               "--batch", str(batch), "--engine", "ray", "--quiet"])
                    ray.append(time.perf_counter() - t0)
                    if rc != 0:
                        raise RuntimeError(f"bench: torchhand fit --engine ray exited with {rc}")
            finally:
                _ray.shutdown()
            res["ray_seq_per_s"] = b.sequences / statistics.median(ray)
            res["ray_max_abs_diff_vs_local"] = _max_diff(tmp / "local0", tmp / "ray0")
            # bit for bit at the same thread count: refit the first chunk here with one
            # thread, as a Ray task runs, and compare it with the Ray files
            first = fit_chunk(chunks[0], replace(cfg, threads=1))
            res["ray_identical_to_local"] = all(
                _same_arrays(r.arrays, load_result(tmp / "ray0" / f"{r.name}.npz"))
                for r in first)
            res["rows"]["ray_s"] = ray
    res["settings"] = {**asdict(b), "batch": batch}
    return res
