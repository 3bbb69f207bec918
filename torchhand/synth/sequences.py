"""Seeded synthetic sequences ``(B, T)`` with ground truth.

Joint angles follow smooth cosines that sweep each joint's full range (so the limits are
visited), then every frame is projected onto the model's pose constraints (alternating
projections). A projection is continuous but has kinks where it starts to bite, so the result is
smoothed over time with a Gaussian kernel: the constraints are convex, so an average of feasible
poses stays feasible, and the motion becomes smooth; a sweep of f cycles per frame then stops
short of a limit by about ``half_range (1 - exp(-2π²σ²f²))`` (≤ 1° for a 20° range, ~5° for a
100° one). Joints tied by a relation share one frequency and nearly one phase, so the relations
need not hold them off their limits. The palm rotates slowly about a base orientation; the
wrist drifts. Observations are ``h(x)`` plus Gaussian noise.

Convention:
    Angles in radians inside tensors, degrees in arguments named ``*_deg``; frames are the time
    unit (velocities per frame). The base orientation ``(0, 1, 0, 0)`` shows the palm to the
    camera with the fingers pointing up the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..model.hand import HandModel
from .rotation import axis_angle_to_quat, quat_mul

__all__ = ["Motion", "SyntheticBatch", "synthesize_motion", "observe", "synthesize"]


@dataclass(frozen=True)
class Motion:
    """Parameters of the synthetic motion.

    Attributes:
        cycles: (lo, hi) number of full joint sweeps over the sequence, drawn per joint.
        range_fraction: fraction of each joint range the sweep covers (1 = limit to limit).
        flexion_fraction: the flexion joints (those that carry a link) sweep from their lower
            limit over this fraction of their range (1: all of it). Full-range flexion curls a
            finger onto the palm, where a silhouette shows neither its tip nor its axis.
        rotation_deg: amplitudes of the palm's wobble about its x, y, z axes.
        rotation_cycles: (lo, hi) cycles of the wobble over the sequence.
        base_quat: base orientation (w, x, y, z), unit.
        scale: weak-perspective scale ``|q|²``.
        wrist: wrist position (px) at the start; ``wrist_drift_px`` the drift amplitude.
        smoothing_frames: std (frames) of the Gaussian that smooths the projected angles.
        coupled_phase_jitter: radians of phase spread between joints tied by a relation.
    """

    cycles: tuple[float, float] = (1.1, 2.0)
    range_fraction: float = 1.0
    flexion_fraction: float = 1.0
    rotation_deg: tuple[float, float, float] = (20.0, 25.0, 15.0)
    rotation_cycles: tuple[float, float] = (0.3, 0.8)
    base_quat: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
    scale: float = 1.0
    wrist: tuple[float, float] = (160.0, 220.0)
    wrist_drift_px: float = 10.0
    smoothing_frames: float = 2.0
    coupled_phase_jitter: float = 0.3


@dataclass
class SyntheticBatch:
    """Ground truth and observations of B sequences of T frames."""

    x: Tensor  # (B, T, n) true states
    y: Tensor  # (B, T, m) noisy observations
    y_clean: Tensor  # (B, T, m) noise-free h(x)
    visible: Tensor  # (B, T, C) bool, component visibility


def _uniform(g: torch.Generator, shape, lo: float, hi: float, dtype) -> Tensor:
    return lo + (hi - lo) * torch.rand(shape, generator=g, dtype=torch.float64).to(dtype)


def _project_pose(model: HandModel, theta: Tensor, sweeps: int = 30) -> Tensor:
    """Project joint angles (..., J) onto the model's pose rows (alternating projections)."""
    cs = model.constraints
    L = model.layout
    A = torch.tensor(cs.A[:, L.theta], dtype=theta.dtype)  # (K, J)
    pose_rows = (torch.tensor(cs.A).abs().sum(1) == torch.tensor(cs.A[:, L.theta]).abs().sum(1)) \
        & (A.abs().sum(1) > 0)
    A = A[pose_rows]
    lo = torch.tensor(cs.lower, dtype=theta.dtype)[pose_rows]
    hi = torch.tensor(cs.upper, dtype=theta.dtype)[pose_rows]
    nrm = (A * A).sum(1)  # (K,)
    for _ in range(sweeps):
        for k in range(A.shape[0]):  # sequential by nature (Kaczmarz); batched over frames
            v = theta @ A[k]
            over = (v - hi[k]).clamp(min=0) - (lo[k] - v).clamp(min=0)
            theta = theta - (over / nrm[k]).unsqueeze(-1) * A[k]
    return theta


def _coupled_groups(model: HandModel) -> list[int]:
    """Group id per joint: joints linked through pose rows with several angles share one."""
    L = model.layout
    A = model.constraints.A[:, L.theta]
    parent = list(range(A.shape[1]))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for row in A:
        nz = [int(i) for i in row.nonzero()[0]]
        for i in nz[1:]:
            parent[find(i)] = find(nz[0])
    return [find(i) for i in range(A.shape[1])]


def _smooth_time(x: Tensor, sigma: float) -> Tensor:
    """Gaussian smoothing of (B, T, D) along T with edge replication; weights sum to 1."""
    if sigma <= 0 or x.shape[1] < 2:
        return x
    r = int(math.ceil(3 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=x.dtype) / sigma) ** 2)
    k = k / k.sum()
    B, T, D = x.shape
    xp = torch.cat([x[:, :1].expand(B, r, D), x, x[:, -1:].expand(B, r, D)], 1)  # (B, T+2r, D)
    xp = xp.permute(0, 2, 1).reshape(B * D, 1, -1)
    out = torch.nn.functional.conv1d(xp, k.view(1, 1, -1))
    return out.reshape(B, D, T).permute(0, 2, 1)


