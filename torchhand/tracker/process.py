"""Constant-velocity process model over a hand's layout (digest eqs. 3, 5).

Only joint angles carry velocities (top-right block ``[0; I]`` for θ; ``velocity_keep`` < 1
damps them); translation and quaternion follow random walks; shape has zero process noise (it
does not change) unless ``shape_drift_std`` allows for model error that repeats from frame to
frame.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..model.layout import ParameterLayout
from .config import TrackerConfig

__all__ = ["transition_matrix", "process_noise", "quaternion_noise", "retract_quaternion"]


def transition_matrix(layout: ParameterLayout, dtype=torch.float32, device=None,
                      velocity_keep: float = 1.0) -> Tensor:
    """(n, n) F: θ̇ ← ρ θ̇, θ ← θ + ρ θ̇ (ρ = ``velocity_keep``, 1: constant velocity),
    everything else held."""
    F = torch.eye(layout.n, dtype=dtype, device=device)
    th, dth = layout.theta, layout.dtheta
    k = velocity_keep * torch.eye(th.stop - th.start, dtype=dtype, device=device)
    F[th, dth] = k
    F[dth, dth] = k
    return F


def process_noise(layout: ParameterLayout, cfg: TrackerConfig, dtype=torch.float32,
                  device=None) -> Tensor:
    """(n, n) U without the quaternion block: white acceleration on (θ, θ̇) —
    σ_a² [[1/4, 1/2], [1/2, 1]] — a random walk on t, ``shape_drift_std²`` (zero by
    default) on each shape entry. The quaternion block depends on the current q: see
    :func:`quaternion_noise`."""
    Q = torch.zeros(layout.n, layout.n, dtype=dtype, device=device)
    idx = torch.arange(layout.n, device=device)
    Q[idx[layout.t], idx[layout.t]] = cfg.translation_std**2
    sa2 = math.radians(cfg.accel_std_deg) ** 2
    th, dth = idx[layout.theta], idx[layout.dtheta]
    Q[th, th] = 0.25 * sa2
    Q[th, dth] = 0.5 * sa2
    Q[dth, th] = 0.5 * sa2
    Q[dth, dth] = sa2
    sh = idx[layout.r.start:layout.palm.stop]  # px: not the corner cut (a fraction)
    Q[sh, sh] = cfg.shape_drift_std**2
    return Q


def quaternion_noise(q: Tensor, cfg: TrackerConfig) -> Tensor:
    """(B, 4) -> (B, 4, 4) random-walk covariance of q, split into rotation and scale.

    Rotation moves q tangentially (a small rotation δ changes q by ``½ q ⊗ (0, δ)``, of size
    ``|q| |δ| / 2``); scale moves it radially (``|q|² = s`` so ``δ|q| = |q| δs / (2 s)``).
    The rotation can turn by degrees per frame while the scale, which with the link lengths
    forms the observed size, stays almost fixed: one isotropic random walk would let the scale
    wander as much as the rotation and wash out the shape's memory.
    """
    qq = (q * q).sum(-1, keepdim=True).unsqueeze(-1)  # (B, 1, 1)
    u = q.unsqueeze(-1) / qq.sqrt()  # (B, 4, 1) unit radial direction
    radial = u @ u.mT  # (B, 4, 4)
    tangent = torch.eye(4, dtype=q.dtype, device=q.device) - radial
    rot = math.radians(cfg.rotation_std_deg)
    return qq * (0.25 * rot**2 * tangent + 0.25 * cfg.scale_std**2 * radial)


def retract_quaternion(q_prior: Tensor, q_post: Tensor) -> Tensor:
    """Bring a linear update of the unnormalised quaternion back onto its scale.

    ``|q|²`` is the weak-perspective scale. A linear (Kalman) step ``q + δ`` with ``δ`` tangent
    to ``q`` is a rotation, yet it also grows ``|q|`` to ``sqrt(|q|² + |δ|²)``: over many frames
    of rotation corrections the scale creeps up and the link lengths shrink to match (about
    0.3 % per frame at a few degrees of correction). Only the radial part of the step,
    ``δ·q/|q|``, is a change of scale; the result keeps the direction of ``q + δ`` with the norm
    ``|q| + δ·q/|q|``. It agrees with the linear step to first order, so the covariance stands.

    Args:
        q_prior: (B, 4) before the update; q_post: (B, 4) after it.
    """
    n0 = q_prior.norm(dim=-1, keepdim=True)
    radial = ((q_post - q_prior) * q_prior).sum(-1, keepdim=True) / n0
    n1 = q_post.norm(dim=-1, keepdim=True)
    return q_post * ((n0 + radial).clamp(min=1e-3 * n0) / n1.clamp(min=1e-12))
