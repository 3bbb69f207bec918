"""Multiple hypotheses for the mirror-depth ambiguity (digest §5), batched with the sequences.

Every sequence holds a fixed number ``H`` of hypothesis slots in the same tensors:
``mean (B, H, n)``, ``cov (B, H, n, n)``, ``active (B, H)`` and ``log_weight (B, H)``. One frame,
for all B·H slots at once::

    predict                                   the constrained EKF's motion model
    spawn     eq. 28 per link at the prediction; the mirror (root joint reflected about the
              depth turning point, its velocity reversed, covariance reflected alike) goes
              into a free slot, or replaces a less probable hypothesis when the set is full
    correct   truncate by the constraints, then the (iterated) update; weight *= likelihood
    reject    a hypothesis with some c_k < -reject_below after its update is dropped
              (digest §5 step 5); a sequence always keeps at least its least violating one
    merge     a hypothesis within merge_distance (Mahalanobis) of a more probable one is
              absorbed by it (weights add); weights far below the best are pruned

Inactive slots carry a copy of the sequence's best hypothesis so the batched algebra stays
finite; their results are ignored. With ``H = 1`` nothing is ever spawned, rejected or merged
and a frame is exactly the constrained EKF's.

Choices the paper leaves open: a new branch takes half of its parent's weight (the two
project alike, so the data cannot prefer either until a constraint or a child link does); the
reported estimate is the most probable hypothesis; the truncation of a branch happens at its
next prediction, as for every hypothesis (the paper truncates survivors right after the
update on the branching path).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..filter.consider import carry_bias_gain
from ..model.hand import HandModel
from ..model.mirror import MirrorParts
from .config import TrackerConfig
from .constrained_ekf import ConstrainedEKF, check_run_inputs

__all__ = ["HypothesisSet", "MultiHypothesisEKF", "MultiTrack"]


@dataclass
class HypothesisSet:
    """H hypothesis slots for each of B sequences."""

    mean: Tensor  # (B, H, n)
    cov: Tensor  # (B, H, n, n)
    active: Tensor  # (B, H) bool
    log_weight: Tensor  # (B, H), normalised over the active slots; -inf where inactive
    bias_gain: Tensor | None = None
    """(B, H, n, k) or None: how each slot's estimate error depends on k observation errors
    that repeat from frame to frame (a consider covariance's sensitivity, ``M`` of
    :mod:`torchhand.filter.consider`). It follows the filter's own gains and
    never changes them; None: not tracked."""

    def replace(self, **changes) -> "HypothesisSet":
        """A copy with the given fields changed (the others, ``bias_gain`` included, kept)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_belief(cls, mean: Tensor, cov: Tensor, capacity: int) -> "HypothesisSet":
        """One active hypothesis per sequence from ``mean (B, n)``, ``cov (B, n, n)``."""
        B = mean.shape[0]
        active = torch.zeros(B, capacity, dtype=torch.bool, device=mean.device)
        active[:, 0] = True
        logw = torch.full((B, capacity), -math.inf, dtype=mean.dtype, device=mean.device)
        logw[:, 0] = 0.0
        return cls(mean.unsqueeze(1).expand(-1, capacity, -1).clone(),
                   cov.unsqueeze(1).expand(-1, capacity, -1, -1).clone(), active, logw)

    @property
    def best(self) -> Tensor:
        """(B,) slot of the most probable hypothesis."""
        return self.log_weight.argmax(1)

    @property
    def n_live(self) -> Tensor:
        """(B,) number of active hypotheses."""
        return self.active.sum(1)


@dataclass
class MultiTrack:
    """The multi-hypothesis tracker's output over T frames.

    ``mean``/``cov`` are the most probable hypothesis per frame; ``spawned`` and ``rejected``
    mark the frames where a branch was created or dropped by a constraint, so a user sees where
    the tracker was unsure. ``hyp_*`` hold every slot when the run was asked to keep them.
    """

    mean: Tensor  # (B, T, n)
    cov: Tensor  # (B, T, n, n)
    log_likelihood: Tensor  # (B, T) of the best hypothesis' observation
    n_live: Tensor  # (B, T) int
    spawned: Tensor  # (B, T) int, branches created in that frame
    rejected: Tensor  # (B, T) int, hypotheses dropped by a constraint in that frame
    pruned: Tensor  # (B, T) int, hypotheses dropped for a weight far below the best's
    hyp_mean: Tensor | None = None  # (B, T, H, n)
    hyp_std: Tensor | None = None  # (B, T, H, n)
    hyp_weight: Tensor | None = None  # (B, T, H), 0 where inactive

    @property
    def std(self) -> Tensor:
        """(B, T, n) marginal standard deviations of the reported estimate."""
        return self.cov.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt()


