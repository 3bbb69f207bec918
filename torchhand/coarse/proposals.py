"""Finger configurations proposed by the image's protrusions (digest §2: the fingertip
protrusions guide the coarse search).

Random joint draws rarely land a finger on a protrusion far from where the prediction has it
(four joints a finger, and one protrusion among the palm's whole outline). Here every model
finger is tried on every seen protrusion instead: from a fixed table of ``C`` joint
configurations inside the limits, the ones whose fingertip lands nearest the protrusion's tip,
with the last link along the protrusion's axis, at the current palm pose and shape.

A finger's keypoints are linear in its link lengths, ``p_k = base + Σ_{l≤k} d_l(θ) r_l`` (each
link runs along its own frame's axis), so the table stores the unit link vectors ``d_l`` in the
palm frame, found once by the model's own kinematics; a frame's proposals are then one
einsum and a projection, batched over sequences, starts, fingers and protrusions.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..features.types import HandFeatures
from ..model.hand import HandModel
from .candidates import project_to_constraints

__all__ = ["FingerProposals"]


class FingerProposals:
    """Protrusion-guided joint proposals for each finger.

    Args:
        model: the hand.
        configs: size C of the table of joint configurations per finger (uniform in the
            limits, projected onto the pose constraints).
        axis_px: weight of the axis-direction mismatch, as px of tip distance per radian.
        seed: seeds the table.
    """

    def __init__(self, model: HandModel, configs: int = 1024, axis_px: float = 20.0,
                 seed: int = 0):
        if configs < 1:
            raise ValueError(f"configs: expected >= 1, got {configs!r}")
        self.model, self.axis_px = model, axis_px
        L = model.layout
        spec = model.spec
        dt = torch.float64
        g = torch.Generator().manual_seed(seed)
        lo, hi = (v.to(dt) for v in model.joint_limits())
        th = lo + (hi - lo) * torch.rand(configs, len(lo), generator=g, dtype=dt)
        x = torch.zeros(configs, L.n, dtype=dt)
        x[:, L.q] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=dt)
        x[:, L.theta] = th
        x[:, L.shape] = model.rough_shape()
        x = project_to_constraints(model, x)
        self.theta = x[:, L.theta]  # (C, J) every finger's joints in one row of the table
        names = model.kinematics.keypoint_names
        kp = [[names.index(k) for k in f.keypoints] for f in spec.fingers]
        links = [[L.index(j.link.name) for j in f.joints if j.link] for f in spec.fingers]
        if len({len(f.joints) for f in spec.fingers}) != 1 or len({len(v) for v in links}) != 1 \
                or any(len(k) != len(v) + 1 for k, v in zip(kp, links)):
            raise ValueError("FingerProposals: expected every finger to have as many joints and "
                             "links, each link ending in a keypoint")
        self.cols = torch.tensor([[L.index(j.name) for j in f.joints] for f in spec.fingers])
        self.kp = torch.tensor(kp)  # (F, S + 1) keypoint indices: base, then each link's end
        self.links = torch.tensor(links)  # (F, S) state indices of the link lengths
        # unit link vectors: keypoints with link s of every finger of length 1, the rest 0
        zero = x.clone()
        zero[:, L.r] = 0.0
        p0 = model.keypoints_3d(zero)
        D = []
        for s in range(self.links.shape[1]):  # S evaluations, once per model
            xs = zero.clone()
            xs[:, self.links[:, s]] = 1.0
            p = model.keypoints_3d(xs) - p0  # (C, Kp, 3)
            D.append(p[:, self.kp[:, s + 1]] - p[:, self.kp[:, s]])  # (C, F, 3)
        self.D = torch.stack(D, 2).transpose(0, 1).contiguous()  # (F, C, S, 3)

    def keypoints(self, x: Tensor, last: int | None = None) -> Tensor:
        """(B, n) states -> (B, F, C, S + 1, 2) image keypoints (base, link ends) of every
        finger in every table configuration, at x's palm pose and shape; ``last``: only the
        last that many of them (the proposals need the tip and the joint before it)."""
        model = self.model
        L = model.layout
        B = x.shape[0]
        base = model.keypoints_3d(x)[:, self.kp[:, 0]]  # (B, F, 3)
        r = x[:, self.links]  # (B, F, S)
        D = self.D.to(x)
        S = D.shape[2]
        k = S + 1 if last is None else min(last, S + 1)
        # keypoint i is base + the first i link vectors: only the last k are formed
        first = S + 1 - k  # links summed into the first kept keypoint
        start = base[:, :, None] + torch.einsum("fcsk,bfs->bfck", D[:, :, :first], r[..., :first])
        steps = torch.einsum("fcsk,bfs->bfcsk", D[:, :, first:], r[..., first:]).cumsum(3)
        p = torch.cat([start[:, :, :, None], start[:, :, :, None] + steps], 3)  # (B, F, C, k, 3)
        F, C = p.shape[1:3]
        img = model.camera.project(x[:, L.t], x[:, L.q], p.reshape(B, -1, 3))
        return img.reshape(B, F, C, k, 2)

    def propose(self, x: Tensor, feats: HandFeatures, per_protrusion: int = 2
                ) -> tuple[Tensor, Tensor]:
        """Joint proposals for every finger from every seen protrusion.

        Args:
            x: (B, n) or (B, S, n) the current pose and shape of each image's hand (S
                starts per image: each gets its own proposals).
            feats: the B images' features.
            per_protrusion: configurations kept per (finger, protrusion).

        Returns:
            ``(theta (B, F, M, J_f), valid (B, F, M))``: finger f's joint angles (the
            ``self.cols[f]`` entries of the state), M = P' · per_protrusion for the first P'
            protrusion slots (up to the last one that any image fills), the best first for
            each protrusion; invalid where the protrusion slot is empty.
        """
        ftip, alpha, ok = feats.tip, feats.axis[..., 0], feats.valid
        if x.dim() == 3:  # starts: flatten, each with its image's features
            B0, S0, n = x.shape
            th, va = self.propose(x.reshape(B0 * S0, n), _Repeat(feats, S0), per_protrusion)
            return th.reshape(B0, S0, *th.shape[1:]), va.reshape(B0, S0, *va.shape[1:])
        # slots no image of the batch fills propose nothing: leave them out (features pack
        # the seen protrusions first, so usually all but two or three of the eight go)
        used = ok.any(0).nonzero()
        P_used = int(used.max()) + 1 if used.numel() else 1
        ftip, alpha, ok = ftip[:, :P_used], alpha[:, :P_used], ok[:, :P_used]
        kp = self.keypoints(x, last=2)  # (B, F, C, 2, 2)
        tip = kp[..., -1, :]
        pip = kp[..., -2, :]
        dt = x.dtype
        ftip = ftip.to(x.device, dt)  # (B, P, 2)
        alpha = alpha.to(x.device, dt)  # (B, P)
        ok = ok.to(x.device)
        d2 = (tip[:, :, None] - ftip[:, None, :, None]).pow(2).sum(-1)  # (B, F, P, C)
        mdir = tip - pip
        ma = torch.atan2(mdir[..., 1], mdir[..., 0])  # (B, F, C)
        da = torch.remainder(ma[:, :, None] - alpha[:, None, :, None] + math.pi,
                             2 * math.pi) - math.pi
        cost = torch.nan_to_num(d2 + (self.axis_px * da) ** 2, nan=math.inf)
        k = min(per_protrusion, cost.shape[-1])
        best = cost.topk(k, dim=-1, largest=False).indices  # (B, F, P, k)
        B, F, P = best.shape[:3]
        j = (self.cols - self.model.layout.theta.start).to(x.device)  # (F, J_f)
        table = self.theta.to(x)[:, j]  # (C, F, J_f)
        fi = torch.arange(F, device=x.device)[None, :, None]
        theta = table[best.reshape(B, F, P * k), fi]  # (B, F, M, J_f)
        valid = ok[:, None, :, None].expand(B, F, P, k).reshape(B, F, P * k)
        return theta, valid


class _Repeat:
    """The features a proposal needs, each image repeated S times (for S starts)."""

    def __init__(self, feats, S: int):
        self.tip = feats.tip.repeat_interleave(S, 0)
        self.axis = feats.axis.repeat_interleave(S, 0)
        self.valid = feats.valid.repeat_interleave(S, 0)
