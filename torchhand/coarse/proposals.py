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

    def _relative(self, r: Tensor, k: int) -> Tensor:
        """Link lengths r (B, F, S) -> (B, F, C, k, 3): the last k keypoints (base, link ends)
        of every table configuration, less the finger's base, in the palm frame."""
        D = self.D.to(r)
        S = D.shape[2]
        # keypoint i is base + the first i link vectors: only the last k are formed
        first = S + 1 - k  # links summed into the first kept keypoint
        start = torch.einsum("fcsk,bfs->bfck", D[:, :, :first], r[..., :first])
        steps = torch.einsum("fcsk,bfs->bfcsk", D[:, :, first:], r[..., first:]).cumsum(3)
        return torch.cat([start[:, :, :, None], start[:, :, :, None] + steps], 3)

    def keypoints(self, x: Tensor, last: int | None = None) -> Tensor:
        """(B, n) states -> (B, F, C, S + 1, 2) image keypoints (base, link ends) of every
        finger in every table configuration, at x's palm pose and shape; ``last``: only the
        last that many of them (the proposals need the tip and the joint before it)."""
        model = self.model
        L = model.layout
        B = x.shape[0]
        S = self.D.shape[2]
        k = S + 1 if last is None else min(last, S + 1)
        base = model.keypoints_3d(x)[:, self.kp[:, 0]]  # (B, F, 3)
        p = base[:, :, None, None] + self._relative(x[:, self.links], k)  # (B, F, C, k, 3)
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
            ``(theta (B, F, M, J_f), valid (B, F, M))`` (``(B, S, F, M, J_f)``, ``(B, S, F,
            M)`` for starts): finger f's joint angles (the ``self.cols[f]`` entries of the
            state), M = P' · per_protrusion for the first P' protrusion slots (up to the last
            one that any image fills), the best first for each protrusion; invalid where the
            protrusion slot is empty.
        """
        ftip, alpha, ok = feats.tip, feats.axis[..., 0], feats.valid
        # slots no image of the batch fills propose nothing: leave them out (features pack
        # the seen protrusions first, so usually all but two or three of the eight go)
        used = ok.any(0).nonzero()
        P_used = int(used.max()) + 1 if used.numel() else 1
        dt, dev = x.dtype, x.device
        ftip = ftip[:, :P_used].to(dev, dt)  # (B, P, 2)
        alpha = alpha[:, :P_used].to(dev, dt)  # (B, P)
        ok = ok[:, :P_used].to(dev)
        if x.dim() == 2:
            return self._pick(self.keypoints(x, last=2), ftip, alpha, ok, per_protrusion)
        # starts: where a sequence's all have its link lengths (turns of one hand, the first
        # frame's starts) and the camera is linear, the table's keypoints are formed once
        # per sequence; the others' flattened, each with its image's features. Each
        # sequence's by its own starts alone, so its proposals do not depend on its batch.
        B0, S0, n = x.shape
        one = self._one_linear_shape(x)  # (B0,)
        if bool(one.all()):
            return self._propose_starts(x, ftip, alpha, ok, per_protrusion)
        rest = ~one
        Br = int(rest.sum())
        tr, vr = self._pick(self.keypoints(x[rest].reshape(Br * S0, n), last=2),
                            *(v[rest].repeat_interleave(S0, 0) for v in (ftip, alpha, ok)),
                            per_protrusion)
        tr, vr = tr.reshape(Br, S0, *tr.shape[1:]), vr.reshape(Br, S0, *vr.shape[1:])
        if Br == B0:
            return tr, vr
        to, vo = self._propose_starts(x[one], ftip[one], alpha[one], ok[one], per_protrusion)
        th, va = tr.new_empty((B0,) + tr.shape[1:]), vr.new_empty((B0,) + vr.shape[1:])
        th[rest], va[rest], th[one], va[one] = tr, vr, to, vo
        return th, va

    def _one_linear_shape(self, x: Tensor) -> Tensor:
        """(B,) bool: whether each sequence's starts x (B, S, n) share its link lengths, and
        the camera maps model offsets to the image linearly (not the pinhole)."""
        if self.model.camera.is_perspective:
            return torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
        r = x[:, :, self.links]
        return (r == r[:, :1]).flatten(1).all(1)

    def _propose_starts(self, x: Tensor, ftip: Tensor, alpha: Tensor, ok: Tensor, k: int
                        ) -> tuple[Tensor, Tensor]:
        """:meth:`propose` for starts x (B, S, n) of one shape per sequence under a linear
        camera: the table's keypoints relative to the finger bases are formed once per
        sequence and mapped to each start's image by its 2 × 3 camera matrix, a chunk of
        sequences at a time (the (B, S, F, C) arrays of every start at once would be
        hundreds of MB, slow to touch)."""
        model = self.model
        L = model.layout
        B0, S0, n = x.shape
        F, C = self.D.shape[:2]
        P = ftip.shape[1]
        rel = self._relative(x[:, 0, self.links], 2)  # (B0, F, C, 2, 3) pip, tip
        flat = x.reshape(B0 * S0, n)
        q = flat[:, L.q]
        A = model.camera.image_matrix(q).view(B0, S0, 1, 2, 3)
        base = model.keypoints_3d(flat)[:, self.kp[:, 0]]  # (B0 S0, F, 3)
        off = model.camera.project(flat[:, L.t], q, base).view(B0, S0, F, 1, 2)
        chunk = max(1, (1 << 21) // (S0 * F * max(P, 1) * C))
        th, va = [], []
        for b in range(0, B0, chunk):
            e = min(B0, b + chunk)
            # (b', S, F, C·2, 2): every start's pip and tip of every configuration
            img = rel[b:e, None].reshape(e - b, 1, F, C * 2, 3) @ A[b:e].mT + off[b:e]
            img = img.view((e - b) * S0, F, C, 2, 2)
            t_, v_ = self._pick(img, ftip[b:e].repeat_interleave(S0, 0),
                                alpha[b:e].repeat_interleave(S0, 0),
                                ok[b:e].repeat_interleave(S0, 0), k)
            th.append(t_.view(e - b, S0, *t_.shape[1:]))
            va.append(v_.view(e - b, S0, *v_.shape[1:]))
        return torch.cat(th), torch.cat(va)

    def _pick(self, kp: Tensor, ftip: Tensor, alpha: Tensor, ok: Tensor, per_protrusion: int
              ) -> tuple[Tensor, Tensor]:
        """The best ``per_protrusion`` table configurations per (finger, protrusion), from the
        image keypoints kp (B, F, C, k >= 2, 2) and the protrusions' tips ftip (B, P, 2), axis
        angles alpha (B, P) and validity ok (B, P)."""
        tip = kp[..., -1, :]
        pip = kp[..., -2, :]
        d2 = (tip[:, :, None] - ftip[:, None, :, None]).pow(2).sum(-1)  # (B, F, P, C)
        mdir = tip - pip
        ma = torch.atan2(mdir[..., 1], mdir[..., 0])  # (B, F, C)
        da = torch.remainder(ma[:, :, None] - alpha[:, None, :, None] + math.pi,
                             2 * math.pi) - math.pi
        cost = torch.nan_to_num(d2 + (self.axis_px * da) ** 2, nan=math.inf)
        k = min(per_protrusion, cost.shape[-1])
        best = cost.topk(k, dim=-1, largest=False).indices  # (B, F, P, k)
        B, F, P = best.shape[:3]
        j = (self.cols - self.model.layout.theta.start).to(kp.device)  # (F, J_f)
        table = self.theta.to(kp)[:, j]  # (C, F, J_f)
        fi = torch.arange(F, device=kp.device)[None, :, None]
        theta = table[best.reshape(B, F, P * k), fi]  # (B, F, M, J_f)
        valid = ok[:, None, :, None].expand(B, F, P, k).reshape(B, F, P * k)
        return theta, valid