def _gather_slots(x: Tensor, idx: Tensor) -> Tensor:
    """x (B, H, ...) at slots idx (B, H') -> (B, H', ...)."""
    shape = idx.shape + x.shape[2:]
    return x.gather(1, idx.reshape(idx.shape + (1,) * (x.dim() - 2)).expand(shape))


class MultiHypothesisEKF:
    """The constrained EKF over a set of mirror-depth hypotheses per sequence.

    Args:
        model: the hand.
        config: tracker settings; ``hypotheses`` is the capacity H, ``ambiguity_below``,
            ``reject_below``, ``merge_distance`` and ``prune_weight`` steer the set.
        rows: the observation rows ever used (see :class:`ConstrainedEKF`), or None for all.
    """

    def __init__(self, model: HandModel, config: TrackerConfig = TrackerConfig(),
                 rows: Tensor | None = None):
        self.model, self.config = model, config
        self.ekf = ConstrainedEKF(model, config, rows)
        self.parts = MirrorParts(model)

    @property
    def capacity(self) -> int:
        return self.config.hypotheses

    # ------------------------------------------------------------------------------ spawning
    def _swap_pairs(self) -> list[tuple[list[int], list[int]]]:
        """Per pair of neighbouring fingers with as many joints: the state entries their
        swap branch exchanges (joint angles after the first flexion, and their velocities)."""
        L = self.model.layout
        fingers = self.model.spec.fingers
        out = []
        for f, g in zip(fingers[:-1], fingers[1:], strict=True):
            if len(f.joints) != len(g.joints) or len(f.joints) < 3:
                continue
            jf = [L.index(j.name) for j in f.joints[2:]]
            jg = [L.index(j.name) for j in g.joints[2:]]
            d = L.dtheta.start - L.theta.start
            out.append((jf + [i + d for i in jf], jg + [i + d for i in jg]))
        return out

    def branches(self, mean: Tensor, cov: Tensor, active: Tensor) -> dict[str, Tensor]:
        """Candidate branches of every hypothesis, ``x' = sign ⊙ x[perm] + offset``.

        Mirrors (digest §5): one per finger link flagged by eq. 28, the root joint reflected
        about the depth turning point and its velocity reversed. Swaps (``swap_within_px``
        > 0): two neighbouring fingers whose ends lie that close in the image exchange their
        distal joints — overlapping fingers are the silhouette's own correspondence
        ambiguity.

        Args:
            mean: (M, n); cov: (M, n, n); active: (M,) bool.

        Returns:
            ``perm (M, S, n)`` long, ``sign``, ``offset`` (M, S, n), ``valid`` (M, S) bool.
        """
        cfg, L = self.config, self.model.layout
        M, n = mean.shape
        dev, dt = mean.device, mean.dtype
        an = self.parts.analyse(mean)  # (M, S)
        S = self.parts.S
        th = self.parts.theta.to(dev) + L.theta.start  # (S,) state index of each root
        dth = th - L.theta.start + L.dtheta.start
        ident = torch.arange(n, device=dev)
        perm = ident.expand(M, S, n).clone()
        sign = torch.ones(M, S, n, dtype=dt, device=dev)
        offset = torch.zeros(M, S, n, dtype=dt, device=dev)
        rows = torch.arange(S, device=dev)
        sign[:, rows, th] = -1.0
        sign[:, rows, dth] = -1.0
        offset[:, rows, th] = 2 * mean[:, th] + an.delta
        # distance of the mirror from its parent in the (θ, θ̇) block: Δ = (δ, -2θ̇)
        P_tt, P_td, P_dd = cov[:, th, th], cov[:, th, dth], cov[:, dth, dth]
        d0, d1 = an.delta, -2 * mean[:, dth]
        det = (P_tt * P_dd - P_td**2).clamp(min=1e-30)
        maha2 = (P_dd * d0**2 - 2 * P_td * d0 * d1 + P_tt * d1**2) / det
        valid = an.valid & (an.ambiguity < cfg.ambiguity_below) & (maha2 > cfg.merge_distance**2)
        pairs = self._swap_pairs() if cfg.swap_within_px > 0 else []
        if pairs:
            u = an.image_points  # (M, P, 2)
            ends = self.parts._end.to(dev)
            fing = self.model.links.finger.to(dev)
            sw_perm, sw_valid = [], []
            for fi, (ia, ib) in enumerate(pairs):
                ia_t, ib_t = torch.tensor(ia, device=dev), torch.tensor(ib, device=dev)
                pm = ident.clone()
                pm[ia_t], pm[ib_t] = ib_t, ia_t
                tip_a = u[:, ends[fing == fi][-1]]
                tip_b = u[:, ends[fing == fi + 1][-1]]
                close = (tip_a - tip_b).norm(dim=-1) < cfg.swap_within_px
                idx = torch.cat([ia_t, ib_t])
                dlt = (mean[:, pm] - mean)[:, idx]  # (M, 2k)
                Ps = cov[:, idx][:, :, idx] + 1e-12 * torch.eye(len(idx), dtype=dt, device=dev)
                m2 = (dlt.unsqueeze(1) @ torch.linalg.solve(Ps, dlt.unsqueeze(-1)))[:, 0, 0]
                sw_perm.append(pm)
                sw_valid.append(close & (m2 > cfg.merge_distance**2))
            k = len(pairs)
            perm = torch.cat([perm, torch.stack(sw_perm).expand(M, k, n)], 1)
            sign = torch.cat([sign, torch.ones(M, k, n, dtype=dt, device=dev)], 1)
            offset = torch.cat([offset, torch.zeros(M, k, n, dtype=dt, device=dev)], 1)
            valid = torch.cat([valid, torch.stack(sw_valid, 1)], 1)
        valid = valid & active[:, None]
        # a branch that already violates a constraint by far would be rejected at once
        A, upper, lower = self.ekf.constraint_rows(mean)
        if A.shape[0]:
            cand = sign * mean.gather(1, perm.reshape(M, -1)).reshape(perm.shape) + offset
            proj = cand @ A.T  # (M, S', K)
            sd = ((cov @ A.T) * A.T).sum(1).clamp(min=1e-30).sqrt()  # parent's σ along a_k
            c = torch.minimum(upper - proj, proj - lower) / sd.unsqueeze(1)
            valid = valid & (c.amin(-1) >= -cfg.reject_below)
        return {"perm": perm, "sign": sign, "offset": offset, "valid": valid}

    def spawn(self, hs: HypothesisSet) -> tuple[HypothesisSet, Tensor]:
        """Branches of the predicted hypotheses into the set; returns the new set and (B,)
        the number spawned."""
        B, H, n = hs.mean.shape
        dev = hs.mean.device
        if self.parts.S == 0 or H == 1:  # with one slot a branch never outweighs its parent
            return hs, torch.zeros(B, dtype=torch.long, device=dev)
        br = self.branches(hs.mean.reshape(B * H, n), hs.cov.reshape(B * H, n, n),
                           hs.active.reshape(B * H))
        S = br["valid"].shape[1]
        # pool = existing hypotheses ∪ candidate branches; keep the H most probable, existing
        # ones first at equal weight (a branch has half its parent's weight)
        parent_w = hs.log_weight.reshape(B, H, 1).expand(B, H, S)
        branch_w = torch.where(br["valid"].reshape(B, H, S), parent_w - math.log(2.0), -math.inf)
        prio = torch.cat([torch.where(hs.active, hs.log_weight, -math.inf),
                          branch_w.reshape(B, H * S) - 1e-9], 1)  # (B, H + HS)
        top = prio.topk(H, dim=1).indices
        chosen = torch.zeros_like(prio, dtype=torch.bool).scatter_(
            1, top, torch.isfinite(prio.gather(1, top)))
        keep, new = chosen[:, :H], chosen[:, H:]  # (B, H), (B, HS)
        n_new = new.sum(1)
        # existing survivors stay in their slots; chosen branches fill the others in order
        free_order = torch.sort((~keep).to(torch.int8), dim=1, descending=True, stable=True).indices
        new_order = torch.sort(new.to(torch.int8), dim=1, descending=True, stable=True).indices
        j = torch.arange(H, device=dev).expand(B, H)
        filled = j < n_new.unsqueeze(1)  # (B, H) the j-th free slot gets the j-th branch
        src = new_order[:, :H]  # (B, H) pool index (within the branches) of the j-th branch
        slot_parent = torch.arange(H, device=dev).expand(B, H).clone()
        slot_part = torch.full((B, H), -1, dtype=torch.long, device=dev)
        tgt = torch.where(filled, free_order, torch.full_like(free_order, H))  # H = nowhere
        par_buf = torch.cat([slot_parent, slot_parent[:, :1]], 1)
        part_buf = torch.cat([slot_part, slot_part[:, :1]], 1)
        par_buf.scatter_(1, tgt, src // S)
        part_buf.scatter_(1, tgt, src % S)
        slot_parent, slot_part = par_buf[:, :H], part_buf[:, :H]
        active = keep | (slot_part >= 0)
        # inactive slots copy the best hypothesis (finite algebra, ignored results)
        slot_parent = torch.where(active, slot_parent, hs.best.unsqueeze(1).expand(B, H))
        is_b = slot_part >= 0
        mean = _gather_slots(hs.mean, slot_parent)  # (B, H, n)
        cov = _gather_slots(hs.cov, slot_parent)
        # each slot's transform: its branch's, or the identity
        flat_idx = (slot_parent * S + slot_part.clamp(min=0)).reshape(B, H)
        take = lambda t: t.reshape(B, H * S, n).gather(  # noqa: E731
            1, flat_idx[..., None].expand(B, H, n))
        ident = torch.arange(n, device=dev).expand(B, H, n)
        perm = torch.where(is_b[..., None], take(br["perm"]), ident)
        sign = torch.where(is_b[..., None], take(br["sign"]), torch.ones_like(mean))
        offset = torch.where(is_b[..., None], take(br["offset"]), torch.zeros_like(mean))
        mean = sign * mean.gather(2, perm) + offset
        cov = cov.gather(2, perm[..., :, None].expand(B, H, n, n)).gather(
            3, perm[..., None, :].expand(B, H, n, n))
        cov = cov * sign.unsqueeze(-1) * sign.unsqueeze(-2)
        # weights: a parent with c chosen children shares its weight with them equally
        children = torch.zeros(B, H, dtype=mean.dtype, device=dev).scatter_add_(
            1, slot_parent, is_b.to(mean.dtype))
        lw = hs.log_weight.gather(1, slot_parent) - torch.log1p(children.gather(1, slot_parent))
        lw = torch.where(active, lw, -math.inf)
        M = hs.bias_gain
        if M is not None:  # a branch's error is its parent's, permuted and signed like its state
            M = _gather_slots(M, slot_parent)
            M = M.gather(2, perm[..., None].expand_as(M)) * sign[..., None]
        return hs.replace(mean=mean, cov=cov, active=active, log_weight=lw, bias_gain=M), n_new

    # --------------------------------------------------------------------- reject and merge
    def reject(self, hs: HypothesisSet) -> tuple[HypothesisSet, Tensor]:
        """Drop hypotheses with some ``c_k < -reject_below``; returns the set and (B,) counts."""
        B, H, n = hs.mean.shape
        A, upper, lower = self.ekf.constraint_rows(hs.mean)
        if A.shape[0] == 0:
            return hs, torch.zeros(B, dtype=torch.long, device=hs.mean.device)
        flat, cov = hs.mean.reshape(B * H, n), hs.cov.reshape(B * H, n, n)
        proj = flat @ A.T  # (BH, K)
        s = ((cov @ A.T) * A.T).sum(1).clamp(min=0).sqrt()  # (BH, K) σ along each row
        c = (torch.minimum(upper - proj, proj - lower) / s).amin(-1).reshape(B, H)  # eq. 22
        c = torch.where(hs.active, c, -math.inf)
        bad = hs.active & (c < -self.config.reject_below)
        least = c.argmax(1, keepdim=True)  # never leave a sequence empty
        all_bad = (bad | ~hs.active).all(1, keepdim=True)
        bad = bad & ~(all_bad & (torch.arange(H, device=c.device) == least))
        active = hs.active & ~bad
        return hs.replace(active=active, log_weight=torch.where(active, hs.log_weight,
                                                                -math.inf)), bad.sum(1)

    def merge(self, hs: HypothesisSet) -> tuple[HypothesisSet, Tensor, Tensor]:
        """Absorb near-duplicates into more probable ones, prune light ones, renormalise;
        returns the set and (B,) counts merged and pruned."""
        B, H, n = hs.mean.shape
        cfg = self.config
        lw = hs.log_weight
        if H > 1:
            Lc, info = torch.linalg.cholesky_ex(hs.cov)  # (B, H, n, n)
            diff = hs.mean.unsqueeze(1) - hs.mean.unsqueeze(2)  # (B, i, j, n) = m_j - m_i
            z = torch.linalg.solve_triangular(Lc, diff.mT, upper=False)  # (B, i, n, j)
            d2 = (z * z).sum(-2)  # (B, i, j) Mahalanobis² of j under i's covariance
            idx = torch.arange(H, device=lw.device)
            heavier = (lw.unsqueeze(2) > lw.unsqueeze(1)) | (
                (lw.unsqueeze(2) == lw.unsqueeze(1)) & (idx[:, None] < idx[None, :]))
            ok = (info == 0) & hs.active  # (B, i)
            absorbs = (ok.unsqueeze(2) & hs.active.unsqueeze(1) & heavier
                       & (d2 < cfg.merge_distance**2))  # (B, i, j): i absorbs j
            gone = absorbs.any(1)  # (B, j)
            into = torch.where(absorbs, d2, math.inf).argmin(1)  # (B, j) the nearest absorber
            w = torch.exp(lw - lw.amax(1, keepdim=True))  # (B, H), 0 where inactive
            w = w.masked_fill(gone, 0.0).scatter_add(1, into, torch.where(gone, w, 0.0))
            lw = torch.log(w)
            active = hs.active & ~gone
        else:
            active = hs.active
        merged = (hs.active & ~active).sum(1)
        lw = torch.where(active, lw, -math.inf)
        top = lw.amax(1, keepdim=True)
        light = active & (lw - top < math.log(cfg.prune_weight))
        active = active & ~light
        lw = torch.where(active, lw, -math.inf)
        lw = lw - torch.logsumexp(lw, 1, keepdim=True)
        return hs.replace(active=active, log_weight=lw), merged, light.sum(1)

    # --------------------------------------------------------------------------------- frame
    def predict(self, hs: HypothesisSet) -> HypothesisSet:
        """The motion model for every slot."""
        B, H, n = hs.mean.shape
        mean, cov = self.ekf.predict(hs.mean.reshape(B * H, n), hs.cov.reshape(B * H, n, n))
        M = None if hs.bias_gain is None else self.ekf.transition(hs.bias_gain, -2)  # F M
        return hs.replace(mean=mean.reshape(B, H, n), cov=cov.reshape(B, H, n, n), bias_gain=M)

    def correct(self, hs: HypothesisSet, y: Tensor, visible: Tensor | None,
                noise_var: Tensor | None = None, start: Tensor | None = None
                ) -> tuple[HypothesisSet, dict[str, Tensor]]:
        """Spawn, truncate + update, reject, merge: the frame after the prediction.

        Args:
            hs: the predicted set.
            y: (B, m) observations; visible: (B, C) bool or None; noise_var: (B, m) per-row
                variances or None (the config's).
            start: (B, n) where the update of each sequence's most probable hypothesis first
                linearises h (e.g. a coarse match), or None (the prediction, as for the rest).

        Returns:
            ``(set, info)``: info holds (B,) counts ``spawned``, ``rejected`` (by a
            constraint), ``merged`` and ``pruned`` (by weight) and (B, H) ``log_likelihood``.
        """
        B, H, n = hs.mean.shape
        hs, spawned = self.spawn(hs)
        rep = lambda v: None if v is None else v.unsqueeze(1).expand(  # noqa: E731
            B, H, *v.shape[1:]).reshape(B * H, *v.shape[1:])
        x0 = None
        if start is not None:
            best = torch.arange(H, device=hs.mean.device)[None] == hs.best[:, None]  # (B, H)
            x0 = torch.where(best[..., None], start[:, None].to(hs.mean), hs.mean).reshape(B * H, n)
        mean, cov, ll = self.ekf.correct(hs.mean.reshape(B * H, n), hs.cov.reshape(B * H, n, n),
                                         rep(y), rep(visible), rep(noise_var), x0)
        ll = ll.reshape(B, H)
        lw = torch.where(hs.active, hs.log_weight + ll, -math.inf)
        cov = cov.reshape(B, H, n, n)
        M = None if hs.bias_gain is None else carry_bias_gain(hs.bias_gain, hs.cov, cov)
        hs = hs.replace(mean=mean.reshape(B, H, n), cov=cov, log_weight=lw, bias_gain=M)
        hs, rejected = self.reject(hs)
        hs, merged, pruned = self.merge(hs)
        return hs, {"spawned": spawned, "rejected": rejected, "merged": merged,
                    "pruned": pruned, "log_likelihood": ll}

    def step(self, hs: HypothesisSet, y: Tensor, visible: Tensor | None, predict: bool = True,
             noise_var: Tensor | None = None) -> tuple[HypothesisSet, dict[str, Tensor]]:
        """One frame for every hypothesis of every sequence: :meth:`predict` (unless
        ``predict=False``) then :meth:`correct`."""
        if predict:
            hs = self.predict(hs)
        return self.correct(hs, y, visible, noise_var)

    def run(self, y: Tensor, mean0: Tensor, cov0: Tensor, visible: Tensor | None = None,
            keep_cov: bool = True, keep_hypotheses: bool = False,
            start0: Tensor | None = None) -> MultiTrack:
        """Filter whole sequences with the hypothesis set.

        Args:
            y: (B, T, m) observations; visible: (B, T, C) bool or None.
            mean0: (B, n), cov0: (B, n, n) the belief before the first frame (one hypothesis).
            keep_cov: store the reported covariance of every frame (else its diagonal).
            keep_hypotheses: also store every slot's mean, std and weight per frame.
            start0: (B, n) where the first frame's update first linearises h (e.g. a
                multi-start search's winner), or None (``mean0``); the prior stays ``mean0``.

        Returns:
            A :class:`MultiTrack`.
        """
        dims = check_run_inputs(self.model, y, mean0, cov0, visible)
        y = y.to(mean0.dtype)
        hs = HypothesisSet.from_belief(mean0, cov0, self.capacity)
        out: dict[str, list] = {k: [] for k in ("mean", "cov", "ll", "live", "sp", "rej", "pr",
                                                "hm", "hsd", "hw")}
        for t in range(dims["T"]):
            vis = None if visible is None else visible[:, t]
            if t == 0:
                hs, info = self.correct(hs, y[:, 0], vis, None, start0)
            else:
                hs, info = self.step(hs, y[:, t], vis)
            b = hs.best
            m, c = self.ekf.reported(_gather_slots(hs.mean, b[:, None])[:, 0],
                                     _gather_slots(hs.cov, b[:, None])[:, 0])
            out["mean"].append(m)
            out["cov"].append(c if keep_cov else torch.diag_embed(c.diagonal(dim1=-2, dim2=-1)))
            out["ll"].append(info["log_likelihood"].gather(1, b[:, None])[:, 0])
            out["live"].append(hs.n_live)
            out["sp"].append(info["spawned"])
            out["rej"].append(info["rejected"])
            out["pr"].append(info["pruned"])
            if keep_hypotheses:
                out["hm"].append(hs.mean)
                out["hsd"].append(hs.cov.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt())
                out["hw"].append(torch.exp(hs.log_weight))
        st = lambda k: torch.stack(out[k], 1) if out[k] else None  # noqa: E731
        return MultiTrack(st("mean"), st("cov"), st("ll"), st("live"), st("sp"), st("rej"),
                          st("pr"), st("hm"), st("hsd"), st("hw"))
