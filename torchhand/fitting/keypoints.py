"""Keypoints as observations, and a first-frame pose from keypoints with no ground truth.

2-D landmarks (e.g. a detector's 21 MediaPipe landmarks for ``five_finger``) fill the point rows
of the observation model ``h``; its line rows stay unobserved.

First frame: the palm is rigid, so its landmarks (the wrist and every finger's base) fix an
affine map ``u = M p + t`` from the palm plane to the image. Under weak perspective
``M = s R[:2, :2]`` and ``M`` gives the scale ``s`` and the rotation ``R`` up to the sign of
the depth components (the mirror ambiguity of a single camera): two palm poses. Each, with two
presets of the joint angles, is refined by the iterated update on the first frame, and the
start whose update explains the frame best (highest likelihood) is where the filter's first
update linearises.
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
from torch import Tensor

from ..model.hand import HandModel
from ..tracker import ConstrainedEKF, TrackerConfig, initial_belief

__all__ = ["keypoint_observations", "keypoint_rows", "initial_from_keypoints", "palm_affine",
           "rotation_from_affine"]


def keypoint_observations(model: HandModel, keypoints: Tensor, visible: Tensor
                          ) -> tuple[Tensor, Tensor]:
    """``keypoints (B, T, K, 2)``, ``visible (B, T, K)`` → ``y (B, T, m)``, ``vis (B, T, C)``.

    Hidden keypoints and every line row are NaN in ``y`` and False in ``vis``.
    """
    obs = model.observation
    B, T, K, _ = keypoints.shape
    if K != obs.n_points:
        raise ValueError(f"keypoints: expected K = {obs.n_points} keypoints per frame for model "
                         f"{model.name!r} ({', '.join(model.keypoint_names[:3])}, ...), got {K}")
    visible = visible & torch.isfinite(keypoints).all(-1)
    y = keypoints.new_full((B, T, obs.m), math.nan)
    y[..., :2 * K] = torch.where(visible[..., None], keypoints, math.nan).reshape(B, T, 2 * K)
    vis = torch.zeros(B, T, obs.n_components, dtype=torch.bool, device=keypoints.device)
    vis[..., :K] = visible
    return y, vis


def keypoint_rows(model: HandModel) -> Tensor:
    """(2K,) the observation rows keypoints fill (the others stay unobserved)."""
    return torch.arange(2 * model.observation.n_points)


def _palm_points(model: HandModel, dtype) -> tuple[list[int], Tensor]:
    """Indices of the wrist and finger-base keypoints and their palm-plane (x, y) at the rough
    shape, ``(P, 2)``."""
    names = list(model.keypoint_names)
    idx = [names.index(model.spec.wrist_keypoint)] + [names.index(f.keypoints[0])
                                                      for f in model.spec.fingers]
    L = model.layout
    x = torch.zeros(1, L.n, dtype=dtype)
    x[0, L.q] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=dtype)
    x[0, L.shape] = model.rough_shape().to(dtype)
    p = model.keypoints_3d(x)[0, idx, :2]
    return idx, p


def palm_affine(model: HandModel, keypoints: Tensor, visible: Tensor) -> tuple[Tensor, Tensor]:
    """Least-squares ``u = M p + t`` from the palm landmarks of one frame.

    Args:
        keypoints: (B, K, 2); visible: (B, K).

    Returns:
        ``M (B, 2, 2)``, ``t (B, 2)``. Where fewer than three palm landmarks are seen, the
        palm faces the camera with the fingers up, at scale 1, centred on the seen keypoints.
    """
    idx, p = _palm_points(model, keypoints.dtype)
    u = keypoints[:, idx]  # (B, P, 2)
    w = (visible[:, idx] & torch.isfinite(u).all(-1)).to(keypoints.dtype)  # (B, P)
    P = torch.cat([p, torch.ones_like(p[:, :1])], -1).expand(u.shape[0], -1, -1)  # (B, P, 3)
    # weighted normal equations, 3 x 3 per sequence (a batched LU: the same bits whatever
    # the batch); too few or collinear landmarks fail the solve and take the fallback
    Pw = P * w[..., None]
    sol, info = torch.linalg.solve_ex(Pw.mT @ P, Pw.mT @ torch.nan_to_num(u))  # (B, 3, 2)
    M, t = sol[:, :2].mT, sol[:, 2]
    ok = (w.sum(-1) >= 3) & (info == 0) & torch.isfinite(sol).flatten(1).all(-1)
    seen = visible & torch.isfinite(keypoints).all(-1)
    cen = (torch.nan_to_num(keypoints) * seen[..., None]).sum(1) / seen.sum(1).clamp(min=1)[:, None]
    M0 = torch.tensor([[1.0, 0.0], [0.0, -1.0]], dtype=M.dtype).expand_as(M)
    return torch.where(ok[:, None, None], M, M0), torch.where(ok[:, None], t, cen)


def rotation_from_affine(M: Tensor) -> tuple[Tensor, Tensor]:
    """Scale and the two rotations of a weak-perspective ``M = s R[:2, :2]``.

    With columns ``a, b`` of M and unknown depth parts ``c1, c2``: ``|a|² + c1² = |b|² + c2² =
    s²`` and ``a·b + c1 c2 = 0`` give ``s² = (p + q + sqrt((p - q)² + 4 r²)) / 2``
    (``p = |a|², q = |b|², r = a·b``); ``(c1, c2)`` and ``(-c1, -c2)`` are the two mirror
    solutions.

    Returns:
        ``s (B,)``, ``R (B, 2, 3, 3)`` (both solutions).
    """
    a, b = M[..., 0], M[..., 1]
    p, q, r = (a * a).sum(-1), (b * b).sum(-1), (a * b).sum(-1)
    s2 = 0.5 * (p + q + torch.sqrt((p - q) ** 2 + 4 * r * r))
    c1 = (s2 - p).clamp(min=0).sqrt()
    c2 = torch.where(c1 > 1e-6 * s2.sqrt(), -r / c1.clamp(min=1e-12), (s2 - q).clamp(min=0).sqrt())
    s = s2.sqrt().clamp(min=1e-9)
    Rs = []
    for sign in (1.0, -1.0):
        r1 = torch.cat([a, sign * c1[:, None]], -1) / s[:, None]
        r2 = torch.cat([b, sign * c2[:, None]], -1) / s[:, None]
        r2 = r2 - (r1 * r2).sum(-1, keepdim=True) * r1  # re-orthogonalise round-off
        r1 = r1 / r1.norm(dim=-1, keepdim=True)
        r2 = r2 / r2.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        Rs.append(torch.stack([r1, r2, torch.linalg.cross(r1, r2, dim=-1)], -1))
    return s, torch.stack(Rs, 1)


def _quat_from_matrix(R: Tensor) -> Tensor:
    """(..., 3, 3) rotation -> (..., 4) unit quaternion (w, x, y, z), w >= 0."""
    d = R.diagonal(dim1=-2, dim2=-1)
    w = (1 + d.sum(-1)).clamp(min=0).sqrt() / 2
    x = (1 + d[..., 0] - d[..., 1] - d[..., 2]).clamp(min=0).sqrt() / 2
    y = (1 - d[..., 0] + d[..., 1] - d[..., 2]).clamp(min=0).sqrt() / 2
    z = (1 - d[..., 0] - d[..., 1] + d[..., 2]).clamp(min=0).sqrt() / 2
    x = torch.copysign(x, R[..., 2, 1] - R[..., 1, 2])
    y = torch.copysign(y, R[..., 0, 2] - R[..., 2, 0])
    z = torch.copysign(z, R[..., 1, 0] - R[..., 0, 1])
    q = torch.stack([w, x, y, z], -1)
    return q / q.norm(dim=-1, keepdim=True)


ANGLE_PRESETS = (0.15, 0.5)  # joint angles as fractions of their range: nearly straight, half bent


def initial_from_keypoints(model: HandModel, keypoints: Tensor, visible: Tensor, y0: Tensor,
                           vis0: Tensor, config: TrackerConfig, iterations: int = 6
                           ) -> tuple[Tensor, Tensor, Tensor]:
    """The belief before the first frame and where its update should linearise.

    Args:
        keypoints: (B, K, 2), visible: (B, K) the first frame's keypoints.
        y0: (B, m), vis0: (B, C) the first frame as observations.
        config: the filter's settings (initial stds, noise).
        iterations: Gauss-Newton iterations of each start's trial update.

    Returns:
        ``mean0 (B, n)``, ``cov0 (B, n, n)``, ``start0 (B, n)``.
    """
    L = model.layout
    dtype = keypoints.dtype
    B = keypoints.shape[0]
    M, t = palm_affine(model, keypoints, visible)
    s, R = rotation_from_affine(M)  # (B,), (B, 2, 3, 3)
    q = _quat_from_matrix(R) * s.sqrt()[:, None, None]  # |q|² = s
    lo, hi = (v.to(dtype) for v in model.joint_limits())
    S = 2 * len(ANGLE_PRESETS)
    pose = torch.zeros(B, S, L.pose.stop - L.pose.start, dtype=dtype)
    pose[..., L.t] = t[:, None]
    pose[..., L.q] = q.repeat_interleave(len(ANGLE_PRESETS), 1)
    frac = torch.tensor(ANGLE_PRESETS, dtype=dtype).repeat(2)  # (S,)
    pose[..., L.theta] = lo + frac[:, None] * (hi - lo)
    shape = model.rough_shape().to(dtype)
    mean, cov = initial_belief(model, pose.reshape(B * S, -1), shape, config)
    trial = ConstrainedEKF(model, replace(config, iterations=max(iterations, config.iterations)),
                           keypoint_rows(model))
    rep = lambda v: v.unsqueeze(1).expand(B, S, *v.shape[1:]).reshape(B * S, *v.shape[1:])  # noqa: E731
    post, _, ll = trial.correct(mean, cov, rep(y0), rep(vis0))
    best = torch.nan_to_num(ll.reshape(B, S), nan=-math.inf).argmax(1)  # (B,)
    ar = torch.arange(B)
    pick = lambda v: v.reshape(B, S, *v.shape[1:])[ar, best]  # noqa: E731
    return pick(mean), pick(cov), pick(post)
