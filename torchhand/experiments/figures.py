"""Figures like the paper's Figs. 15-18: truth as a line, estimates with ±2σ bars over time."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from .paper import scale_and_std  # noqa: E402

__all__ = ["paper_figures"]


def _series(track, truth, model, seq: int, what: str):
    """(truth (T,), mean (T,), std (T,)) of one quantity of one sequence."""
    L = model.layout
    m, C, x = track.mean[seq], track.cov[seq], truth[seq]
    if what == "scale":
        s, sd = scale_and_std(m, C, model)
        return (x[:, L.q] ** 2).sum(-1), s, sd
    i = L.index(what)
    k = 180 / math.pi if L.is_angle(what) else 1.0
    return x[:, i] * k, m[:, i] * k, C[:, i, i].clamp(min=0).sqrt() * k


def paper_figures(result: dict, out_dir: str | Path, seq_per_user: int = 0) -> list[Path]:
    """Write one PNG per user (scale, θ13, r13 over time, truncated vs plain EKF) and a summary
    of r13 errors over all seeds. Returns the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model, truth = result["_model"], result["_truth"]
    tracks = result["_tracks"]
    seeds = result["settings"]["seeds"]
    users = list(result["users"])
    labels = {"scale": "scale |q|²", "theta13": "θ13 [deg]", "r13": "r13 [px]"}
    paths = []
    for u, name in enumerate(users):
        seq = u * seeds + seq_per_user
        fig, axes = plt.subplots(3, 2, figsize=(11, 8.5), sharex=True)
        for col, filt in enumerate(("truncated", "unconstrained")):
            for row, what in enumerate(("scale", "theta13", "r13")):
                ax = axes[row, col]
                tru, mu, sd = (v.detach().cpu().double() for v in
                               _series(tracks[filt], truth, model, seq, what))
                t = torch.arange(1, len(tru) + 1)
                ax.plot(t, tru, "k-", lw=1.5, label="truth")
                ax.errorbar(t, mu, yerr=2 * sd, fmt="o", ms=3, mfc="none", capsize=2, lw=0.8,
                            color="tab:blue" if filt == "truncated" else "tab:red",
                            label="estimate ±2σ")
                if row == 0:
                    ax.set_title(f"{filt} EKF")
                ax.set_ylabel(labels[what])
                ax.grid(alpha=0.3)
                if row == 2:
                    ax.set_xlabel("frame")
            axes[0, 0].legend(loc="best", fontsize=8)
        fig.suptitle(f"user {name} (true r13 = {truth[seq, 0, model.layout.index('r13')]:.0f} px), "
                     f"sequence {seq_per_user}: same rough initial shape, Table 1 constraints")
        fig.tight_layout()
        p = out_dir / f"paper_{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    i13 = model.layout.index("r13")
    for u, name in enumerate(users):
        sl = slice(u * seeds, (u + 1) * seeds)
        for filt, color in (("truncated", "tab:blue"), ("unconstrained", "tab:red")):
            tr = tracks[filt]
            med = (tr.mean[sl, :, i13] - truth[sl, :, i13]).abs().median(0).values
            axes[u].plot(range(1, len(med) + 1), med.detach().cpu(), color=color, label=filt)
        axes[u].set_title(f"user {name}: median |r13 error| over {seeds} seeds")
        axes[u].set_xlabel("frame")
        axes[u].set_ylabel("px")
        axes[u].set_yscale("log")
        axes[u].grid(alpha=0.3)
        axes[u].legend()
    fig.tight_layout()
    p = out_dir / "paper_r13_error.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
