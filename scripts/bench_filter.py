#!/usr/bin/env python
"""Throughput of one constrained-EKF step (predict + truncate + update), torchhand vs filterpy.

    python scripts/bench_filter.py --json OUT.json [--quick] [--threads 2] [--profile]

What is timed: ``ConstrainedEKF.step(mean, cov, y, visible)`` of the ``two_finger`` model
(n = 31 states, m = 34 observation rows, K = 24 constraint rows) with
``TrackerConfig(iterations=1, truncate=True)``, on a fixed realistic belief: B synthetic sequences
are first tracked for ``WARM_FRAMES`` frames (so covariances have shrunk and most constraints are
far from the mean, as in tracking), then the step of the next frame is repeated on that fixed
``(mean, cov, y, visible)``. Throughput is ``B / median(step time)`` in sequence-frames per second.

The peer is filterpy's ``ExtendedKalmanFilter`` (one object per sequence, a Python loop over the
sequences) with the float64 NumPy reference model (``NumpyHand.h_and_H``: analytic Jacobian and h
in one pass), the same F, Q (process noise + the q-dependent quaternion block) and R. It has no
truncation. Hidden components (not visible, or a line shorter than ``min_line_px`` at the
prediction, as the tracker decides) are *dropped*: z, h, H and R are reduced to the used rows.
After each update both bring the quaternion's rotation step back onto the scale (the tracker's
retraction, re-derived in NumPy for the peer). Before anything is timed, a float64 torchhand step without truncation is checked against the
peer on 8 sequences (means to 1e-6): the peer does the same work, or the script aborts.

The machine is shared and noisy: every figure is a median of repeats measured in this run, and
the ratio and the matmul roof are measured in the same run as the rows they are compared with.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, replace

import numpy as np
import torch

import torchhand
import torchhand.filter.truncation as _trunc_mod
from torchhand.filter.ekf import _predict_impl, _update_impl
from torchhand.filter.truncation import _truncate_impl
from torchhand.reference.numpy_hand import numpy_hand, quat_matrix
from torchhand.synth import synthesize
from torchhand.tracker import (ConstrainedEKF, TrackerConfig, initial_belief, process_noise,
                               transition_matrix)
from torchhand.tracker.hypotheses import HypothesisSet, MultiHypothesisEKF
from torchhand.tracker.process import quaternion_noise

MODEL = "two_finger"
WARM_FRAMES = 10  # frames tracked before the timed frame
SEED = 20261213
BATCHES = (1, 64, 1024, 4096)
HYP_B, HYP_H = 256, 8  # the multi-hypothesis row: B sequences x H hypotheses each
GUARD_B = 8
GUARD_TOL = 1e-6
F64 = torch.float64


# ----------------------------------------------------------------------------------- timing
def time_call(fn, target_s: float, repeats: int, min_repeats: int = 3) -> dict:
    """Median seconds per call of ``fn``: ``repeats`` timed blocks of ``inner`` calls each,
    ``inner`` chosen from a calibration call so all blocks together take about ``target_s``.
    When one call alone exceeds the budget, fewer blocks (at least ``min_repeats``) of one call.

    ``stall_suspected``: a block took over 5x the fastest; on a shared 2-core box that is the
    signature of OpenMP threads waiting for a descheduled sibling (see the notes).
    """
    t0 = time.perf_counter()
    fn()  # warm-up (allocator, lazy tables)
    warm = time.perf_counter() - t0
    if warm > 4 * target_s:  # a pathological call: one more and no more
        t0 = time.perf_counter()
        fn()
        one = time.perf_counter() - t0
        return {"median_s": one, "min_s": one, "max_s": one, "repeats": 1, "inner": 1,
                "stall_suspected": True, "warmup_s": warm}
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    inner = max(1, int(round(target_s / repeats / one)))
    if inner == 1:
        repeats = max(min_repeats, min(repeats, int(target_s / one)))
    per_call = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        per_call.append((time.perf_counter() - t0) / inner)
    med = statistics.median(per_call)
    return {"median_s": med, "min_s": min(per_call), "max_s": max(per_call), "repeats": repeats,
            "inner": inner, "stall_suspected": max(per_call) > 5 * min(per_call)
            or max(warm, one) > 5 * min(per_call)}


def roofline_gflops(repeats: int, size: int = 2048) -> dict:
    """Dense float32 ``torch.mm`` of size² @ size², median GFLOP/s (2 size³ FLOPs)."""
    a = torch.randn(size, size)
    b = torch.randn(size, size)
    out = torch.empty(size, size)
    t = time_call(lambda: torch.mm(a, b, out=out), target_s=0.2 * repeats, repeats=repeats)
    return {"gflops": 2 * size**3 / t["median_s"] / 1e9, **t}


# ------------------------------------------------------------------------------------- FLOPs
def step_flops(n: int, m: int, K: int, cut_rows: float, P: int, J: int, frames: int,
               S: int) -> dict:
    """Analytic FLOPs (multiply and add counted separately) of one step for one sequence.

    Counted: every matmul-like product of the step at its dense shapes (2abc for (a×b)(b×c)),
    Cholesky m³/3, triangular solves (n_rhs·size² each), and the Jacobian assembly's einsums.
    Not counted: element-wise work (symmetrize, ``where`` masking, truncated-normal moments,
    trig of the model), indexing and copies — small next to the products at these sizes, but
    they are most of the *time* at small B.

    Args:
        n, m, K: state size, observation rows, constraint rows.
        cut_rows: rows of truncation work per sequence (see :func:`count_cut_rows`); each is
            counted as a full rank-1 update of the K×K G (an implementation that updates only
            the trailing block does about a third of that).
        P, J, frames: kinematic points, pytorch-kinematics DOFs and frames.
        S: observed lines.
    """
    f = {}
    # predict: x̄ = F x, P̄ = F P Fᵀ + Q, two dense n³ products
    f["predict"] = 2 * (2 * n**3) + 2 * n * n + n * n
    # truncation, constraint-space form (torchhand/filter/truncation.py)
    f["truncate"] = (2 * n * n * K            # P0 = cov Aᵀ
                     + 2 * n * K * K          # G = A P0
                     + 2 * n * K              # d = A mean
                     + cut_rows * (2 * K * K + 2 * K)  # per executed row: G -= β g gᵀ, d += γ g
                     + n * K * K              # U (I + N) = P0, unit upper-triangular solve
                     + 2 * n * K              # mean + U γ
                     + 2 * n * n * K)         # (U diag β) Uᵀ
    # update, Joseph form (torchhand/filter/ekf.py::_update_impl)
    f["update"] = (2 * m * n                  # y_lin = y_hat + H (x̄ - x_lin)
                   + 2 * n * n * m            # P Hᵀ
                   + 2 * n * m * m            # H (P Hᵀ)
                   + m**3 / 3                 # Cholesky of S
                   + 2 * m * m * n            # cholesky_solve, n right-hand sides
                   + 2 * n * m                # K r
                   + 2 * n * n * m            # K H
                   + 2 * (2 * n**3)           # (I - KH) P (I - KH)ᵀ
                   + 2 * n * m * m + 2 * n * n * m  # K R Kᵀ
                   + 2 * m * m)               # S⁻¹ r (log-likelihood)
    # h and ∂h/∂x (torchhand/model/kinematics.py, camera.py, observation.py)
    f["jacobian"] = (frames * (112 + 30)      # FK: one 4×4 compose + the joint transform per frame
                     + J * 18                 # world axes z_j = R a_j
                     + P * J * (3 + 9 + 3)    # lever arms, cross products, ancestor mask
                     + 2 * P * 3 * J * n      # einsum bpjc,jn->bpcn (DOF -> state, dense M)
                     + 2 * P * 2 * 3 * n      # camera: R[:2] ∂p/∂x
                     + P * 3 * 4 * 6          # ∂(R p)/∂q
                     + 3 * (2 * S * 2 * n) + S * 2 * n)  # line einsums (α, ρ) and J1 - J0
    f["total"] = sum(f.values())
    return f


def count_cut_rows(ekf: ConstrainedEKF, mean, cov, y, vis) -> tuple[int, float]:
    """Truncation work of one step: ``(rows executed, rows of work per sequence)``.

    Counted by wrapping the truncated-normal moments, which the row loop calls once per row it
    executes, on the elements it computes that row for (all B, or only those the row cuts when
    the implementation gathers them). Rows of work per sequence = Σ elements / B.
    """
    calls, elems = [0], [0]
    orig = _trunc_mod.truncnorm_moments

    def counting(lo, hi, *a, **k):
        calls[0] += 1
        elems[0] += lo.numel()
        return orig(lo, hi, *a, **k)

    _trunc_mod.truncnorm_moments = counting
    try:
        ekf.step(mean, cov, y, vis)
    finally:
        _trunc_mod.truncnorm_moments = orig
    return calls[0], elems[0] / mean.shape[0]


def library_state() -> dict:
    """Git commit and uncommitted library files (the library changes while people work)."""
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=root, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None

    status = git("status", "--porcelain", "--", "torchhand")
    return {"commit": git("rev-parse", "HEAD"),
            "dirty_library_files": status.splitlines() if status else []}


# -------------------------------------------------------------------------------------- data
def feasible_shapes(model, B: int, g: torch.Generator) -> torch.Tensor:
    """(B, S+3) true shapes: the rough shape ± up to 5 px (depth fixed), resampled until every
    constraint holds."""
    L = model.layout
    rough = model.rough_shape()
    out = torch.empty(B, rough.numel(), dtype=F64)
    todo = torch.arange(B)
    while todo.numel():
        d = (torch.rand(todo.numel(), rough.numel(), generator=g, dtype=F64) * 2 - 1) * 5.0
        d[:, -1] = 0.0
        x = torch.zeros(todo.numel(), L.n, dtype=F64)
        x[:, L.shape] = rough + d
        ok = torch.from_numpy(model.constraints.violation(x.numpy()).max(1) == 0)
        out[todo[ok]] = (rough + d)[ok]
        todo = todo[~ok]
    return out


def tracked_beliefs(model, batch, dtype, cfg: TrackerConfig, seed: int):
    """Track ``WARM_FRAMES`` frames, then return the belief and data of the next frame.

    Returns:
        ``(mean (B, n), cov (B, n, n), y (B, m), visible (B, C))`` in ``dtype``: the posterior
        after frame ``WARM_FRAMES - 1`` and the observation of frame ``WARM_FRAMES``.
    """
    L = model.layout
    x = batch.x.to(dtype)
    y = batch.y.to(dtype)
    # the rough initial pose of a coarse stage: the truth perturbed by the prior's own spread
    mean, cov = initial_belief(model, x[:, 0, L.pose].clone(), model.rough_shape().to(dtype), cfg)
    g = torch.Generator().manual_seed(seed + 7)
    pose_std = cov[:, L.pose, L.pose].diagonal(dim1=-2, dim2=-1).sqrt()
    mean[:, L.pose] += torch.randn(pose_std.shape, generator=g, dtype=F64).to(dtype) * pose_std
    ekf = ConstrainedEKF(model, cfg)
    for t in range(WARM_FRAMES):
        mean, cov, _ = ekf.step(mean, cov, y[:, t], batch.visible[:, t], predict=t > 0)
    t = WARM_FRAMES
    return (mean.contiguous(), cov.contiguous(), y[:, t].contiguous(),
            batch.visible[:, t].contiguous())


def hypotheses_row(model, cfg: TrackerConfig, belief, target_s: float, repeats: int,
                   min_rep: int, retries: int) -> dict:
    """One MultiHypothesisEKF.step for HYP_B sequences with all HYP_H slots live.

    Slot h of sequence b holds the tracked belief of sequence b with its joint angles moved by
    a few degrees (distinct hypotheses of one sequence, all seeing that sequence's frame), so
    the spawn, rejection and merge stages do their full work.
    """
    mean, cov, y, vis = (v[:HYP_B] for v in belief)
    L = model.layout
    g = torch.Generator().manual_seed(SEED + 3)
    hs = HypothesisSet.from_belief(mean, cov, HYP_H)
    jitter = torch.randn(HYP_B, HYP_H, L.theta.stop - L.theta.start, generator=g) * math.radians(3)
    jitter[:, 0] = 0
    hs.mean[..., L.theta] += jitter.to(mean.dtype)
    hs.active[:] = True
    hs.log_weight[:] = -math.log(HYP_H)
    mh = MultiHypothesisEKF(model, replace(cfg, hypotheses=HYP_H))
    attempts = []
    for _ in range(1 + retries):
        attempts.append(time_call(lambda: mh.step(hs, y, vis), target_s, repeats, min_rep))
        if not attempts[-1]["stall_suspected"]:
            break
    t = min(attempts, key=lambda a: a["median_s"])
    return {"impl": "torchhand_hypotheses", "dtype": "float32", "B": HYP_B, "H": HYP_H,
            "hypothesis_frames_per_s": HYP_B * HYP_H / t["median_s"],
            "seq_frames_per_s": HYP_B / t["median_s"], **t, "attempts": len(attempts)}


# ------------------------------------------------------------------------------ filterpy peer
def retract_quaternion_np(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """The tracker's quaternion retraction after an update (its rotation step kept off the
    scale), re-derived in NumPy: direction of q1, norm |q0| + (q1 - q0)·q0/|q0|."""
    n0 = np.linalg.norm(q0)
    return q1 / np.linalg.norm(q1) * (n0 + (q1 - q0) @ q0 / n0)


def quaternion_noise_np(q: np.ndarray, cfg: TrackerConfig) -> np.ndarray:
    """NumPy twin of :func:`torchhand.tracker.process.quaternion_noise` for one q (4,)."""
    qq = float(q @ q)
    u = q / math.sqrt(qq)
    radial = np.outer(u, u)
    rot = math.radians(cfg.rotation_std_deg)
    return qq * (0.25 * rot**2 * (np.eye(4) - radial) + 0.25 * cfg.scale_std**2 * radial)


class FilterpyPeer:
    """One filterpy ``ExtendedKalmanFilter`` per sequence, stepped in a Python loop.

    Same F, Q, R as the tracker (taken from it); ``NumpyHand.h_and_H`` evaluated once per step
    (h and the analytic Jacobian from one pass, handed to filterpy's callbacks); hidden rows
    dropped with the tracker's rule (component visible, and a line at least ``min_line_px``
    long at the prediction).
    """

    def __init__(self, model, cfg: TrackerConfig, mean: np.ndarray, cov: np.ndarray,
                 y: np.ndarray, visible: np.ndarray):
        from filterpy.kalman import ExtendedKalmanFilter

        L = model.layout
        obs = model.observation
        self.cfg = cfg
        self.nh = numpy_hand(MODEL)
        assert (self.nh.n, self.nh.m) == (L.n, obs.m), "NumpyHand and HandModel disagree"
        F = transition_matrix(L, dtype=F64)
        Q = process_noise(L, cfg, dtype=F64)  # the q block is set per step (quaternion_noise)
        Ft, Qt, _, _, _, R = ConstrainedEKF(model, cfg)._tensors(torch.zeros(1, dtype=F64))
        assert torch.equal(F, Ft) and torch.equal(Q, Qt), "tracker F/Q differ from process.py"
        R = torch.diag(R) if R.dim() == 1 else R  # the tracker keeps its diagonal R as a vector
        self.F, self.Q, self.R = F.numpy().copy(), Q.numpy().copy(), R.numpy().copy()
        self.qs = L.q
        self.n, self.m = L.n, obs.m
        self.n_points = obs.n_points
        self.min_line = cfg.min_line_px
        self.row_comp = obs.row_component.numpy()
        self.angle_rows = self.nh.angle_rows()
        s0, s1 = self.nh.segments
        self.s0, self.s1 = s0, s1
        self.Kp = self.nh.n_keypoints
        self.axis_lines = np.flatnonzero(s1 < self.Kp)  # both ends are keypoints (in h)
        self.edge_lines = np.flatnonzero(s1 >= self.Kp)  # palm edges: projected here
        self.mean0, self.cov0 = mean, cov
        self.y, self.visible = y, visible
        self.filters = []
        for i in range(mean.shape[0]):
            f = ExtendedKalmanFilter(dim_x=self.n, dim_z=self.m)
            f.F = self.F
            f.R = self.R
            self.filters.append(f)
        self.reset()

    def reset(self):
        self.n_dropped = 0  # steps that dropped hidden rows (since the last reset)
        for i, f in enumerate(self.filters):
            f.x = self.mean0[i].copy()
            f.P = self.cov0[i].copy()

    def _line_lengths(self, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        """(S,) projected segment lengths at x: finger axes from h's keypoints, palm edges by
        projecting their two ends (the same palm-frame points as NumpyHand)."""
        nh = self.nh
        ell = np.empty(len(self.s0))
        u = h[: 2 * self.Kp].reshape(self.Kp, 2)
        a = self.axis_lines
        d = u[self.s1[a]] - u[self.s0[a]]
        ell[a] = np.hypot(d[:, 0], d[:, 1])
        e = self.edge_lines
        if len(e):
            palm = x[nh._palm]
            pe = nh._Ce @ palm + nh._ce  # (2E, 3) palm-frame outline ends
            ue = pe @ quat_matrix(x[2:6])[:2].T + x[0:2]
            ue = ue.reshape(-1, 2, 2)
            d = ue[:, 1] - ue[:, 0]
            ell[e] = np.hypot(d[:, 0], d[:, 1])
        return ell

    def step_one(self, i: int):
        f = self.filters[i]
        Q = self.Q.copy()
        Q[self.qs, self.qs] = quaternion_noise_np(f.x[self.qs], self.cfg)
        f.Q = Q
        f.predict()
        h, H = self.nh.h_and_H(f.x)
        use = self.visible[i].copy()
        use[self.n_points:] &= self._line_lengths(f.x, h) >= self.min_line
        z = self.y[i]
        q0 = f.x[self.qs].copy()
        self._update(i, f, z, h, H, use)
        f.x[self.qs] = retract_quaternion_np(q0, f.x[self.qs])

    def _update(self, i, f, z, h, H, use):
        if use.all():
            f.update(z, lambda x: H, lambda x: h, self.R, residual=self.nh.residual)
            return
        self.n_dropped += 1
        rows = np.flatnonzero(use[self.row_comp])
        ang = self.angle_rows[rows]

        def residual(a, b):  # NumpyHand.residual on the kept rows
            r = a - b
            w = np.pi - np.mod(np.pi - r[ang], 2.0 * np.pi)
            r[ang] = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
            return r

        Hs, hs = H[rows], h[rows]
        f.update(z[rows], lambda x: Hs, lambda x: hs, self.R[np.ix_(rows, rows)],
                 residual=residual)

    def step_all(self, count: int | None = None):
        for i in range(count if count is not None else len(self.filters)):
            self.step_one(i)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.stack([f.x for f in self.filters]), np.stack([f.P for f in self.filters]))


def correctness_guard(model, mean, cov, y, vis) -> dict:
    """torchhand (float64, no truncation) and the filterpy peer must agree on 8 sequences."""
    cfg = TrackerConfig(iterations=1, truncate=False)
    sl = slice(0, GUARD_B)
    m64, c64, y64 = mean[sl].to(F64), cov[sl].to(F64), y[sl].to(F64)
    qn_t = quaternion_noise(m64[:, model.layout.q], cfg).numpy()
    qn_n = np.stack([quaternion_noise_np(q, cfg) for q in m64[:, model.layout.q].numpy()])
    q_err = float(np.abs(qn_t - qn_n).max())
    x_t, P_t, _ = ConstrainedEKF(model, cfg).step(m64, c64, y64, vis[sl])
    peer = FilterpyPeer(model, cfg, m64.numpy(), c64.numpy(), y64.numpy(), vis[sl].numpy())
    peer.step_all()
    x_p, P_p = peer.state()
    err_x = float(np.abs(x_t.numpy() - x_p).max())
    err_P = float(np.abs(P_t.numpy() - P_p).max())
    moved = float(np.abs(x_t.numpy() - m64.numpy()).max())
    res = {"sequences": GUARD_B, "max_abs_mean_diff": err_x, "max_abs_cov_diff": err_P,
           "max_abs_quaternion_noise_diff": q_err, "max_abs_mean_change_by_step": moved,
           "tol": GUARD_TOL}
    if not (err_x <= GUARD_TOL and q_err <= 1e-12 and err_P <= 1e-6 * max(1.0, float(
            np.abs(P_p).max()))):
        print(f"\n*** CORRECTNESS GUARD FAILED: torchhand (float64, no truncation) and the "
              f"filterpy peer disagree: {res}", file=sys.stderr)
        raise SystemExit(2)
    return res


# -------------------------------------------------------------------------------- profiling
def phase_breakdown(ekf: ConstrainedEKF, mean, cov, y, vis, target_s: float, repeats: int
                    ) -> dict:
    """Median time of each phase of ``ConstrainedEKF.step`` (the same calls as ``step``, run
    separately on the inputs each phase sees in a real step)."""
    model, cfg = ekf.model, ekf.config
    F, Q, A, upper, lower, R = ekf._tensors(mean)
    B = mean.shape[0]
    obs = model.observation
    qs = model.layout.q

    def predict():
        Qb = Q.expand(B, -1, -1).clone()
        Qb[:, qs, qs] = quaternion_noise(mean[:, qs], cfg)
        return _predict_impl(mean, cov, F.expand(B, -1, -1), Qb)

    xp, Pp = predict()

    def truncate():
        return _truncate_impl(xp, Pp, A.expand(B, -1, -1), upper.expand(B, -1),
                              lower.expand(B, -1), cfg.skip_above)

    xt, Pt = truncate()

    def jac():
        return obs.value_and_jacobian(xt)

    y_hat, H, ell = jac()

    def upd():
        use = torch.cat([torch.ones(B, obs.n_points, dtype=torch.bool), ell >= cfg.min_line_px],
                        -1) & vis
        rows = obs.rows(use)
        y_lin = y_hat + (H @ (xt - xt).unsqueeze(-1)).squeeze(-1)
        return _update_impl(xt, Pt, y, y_lin, H, R.expand(B, *R.shape), rows, obs.residual)

    out = {}
    for name, fn in (("predict", predict), ("truncate", truncate), ("h_and_jacobian", jac),
                     ("update", upd)):
        out[name] = time_call(fn, target_s, repeats)["median_s"]
    out["sum"] = sum(out.values())
    out["step"] = time_call(lambda: ekf.step(mean, cov, y, vis), target_s, repeats)["median_s"]
    return out


def torch_profile(ekf, mean, cov, y, vis, steps: int = 10, rows: int = 25) -> dict:
    """torch.profiler op table of ``steps`` steps (self CPU time) and the op count per step."""
    from torch.profiler import ProfilerActivity, profile

    ekf.step(mean, cov, y, vis)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            ekf.step(mean, cov, y, vis)
    ka = prof.key_averages()
    table = ka.table(sort_by="self_cpu_time_total", row_limit=rows)
    total_self = sum(e.self_cpu_time_total for e in ka)
    top = sorted(ka, key=lambda e: e.self_cpu_time_total, reverse=True)[:rows]
    return {
        "table": table,
        "ops_per_step": sum(e.count for e in ka) / steps,
        "top_ops": [{"op": e.key, "calls_per_step": e.count / steps,
                     "self_cpu_us_per_step": e.self_cpu_time_total / steps,
                     "self_share": e.self_cpu_time_total / total_self} for e in top],
    }


# ------------------------------------------------------------------------------------- main
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="where to write the results")
    ap.add_argument("--quick", action="store_true", help="short timings (< 60 s in all)")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    ap.add_argument("--profile", action="store_true",
                    help="always profile the B=1024 float32 step (default: only when the "
                         "ratio to filterpy is below 30)")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    load_start = os.getloadavg()
    quick = args.quick
    target_s, repeats, min_rep = (0.25, 3, 1) if quick else (2.0, 7, 3)
    peer_seqs, peer_repeats = (64, 3) if quick else (256, 7)

    # Setup (synthesis, the warm-up tracking, the guard) is not timed: it runs on one thread,
    # which on a shared 2-core box avoids OpenMP threads waiting on a descheduled sibling.
    torch.set_num_threads(1)
    model = torchhand.load_model(MODEL)
    L, obs = model.layout, model.observation
    n, m, K = L.n, obs.m, model.constraints.K
    cfg = TrackerConfig(iterations=1, truncate=True)
    Bmax = max(BATCHES)
    distinct = 1024 if quick else Bmax  # --quick: 1024 distinct sequences, tiled to Bmax
    g = torch.Generator().manual_seed(SEED)
    shapes = feasible_shapes(model, distinct, g)
    t0 = time.perf_counter()
    batch = synthesize(model, shapes, WARM_FRAMES + 1, SEED)
    if distinct < Bmax:
        reps = -(-Bmax // distinct)
        batch = type(batch)(*(v.repeat(reps, *([1] * (v.dim() - 1)))[:Bmax]
                              for v in (batch.x, batch.y, batch.y_clean, batch.visible)))
    print(f"synthesized {distinct} sequences x {WARM_FRAMES + 1} frames "
          f"(batch {batch.x.shape[0]}) in {time.perf_counter() - t0:.1f} s")

    beliefs = {}
    for dtype in (torch.float32, torch.float64):
        t0 = time.perf_counter()
        beliefs[dtype] = tracked_beliefs(model, batch, dtype, cfg, SEED)
        print(f"tracked {WARM_FRAMES} frames ({str(dtype)[6:]}) in "
              f"{time.perf_counter() - t0:.1f} s")

    # --- the peer must do the same work: check before timing anything
    mean64, cov64, y64, vis64 = beliefs[torch.float64]
    guard = correctness_guard(model, mean64, cov64, y64, vis64)
    print(f"correctness guard passed: max |mean diff| {guard['max_abs_mean_diff']:.2e}, "
          f"max |cov diff| {guard['max_abs_cov_diff']:.2e} (torchhand f64 no truncation vs "
          f"filterpy, {GUARD_B} sequences)")

    # --- the peer first: it does not use torch threads, and the ratio needs it
    Bp = 1024
    mp, cp, yp, vp = (v[:Bp].numpy() for v in beliefs[torch.float64])
    peer = FilterpyPeer(model, TrackerConfig(iterations=1, truncate=False),
                        mp[:peer_seqs], cp[:peer_seqs], yp[:peer_seqs], vp[:peer_seqs])
    per = []
    peer.reset()
    peer.step_all()  # warm-up
    for _ in range(peer_repeats):
        peer.reset()
        t0 = time.perf_counter()
        peer.step_all()
        per.append((time.perf_counter() - t0) / peer_seqs)
    med = statistics.median(per)
    prow = {"impl": "filterpy", "dtype": "float64", "B": Bp, "seq_frames_per_s": 1.0 / med,
            "median_s": med * Bp, "min_s": min(per) * Bp, "max_s": max(per) * Bp,
            "repeats": peer_repeats, "inner": 1, "timed_sequences": peer_seqs,
            "median_s_per_sequence_frame": med, "truncation_rows_executed": 0,
            "sequences_with_dropped_rows": peer.n_dropped}
    print(f"  {'filterpy':24s} {'float64':8s} B={Bp:5d}  {prow['seq_frames_per_s']:12,.0f} "
          f"seq-frames/s  ({med * 1e6:.1f} µs per sequence-frame, {peer_seqs} sequences "
          f"x{peer_repeats})")

    # --- the roof, and whether the second core is free right now
    roof1 = roofline_gflops(repeats=3)
    torch.set_num_threads(args.threads)
    roof = roofline_gflops(repeats=3 if quick else 7)
    print(f"roof: dense fp32 mm 2048² = {roof['gflops']:.0f} GFLOP/s ({args.threads} threads; "
          f"{roof1['gflops']:.0f} on 1 thread)")
    if args.threads > 1 and roof["gflops"] < 1.3 * roof1["gflops"]:
        print("WARNING: the extra threads add little to a dense matmul: the other cores are busy; "
              "multi-threaded small ops may stall (compare with --threads 1).")

    # --- torch rows, the ones the summary needs first (a --quick run has a deadline)
    kin = model.kinematics
    chain = kin._tables(mean64)[0]
    shape_args = dict(n=n, m=m, K=K, P=kin.n_points, J=kin._M.shape[0],
                      frames=int(getattr(chain, "_num_frames", len(chain.get_frame_names()))),
                      S=obs.n_lines)
    nt_cfg = replace(cfg, truncate=False)
    variants = [("torchhand", cfg, torch.float32, 1024), ("torchhand", cfg, torch.float32, 4096),
                ("torchhand_no_truncation", nt_cfg, torch.float32, 1024),
                ("torchhand", cfg, torch.float32, HYP_B * HYP_H)]
    variants += [("torchhand", cfg, dt, B) for dt in (torch.float32, torch.float64)
                 for B in BATCHES if ("torchhand", cfg, dt, B) not in variants]
    order = {v: i for i, v in enumerate(
        [("torchhand", cfg, dt, B) for dt in (torch.float32, torch.float64) for B in BATCHES]
        + [variants[2], variants[3]])}
    deadline = t_start + 50.0 if quick else math.inf
    retries = 0 if quick else 2
    rows, skipped = [], []
    for impl, c, dtype, B in variants:
        if time.perf_counter() > deadline:
            skipped.append(f"{impl} {str(dtype)[6:]} B={B}")
            continue
        ekf = ConstrainedEKF(model, c)
        mean, cov, y, vis = (v[:B].contiguous() for v in beliefs[dtype])
        cut, cut_per_seq = count_cut_rows(ekf, mean, cov, y, vis) if c.truncate else (0, 0.0)
        attempts = []
        for _ in range(1 + retries):  # a stalled measurement is retried, the best one kept
            attempts.append(time_call(lambda: ekf.step(mean, cov, y, vis), target_s, repeats,
                                      min_rep))
            if not attempts[-1]["stall_suspected"]:
                break
        t = min(attempts, key=lambda a: a["median_s"])
        flops = step_flops(cut_rows=cut_per_seq, **shape_args)
        if not c.truncate:
            flops["total"] -= flops["truncate"]
            flops["truncate"] = 0
        row = {"impl": impl, "dtype": str(dtype)[6:], "B": B,
               "seq_frames_per_s": B / t["median_s"], **t, "attempts": len(attempts),
               "truncation_rows_executed": cut,
               "truncation_rows_per_sequence": cut_per_seq,
               "flops_per_seq_frame": flops["total"],
               "achieved_gflops": flops["total"] * B / t["median_s"] / 1e9,
               "_order": order[(impl, c, dtype, B)]}
        rows.append(row)
        print(f"  {impl:24s} {row['dtype']:8s} B={B:5d}  {row['seq_frames_per_s']:12,.0f} "
              f"seq-frames/s  ({t['median_s'] * 1e3:8.3f} ms/step, x{t['inner']}x{t['repeats']}, "
              f"rows {cut}/{K}, {cut_per_seq:.1f} per seq, {row['achieved_gflops']:.1f} GFLOP/s)"
              + ("  STALLED" if t["stall_suspected"] else ""))
    rows.sort(key=lambda r: r.pop("_order"))
    rows.append(prow)
    hyp_row = None
    if time.perf_counter() <= deadline + 30:
        hyp_row = hypotheses_row(model, cfg, beliefs[torch.float32], target_s, repeats, min_rep,
                                 retries)
        rows.append(hyp_row)
        print(f"  {'torchhand_hypotheses':24s} {'float32':8s} B={HYP_B:5d} x H={HYP_H}  "
              f"{hyp_row['hypothesis_frames_per_s']:12,.0f} hypothesis-frames/s  "
              f"({hyp_row['median_s'] * 1e3:8.3f} ms/step)")
    else:
        skipped.append(f"torchhand_hypotheses float32 B={HYP_B} H={HYP_H}")
    if skipped:
        print(f"WARNING: --quick deadline: skipped {', '.join(skipped)}")

    def find(impl, dtype, B):
        return next(r for r in rows if (r["impl"], r["dtype"], r["B"]) == (impl, dtype, B))

    if skipped and any(s.startswith(("torchhand float32 B=1024", "torchhand float32 B=4096",
                                     "torchhand_no_truncation")) for s in skipped):
        print("ERROR: the rows the summary needs were not measured", file=sys.stderr)
        return 3

    t32 = find("torchhand", "float32", 1024)
    ratio = t32["seq_frames_per_s"] / prow["seq_frames_per_s"]
    r4096 = find("torchhand", "float32", 4096)
    nt = find("torchhand_no_truncation", "float32", 1024)
    flops4096 = step_flops(cut_rows=r4096["truncation_rows_per_sequence"], **shape_args)

    flat = find("torchhand", "float32", HYP_B * HYP_H)
    result = {
        "rows": [{k: v for k, v in r.items()} for r in rows],
        "hypotheses_B256_H8_per_hypothesis_frame_slowdown_vs_B2048":
            (flat["seq_frames_per_s"] / hyp_row["hypothesis_frames_per_s"]) if hyp_row else None,
        "ratio_vs_filterpy_B1024_float32": ratio,
        "roofline_gflops": roof["gflops"],
        "achieved_gflops_B4096_float32": r4096["achieved_gflops"],
        "ratio_vs_filterpy_B1024_float32_no_truncation":
            nt["seq_frames_per_s"] / prow["seq_frames_per_s"],
        "truncation_cost_B1024_float32": t32["median_s"] / nt["median_s"],
        "achieved_fraction_of_roof_B4096_float32": r4096["achieved_gflops"] / roof["gflops"],
        "flops_per_seq_frame_B4096_float32": flops4096,
        "roofline": roof,
        "roofline_1_thread_gflops": roof1["gflops"],
        "skipped_rows": skipped,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "correctness_guard": guard,
        "model": {"name": MODEL, **shape_args},
        "config": {"tracker": asdict(cfg), "warm_frames": WARM_FRAMES, "seed": SEED},
        "quick": quick,
        "library": library_state(),
        "distinct_sequences": distinct,
        "load_average_start": load_start,
        "threads": args.threads,
        "torch_version": torch.__version__,
        "numpy_version": np.__version__,
        "python": platform.python_version(),
        "machine": {"platform": platform.platform(), "cpu": _cpu_model(),
                    "cpu_count": os.cpu_count(),
                    "torch_cpu_capability": torch.backends.cpu.get_cpu_capability()},
        "notes": [
            "seq_frames_per_s = B / median seconds of one ConstrainedEKF.step (predict + "
            "truncate + update) on a fixed belief after %d tracked frames." % WARM_FRAMES,
            "filterpy: one ExtendedKalmanFilter per sequence, a Python loop; %d of the B=1024 "
            "sequences timed per repeat, throughput per sequence-frame; median_s is scaled to "
            "B=1024." % peer_seqs,
            "filterpy has no truncation: it does the plain EKF (compare also "
            "ratio_vs_filterpy_B1024_float32_no_truncation).",
            "filterpy hidden components are dropped (z, h, H, R reduced to the used rows), with "
            "the tracker's rule: visible and line length >= min_line_px at the prediction.",
            "filterpy uses NumpyHand.h_and_H once per step (h and analytic H from one pass) and a "
            "NumPy port of quaternion_noise (checked against the torch one); F from "
            "transition_matrix, Q from process_noise (both checked equal to the tracker's), R the "
            "tracker's; numpy threads left at their default.",
            "Setup (synthesis, warm-up tracking, guard) runs on 1 torch thread; timing on "
            "`threads`. A measurement whose slowest repeat is > 5x its fastest is flagged "
            "stall_suspected and retried (full run: up to 2 times, the best attempt kept): with "
            "2 OpenMP threads on a busy 2-core box, parallel regions wait for a descheduled "
            "sibling, and batched LAPACK-backed ops (solve_triangular, cholesky_solve) can take "
            "seconds. roofline_1_thread_gflops vs roofline_gflops shows whether the second core "
            "was free.",
            "torch steps are called as ConstrainedEKF.run calls them (no no_grad / inference "
            "mode; inputs do not require grad).",
            "FLOPs: see step_flops(): dense products, Cholesky, triangular solves and the "
            "Jacobian einsums at their shapes; element-wise work not counted; the truncation "
            "loop counts truncation_rows_per_sequence full K x K rank-1 updates.",
        ],
    }

    if args.profile or (ratio < 30 and not quick):
        ekf = ConstrainedEKF(model, cfg)
        mean, cov, y, vis = (v[:1024].contiguous() for v in beliefs[torch.float32])
        steps = 3 if quick else 10
        phases = phase_breakdown(ekf, mean, cov, y, vis, target_s / 2, repeats)
        prof = torch_profile(ekf, mean, cov, y, vis, steps)
        nt_ekf = ConstrainedEKF(model, replace(cfg, truncate=False))
        prof_nt = torch_profile(nt_ekf, mean, cov, y, vis, steps)
        result["profile_B1024_float32"] = {
            "phase_median_s": phases,
            "phase_share": {k: v / phases["sum"] for k, v in phases.items()
                            if k not in ("sum", "step")},
            "ops_per_step": prof["ops_per_step"],
            "ops_per_step_no_truncation": prof_nt["ops_per_step"],
            "top_ops": prof["top_ops"],
        }
        print("\nprofile, torchhand float32 B=1024 (phases run separately, median):")
        for k, v in phases.items():
            print(f"  {k:16s} {v * 1e3:8.3f} ms")
        print(f"  torch ops per step: {prof['ops_per_step']:.0f} "
              f"({prof_nt['ops_per_step']:.0f} without truncation)")
        print(prof["table"])

    stalls = [f"{r['impl']} {r['dtype']} B={r['B']}" for r in rows if r.get("stall_suspected")]
    result["stall_suspected_rows"] = stalls
    if stalls:
        print(f"\nWARNING: calls stalled (a repeat > 5x the fastest) in: {', '.join(stalls)}. "
              f"With {args.threads} threads on a busy 2-core box, OpenMP threads wait for a "
              "descheduled sibling; rerun, or compare with --threads 1.")
    result["wall_s"] = time.perf_counter() - t_start
    result["load_average_end"] = os.getloadavg()
    print(f"\n{'impl':24s} {'dtype':8s} {'B':>5s} {'seq-frames/s':>14s} {'ms/step':>10s} "
          f"{'GFLOP/s':>8s}")
    for r in rows:
        gf = f"{r['achieved_gflops']:8.1f}" if "achieved_gflops" in r else f"{'-':>8s}"
        print(f"{r['impl']:24s} {r['dtype']:8s} {r['B']:5d} {r['seq_frames_per_s']:14,.0f} "
              f"{r['median_s'] * 1e3:10.3f} {gf}")
    print(f"\nratio torchhand f32 B=1024 / filterpy: {ratio:.1f}x "
          f"(no truncation: {result['ratio_vs_filterpy_B1024_float32_no_truncation']:.1f}x); "
          f"truncation costs {result['truncation_cost_B1024_float32']:.2f}x the plain step")
    print(f"roof {roof['gflops']:.0f} GFLOP/s; achieved at B=4096 f32 "
          f"{r4096['achieved_gflops']:.1f} GFLOP/s "
          f"({100 * result['achieved_fraction_of_roof_B4096_float32']:.1f} % of the roof; "
          f"{flops4096['total'] / 1e3:.0f} kFLOP per sequence-frame)")
    if hyp_row:
        print(f"hypotheses: B={HYP_B} x H={HYP_H} runs "
              f"{hyp_row['hypothesis_frames_per_s']:,.0f} hypothesis-frames/s vs the plain step "
              f"at B={HYP_B * HYP_H} {flat['seq_frames_per_s']:,.0f}: "
              f"{result['hypotheses_B256_H8_per_hypothesis_frame_slowdown_vs_B2048']:.2f}x "
              f"slower per hypothesis-frame (goal <= 1.5x)")
    print(f"wall {result['wall_s']:.1f} s")
    with open(args.json, "w") as fh:
        json.dump(result, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