def synthesize_motion(model: HandModel, shape: Tensor, T: int, generator: torch.Generator,
                      motion: Motion = Motion(), dtype=torch.float64) -> Tensor:
    """True states of B smooth sequences.

    Args:
        model: the hand.
        shape: (B, S+3) or (S+3,) link lengths and palm size (px) of each sequence's hand
            (and its palm's corner cut where the model estimates it; left out: the box).
        T: frames.
        generator: seeds everything drawn here.

    Returns:
        (B, T, n) states; velocities are the central differences of the angles.
    """
    L = model.layout
    shape = model.full_shape(shape.to(dtype))
    B = shape.shape[0] if shape.dim() == 2 else 1
    shape = shape.expand(B, -1)
    J = len(model.joint_names)
    lo, hi = (v.to(dtype) for v in model.joint_limits())
    if motion.flexion_fraction != 1.0:
        if not 0 < motion.flexion_fraction <= 1:
            raise ValueError(f"Motion.flexion_fraction: expected in (0, 1], got "
                             f"{motion.flexion_fraction!r}")
        flex = torch.tensor([j.link is not None for f in model.spec.fingers for j in f.joints])
        hi = torch.where(flex, lo + (hi - lo) * motion.flexion_fraction, hi)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * motion.range_fraction
    t = torch.arange(T, dtype=dtype)
    # Joints tied by a relation (|θ12 - θ13| <= 10, ...) sweep together, with a little phase
    # jitter, so that the projection onto the relations need not hold them off their limits.
    group = torch.tensor(_coupled_groups(model))  # (J,) group id per joint
    f = _uniform(generator, (B, 1, J), *motion.cycles, dtype)[..., group] / max(T - 1, 1)
    ph = _uniform(generator, (B, 1, J), 0, 2 * math.pi, dtype)[..., group]
    ph = ph + motion.coupled_phase_jitter * torch.randn(ph.shape, generator=generator,
                                                        dtype=torch.float64).to(dtype)
    theta = mid - half * torch.cos(2 * math.pi * f * t[None, :, None] + ph)  # (B, T, J)
    theta = _smooth_time(_project_pose(model, theta), motion.smoothing_frames)
    dtheta = torch.gradient(theta, dim=1)[0] if T > 1 else torch.zeros_like(theta)

    amp = torch.tensor(motion.rotation_deg, dtype=dtype) * (math.pi / 180)
    fr = _uniform(generator, (B, 1, 3), *motion.rotation_cycles, dtype) / max(T - 1, 1)
    phr = _uniform(generator, (B, 1, 3), 0, 2 * math.pi, dtype)
    rv = amp * torch.sin(2 * math.pi * fr * t[None, :, None] + phr)  # (B, T, 3)
    base = torch.tensor(motion.base_quat, dtype=dtype)
    q = quat_mul(base.expand(B, T, 4), axis_angle_to_quat(rv)) * math.sqrt(motion.scale)
    fw = _uniform(generator, (B, 1, 2), 0.2, 0.6, dtype) / max(T - 1, 1)
    phw = _uniform(generator, (B, 1, 2), 0, 2 * math.pi, dtype)
    wrist = torch.tensor(motion.wrist, dtype=dtype) + motion.wrist_drift_px * torch.sin(
        2 * math.pi * fw * t[None, :, None] + phw)  # (B, T, 2)

    x = torch.zeros(B, T, L.n, dtype=dtype)
    x[..., L.t] = wrist
    x[..., L.q] = q
    x[..., L.theta] = theta
    x[..., L.dtheta] = dtheta
    x[..., L.shape] = shape[:, None, :]
    return x


def observe(model: HandModel, x: Tensor, generator: torch.Generator, point_std: float,
            angle_std_deg: float, rho_std: float, drop_prob: float = 0.0) -> SyntheticBatch:
    """Noisy observations of true states.

    Args:
        x: (B, T, n) true states.
        point_std, rho_std: noise std in px; angle_std_deg: line-angle noise std in degrees.
        drop_prob: probability that a component is hidden in a frame (occlusion).

    Returns:
        A :class:`SyntheticBatch`; lines shorter than the model's ``min_line_px`` are hidden.
    """
    B, T, n = x.shape
    obs = model.observation
    flat = x.reshape(B * T, n)
    y_clean = obs(flat)
    std = obs.row_std(point_std, math.radians(angle_std_deg), rho_std, dtype=x.dtype)
    noise = torch.randn(y_clean.shape, generator=generator, dtype=torch.float64).to(x.dtype) * std
    y = obs.residual(y_clean + noise, torch.zeros_like(y_clean))  # wraps the angle rows only
    visible = obs.usable(flat)
    if drop_prob > 0:
        keep = torch.rand(visible.shape, generator=generator, dtype=torch.float64) >= drop_prob
        visible = visible & keep
    C = obs.n_components
    return SyntheticBatch(x, y.reshape(B, T, -1), y_clean.reshape(B, T, -1),
                          visible.reshape(B, T, C))


def synthesize(model: HandModel, shape: Tensor, T: int, seed: int, *, point_std: float = 1.0,
               angle_std_deg: float = 1.0, rho_std: float = 1.0, motion: Motion = Motion(),
               drop_prob: float = 0.0, dtype=torch.float64) -> SyntheticBatch:
    """Motion and observations in one call, seeded by ``seed`` (a fresh torch.Generator)."""
    g = torch.Generator().manual_seed(seed)
    x = synthesize_motion(model, shape, T, g, motion, dtype)
    return observe(model, x, g, point_std, angle_std_deg, rho_std, drop_prob)
