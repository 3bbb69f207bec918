"""The mirror-depth ambiguity experiment (digest §5, Fig. 12), batched over seeds.

Sequences of :func:`torchhand.synth.ambiguity.ambiguity_sequences` (a finger held at its depth
turning point, then bent so that only the true branch stays inside 0 <= θ <= 90) are tracked
twice on the same data and initial belief: by the single-hypothesis constrained EKF and by the
multi-hypothesis tracker. A seed succeeds when the joint-angle RMSE over all joints at the last
frame is at most ``success_deg``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import torch

from ..model.hand import load_model
from ..synth.ambiguity import AmbiguityScenario, ambiguity_sequences
from ..tracker import ConstrainedEKF, TrackerConfig, initial_belief
from ..tracker.hypotheses import MultiHypothesisEKF
from .paper import USERS

__all__ = ["AmbiguityExperiment", "run_ambiguity_experiment"]


def _default_tracker() -> TrackerConfig:
    return TrackerConfig(min_line_px=25.0, iterations=3)  # as the paper experiment


@dataclass(frozen=True)
class AmbiguityExperiment:
    """Settings.

    Attributes:
        seeds: sequences (alternating between the paper experiment's two users' shapes).
        frames: frames per sequence.
        success_deg: a seed succeeds when its last-frame joint RMSE is at most this.
        noise_ratio: true noise variance / the filter's assumed variance.
        seed: seeds the data and the initial pose error.
        tracker: settings of both trackers (``hypotheses`` is the capacity H).
    """

    seeds: int = 200
    frames: int = 30
    success_deg: float = 5.0
    noise_ratio: float = 0.5
    seed: int = 0
    tracker: TrackerConfig = field(default_factory=_default_tracker)
    scenario: AmbiguityScenario = AmbiguityScenario()


def _final_rmse_deg(mean: torch.Tensor, truth: torch.Tensor, th: slice) -> torch.Tensor:
    e = torch.remainder(mean[:, -1, th] - truth[:, -1, th] + math.pi, 2 * math.pi) - math.pi
    return torch.rad2deg(e.pow(2).mean(-1).sqrt())


def run_ambiguity_experiment(exp: AmbiguityExperiment = AmbiguityExperiment(),
                             progress=None) -> dict:
    """Run both trackers; return the figures, settings and (under ``_``) tensors for plots."""
    model = load_model("two_finger")
    L = model.layout
    cfg = exp.tracker
    users = list(USERS)
    shape = torch.tensor([USERS[users[i % len(users)]] for i in range(exp.seeds)],
                         dtype=torch.float64)
    f = math.sqrt(exp.noise_ratio)
    batch, tau = ambiguity_sequences(model, shape, exp.frames, exp.seed, scenario=exp.scenario,
                                     point_std=cfg.point_std * f,
                                     angle_std_deg=cfg.angle_std_deg * f, rho_std=cfg.rho_std * f)
    x = batch.x
    mean0, cov0 = initial_belief(model, x[:, 0, L.pose].clone(), model.rough_shape(), cfg)
    g = torch.Generator().manual_seed(exp.seed + 7)
    pose_std = cov0[:, L.pose, L.pose].diagonal(dim1=-2, dim2=-1).sqrt()
    mean0[:, L.pose] += torch.randn(pose_std.shape, generator=g, dtype=torch.float64) * pose_std

    t0 = time.perf_counter()
    if progress:
        progress(f"single-hypothesis EKF: {exp.seeds} sequences x {exp.frames} frames")
    single = ConstrainedEKF(model, cfg).run(batch.y, mean0, cov0, batch.visible)
    t1 = time.perf_counter()
    if progress:
        progress(f"multi-hypothesis EKF (H = {cfg.hypotheses}): {exp.seeds} sequences")
    multi = MultiHypothesisEKF(model, cfg).run(batch.y, mean0, cov0, batch.visible,
                                                keep_hypotheses=True)
    t2 = time.perf_counter()
    e_single = _final_rmse_deg(single.mean, x, L.theta)
    e_multi = _final_rmse_deg(multi.mean, x, L.theta)
    ok_s, ok_m = e_single <= exp.success_deg, e_multi <= exp.success_deg
    spawned_any = multi.spawned.sum(1) > 0
    rejected_any = multi.rejected.sum(1) > 0
    return {
        "success_multi": float(ok_m.double().mean()),
        "success_single": float(ok_s.double().mean()),
        "seeds": exp.seeds,
        "final_joint_rmse_deg_median": {"multi": float(e_multi.median()),
                                        "single": float(e_single.median())},
        "seeds_with_a_branch": int(spawned_any.sum()),
        "seeds_with_a_rejection": int(rejected_any.sum()),
        "seeds_with_a_pruned_branch": int((multi.pruned.sum(1) > 0).sum()),
        "mean_live_hypotheses_last_frame": float(multi.n_live[:, -1].double().mean()),
        "runtime_s": {"single": t1 - t0, "multi": t2 - t1},
        "settings": {"frames": exp.frames, "success_deg": exp.success_deg,
                     "noise_ratio": exp.noise_ratio, "seed": exp.seed,
                     "tracker": asdict(cfg), "scenario": asdict(exp.scenario)},
        "_": {"model": model, "truth": x, "tilt": tau, "single": single, "multi": multi,
              "ok_single": ok_s, "ok_multi": ok_m},
    }


def ambiguity_figure(result: dict, path, seed: int | None = None) -> int:
    """Fig. 12-style plot of one seed: θ11 of every live hypothesis over time (marker area ∝
    weight), the truth, the single-hypothesis estimate, the mirror branch 2τ − θ, and the
    number of live hypotheses with the frames where branches were spawned or rejected.

    Returns the seed plotted (by default, among the seeds where the single EKF fails and the
    multi-hypothesis tracker succeeds, the one whose single estimate of θ11 ends farthest off:
    a branch taken wrongly; else 0).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = result["_"]
    model, x, multi, single = r["model"], r["truth"], r["multi"], r["single"]
    i = model.layout.index("theta11")
    if seed is None:
        off = (single.mean[:, -1, i] - x[:, -1, i]).abs()
        off = torch.where(r["ok_multi"] & ~r["ok_single"], off, -1.0)
        seed = int(off.argmax()) if bool((off >= 0).any()) else 0
    T = x.shape[1]
    t = torch.arange(T)
    deg = torch.rad2deg
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    truth = deg(x[seed, :, i])
    ax.plot(t, truth, "k-", lw=2, label="truth θ11")
    ax.plot(t, deg(2 * r["tilt"][seed]) - truth, "k:", lw=1, label="mirror branch 2τ − θ11")
    ax.axhspan(-30, 0, color="0.9", zorder=0)
    ax.text(0.5, -3, "outside 0 <= θ11 <= 90", fontsize=8, va="top")
    w = multi.hyp_weight[seed]  # (T, H)
    hm = deg(multi.hyp_mean[seed, :, :, i])
    live = w > 0
    tt = t[:, None].expand_as(hm)
    ax.scatter(tt[live], hm[live], s=10 + 120 * w[live], facecolors="none",
               edgecolors="tab:blue", label="hypotheses (area ∝ weight)")
    ax.plot(t, deg(multi.mean[seed, :, i]), "o-", ms=3, color="tab:blue", lw=1,
            label="multi-hypothesis estimate")
    ax.plot(t, deg(single.mean[seed, :, i]), "s--", ms=3, color="tab:red", lw=1,
            label="single-hypothesis EKF")
    ax.set_ylabel("θ11 (deg)")
    ax.set_ylim(min(-20, float(hm[live].min()) - 5), 95)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"Mirror-depth ambiguity, seed {seed}: branches spawn at the turning point, "
                 f"the wrong one dies out (rejected or pruned)", fontsize=9)
    ax2.step(t, multi.n_live[seed], where="mid", color="tab:blue", label="live hypotheses")
    for k, (key, c, mk, what) in enumerate((
            ("spawned", "tab:green", "^", "a branch spawned"),
            ("rejected", "tab:red", "x", "a hypothesis rejected by a constraint"),
            ("pruned", "tab:orange", "v", "a hypothesis pruned (weight)"))):
        ev = getattr(multi, key)[seed] > 0
        ax2.scatter(t[ev], torch.full((int(ev.sum()),), -0.5 - 0.6 * k), marker=mk, color=c,
                    label=f"frames with {what}")
    ax2.set_ylim(-2.2, _capacity(multi) + 0.5)
    ax2.set_xlabel("frame")
    ax2.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return seed


def _capacity(track) -> int:
    return int(track.hyp_weight.shape[-1]) if track.hyp_weight is not None else 1
