"""Model parts ↔ silhouette features, and the observation vector they give (digest §2, §6).

Given a reference pose (the best coarse candidate), each model finger is matched to at most one
image protrusion (greedy on the distance of tips and bases, gated), each palm side to the
image's palm line on the same side. The matched features fill the rows of ``h``:

- ``point:<tip>``: the protrusion's extreme point moved back by half its width along its axis
  (the model's tip is the centre of the finger's end cap), only where the reference pose has
  the tip at the finger's far end (a curled finger shows its knuckle, not its tip);
- ``axis:<link>``: the protrusion's centreline cut at the reference pose's joints (projected
  onto it by arc length) and fitted per segment, where a segment has enough centreline;
- ``palm:<edge>``: the palm side lines; ``point:<wrist>``: the wrist, when no forearm hides it.

Everything else stays NaN (not observed). Each row also gets its noise std.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..core import check_config_numbers
from ..core.linalg import on_whole_blocks
from ..features.lines import fit_line
from ..features.types import HandFeatures
from ..model.hand import HandModel

__all__ = ["ObservationConfig", "SilhouetteObservations", "FingerTable", "finger_scale",
           "scale_of_median"]


@dataclass(frozen=True)
class ObservationConfig:
    """Noise and gates of observations taken from silhouette features (px, degrees)."""

    tip_std: float = 2.5
    wrist_std: float = 15.0
    """the silhouette's end is only roughly the model's wrist (the palm box has thickness)."""
    axis_angle_std_deg: float = 3.0
    axis_lateral_std: float = 1.5
    """px: a fitted segment's sideways error; its angle std is at least this over half its
    length, and its ρ std adds this angle std times the segment's distance from the origin
    (ρ is measured there, so an angle error moves it by that lever)."""
    axis_rho_std: float = 2.0
    palm_angle_std_deg: float = 4.0
    palm_rho_std: float = 6.0
    use_palm_lines: bool = False
    """the silhouette's palm sides are the box's outline, which the model's mid-plane palm
    edges match only in a frontal view: off by default."""
    match_gate_px: float = 30.0
    """a finger matches a protrusion only when their tips are this close (at scale 1)."""
    min_segment_points: int = 3
    """centreline samples a segment needs for its axis to be observed."""
    joint_margin_px: float = 3.0
    """centreline samples this close to a joint are left out of both segments."""
    curl_margin_px: float = 4.0
    """the tip is observed only if no other point of the finger lies this much farther out."""
    width_offset_px: float = 1.0
    """added to a protrusion's measured width for its ratio to the model finger's: the width
    is measured between the centres of the boundary pixels, each about half a pixel inside
    the edge (on the model's own masks, at the true poses, the ratio's median is then 1.02,
    0.93 without)."""

    def __post_init__(self):
        check_config_numbers(self, skip=("use_palm_lines",))


class FingerTable:
    """Index tables of a hand model's fingers, links and observation components."""

    def __init__(self, model: HandModel):
        obs, spec, lk = model.observation, model.spec, model.links
        self.F = len(spec.fingers)
        self.n_links = torch.bincount(lk.finger, minlength=self.F)  # (F,)
        first = torch.cumsum(self.n_links, 0) - self.n_links  # each finger's first link
        pos = torch.arange(lk.S) - first[lk.finger]  # a link's place in its finger
        self.max_links = int(self.n_links.max())
        self.points = torch.full((self.F, self.max_links + 1), -1)  # base, then link ends
        self.points[:, 0] = lk.start[first]
        self.points[lk.finger, pos + 1] = lk.end
        self.tip = self.points.gather(1, self.n_links[:, None])[:, 0]  # (F,)
        self.axis_comp = torch.full((self.F, self.max_links), -1)
        self.axis_comp[lk.finger, pos] = torch.tensor([obs.component(f"axis:{n}")
                                                       for n in lk.names])
        self.wrist_comp = obs.component(f"point:{spec.wrist_keypoint}")
        self.tip_comp = torch.tensor([obs.component(f"point:{model.keypoint_names[int(t)]}")
                                      for t in self.tip])
        edges = [e.name for e in spec.palm.outline]
        self.palm_comp = torch.tensor([obs.component(f"palm:{e}") for e in edges])
        self.n_points = obs.n_points
        # (F,) each finger's mean link diameter, px at image scale 1
        self.thickness = torch.zeros(self.F, dtype=torch.float64).index_add(
            0, lk.finger, lk.thickness) / self.n_links


@dataclass
class SilhouetteObservations:
    """Observations of B frames from their features."""

    y: Tensor  # (B, m), NaN = not observed
    std: Tensor  # (B, m) noise std per row
    visible: Tensor  # (B, C) bool
    match: Tensor  # (B, F) protrusion slot of each finger, -1 = none
    width_ratio: Tensor  # (B, F) matched protrusion's width / the model finger's, NaN = none

    @staticmethod
    def build(model: HandModel, table: FingerTable, feats: HandFeatures, x_ref: Tensor,
              cfg: ObservationConfig = ObservationConfig()) -> "SilhouetteObservations":
        """Match fingers to protrusions at the reference poses ``x_ref`` (B, n) and fill ``y``.
        """
        obs = model.observation
        dt, dev = x_ref.dtype, x_ref.device
        B = x_ref.shape[0]
        C, m = obs.n_components, obs.m
        u = obs.image_points(x_ref)  # (B, P, 2)
        scale = model.camera.image_scale(x_ref[:, model.layout.q])
        f_tip = u[:, table.tip.to(dev)]  # (B, F, 2)
        valid = feats.valid.to(dev)
        tip = feats.tip.to(dev, dt)
        width = feats.width.to(dev, dt)
        axis = feats.axis.to(dev, dt)
        # --- greedy matching of fingers to protrusion slots on tip distance, gated
        d = (f_tip[:, :, None] - tip[:, None]).norm(dim=-1)  # (B, F, P)
        d = torch.where(valid[:, None] & torch.isfinite(d), d, math.inf)
        gate = (cfg.match_gate_px * scale)[:, None, None]
        d = torch.where(d <= gate, d, math.inf)
        F, P = d.shape[1:]
        match = torch.full((B, F), -1, dtype=torch.long, device=dev)
        for _ in range(min(F, P)):  # one pair per round: the globally closest left
            flat = d.reshape(B, -1)
            best, arg = flat.min(1)
            ok = torch.isfinite(best)
            fi, pi = arg // P, arg % P
            match[ok, fi[ok]] = pi[ok]
            rows = torch.arange(B, device=dev)[ok]
            d[rows, fi[ok], :] = math.inf
            d[rows, :, pi[ok]] = math.inf
        has = match >= 0  # (B, F)
        slot = match.clamp(min=0)
        y = torch.full((B, m), math.nan, dtype=dt, device=dev)
        std = torch.ones(B, m, dtype=dt, device=dev)
        vis = torch.zeros(B, C, dtype=torch.bool, device=dev)

        def take(t, idx):  # t (B, P, ...) at slot idx (B, F) -> (B, F, ...)
            return t.gather(1, idx.reshape(idx.shape + (1,) * (t.dim() - 2)).expand(
                idx.shape + t.shape[2:]))

        # --- fingertips, unless the reference pose has the finger curled back
        pts = table.points.to(dev)  # (F, Lk + 1)
        ends = u[:, pts.clamp(min=0)]  # (B, F, Lk + 1, 2)
        base = ends[:, :, 0]
        out_dir = f_tip - base
        out_dir = out_dir / out_dir.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        reach = ((ends - base[:, :, None]) * out_dir[:, :, None]).sum(-1)  # (B, F, Lk + 1)
        reach = torch.where(pts[None] >= 0, reach, -math.inf)
        tip_reach = reach.gather(2, table.n_links.to(dev)[None, :, None].expand(B, F, 1))[..., 0]
        straight = reach.amax(-1) <= tip_reach + cfg.curl_margin_px * scale[:, None]
        a = take(axis, slot)  # (B, F, 2)
        # (sin, cos, atan2 on whole SIMD blocks: a sequence's rows round the same in any batch)
        dirv = torch.stack(on_whole_blocks(lambda v: (v.cos(), v.sin()), a[..., 0]), -1)
        t_obs = take(tip, slot) - 0.5 * take(width, slot)[..., None] * dirv
        use_tip = has & straight & torch.isfinite(t_obs).all(-1)
        tc = table.tip_comp.to(dev)  # (F,)
        rows = torch.stack([2 * tc, 2 * tc + 1], -1)  # (F, 2)
        yb = y[:, rows]  # (B, F, 2)
        y[:, rows] = torch.where(use_tip[..., None], t_obs, yb)
        std[:, rows] = cfg.tip_std
        vis[:, tc] = use_tip
        # --- how thick the hand's fingers are against the model's, where a finger shows whole
        ratio = (take(width, slot) + cfg.width_offset_px) / (
            table.thickness.to(dev, dt)[None] * scale[:, None])
        width_ratio = torch.where(use_tip & torch.isfinite(ratio), ratio, math.nan)

        # --- segment axes: cut the matched centreline at the reference joints
        cl = take(feats.centreline.to(dev, dt), slot)  # (B, F, L, 2)
        cl_ok = take(feats.centreline_valid.to(dev), slot) & has[..., None]
        seg = cl[..., 1:, :] - cl[..., :-1, :]
        arc = torch.cat([torch.zeros_like(cl[..., :1, 0]),
                         torch.cumsum(torch.nan_to_num(seg.norm(dim=-1)), -1)], -1)  # (B,F,L)
        # arc position of every reference joint: its nearest centreline sample
        jd = (ends[:, :, :, None] - cl[:, :, None]).norm(dim=-1)  # (B, F, Lk+1, L)
        jd = torch.where(cl_ok[:, :, None], jd, math.inf)
        j_arc = arc.gather(2, jd.argmin(-1))  # (B, F, Lk + 1)
        j_arc[..., 0] = -math.inf  # the first link starts wherever the protrusion does
        last = (table.n_links.to(dev)[None, :, None] == torch.arange(
            table.max_links + 1, device=dev)[None, None])  # (1, F, Lk + 1) the tip column
        j_arc = torch.where(last, math.inf, j_arc)  # and the last one ends at the tip
        margin = cfg.joint_margin_px * scale[:, None, None, None]
        lo, hi = j_arc[..., :-1, None], j_arc[..., 1:, None]  # (B, F, Lk, 1)
        inside = (arc[:, :, None] > lo + margin) & (arc[:, :, None] < hi - margin) \
            & cl_ok[:, :, None]  # (B, F, Lk, L)
        w = inside.to(dt)
        alpha, rho, _ = fit_line(cl[:, :, None].expand(-1, -1, table.max_links, -1, -1), w)
        n_pts = inside.sum(-1)
        ac = table.axis_comp.to(dev)  # (F, Lk)
        ok_seg = (n_pts >= cfg.min_segment_points) & torch.isfinite(alpha) & (ac[None] >= 0) \
            & has[..., None]
        # the line's direction must agree with the finger's (base -> tip) in the reference
        ref_d = ends[:, :, 1:] - ends[:, :, :-1]
        ref_a = on_whole_blocks(torch.atan2, ref_d[..., 1], ref_d[..., 0])
        dang = torch.remainder(alpha - ref_a + math.pi, 2 * math.pi) - math.pi
        ok_seg = ok_seg & (dang.abs() < math.radians(60))
        acs = ac.clamp(min=0)
        rows_a = 2 * acs  # (F, Lk) α rows
        flat_rows = torch.stack([rows_a, rows_a + 1], -1)  # (F, Lk, 2)
        val = torch.stack([alpha, rho], -1)  # (B, F, Lk, 2)
        okb = ok_seg[..., None].expand_as(val)
        cur = y[:, flat_rows]
        y[:, flat_rows] = torch.where(okb, val, cur)
        # angle std from the segment's observed length, ρ std from its lever to the origin
        pts_in = torch.where(inside[..., None], cl[:, :, None], math.nan)  # (B, F, Lk, L, 2)
        seg_len = (arc[:, :, None] * w).amax(-1) - torch.where(inside, arc[:, :, None],
                                                                 math.inf).amin(-1)
        a_std = torch.maximum(torch.full_like(alpha, math.radians(cfg.axis_angle_std_deg)),
                              2 * cfg.axis_lateral_std / seg_len.clamp(min=1.0))
        lever = torch.nanmean(pts_in, -2).norm(dim=-1)  # (B, F, Lk)
        r_std = (cfg.axis_rho_std ** 2 + (a_std * torch.nan_to_num(lever)) ** 2).sqrt()
        sa = torch.where(ok_seg, a_std, 1.0)
        sr = torch.where(ok_seg, r_std, 1.0)
        std[:, rows_a] = torch.where(ok_seg, sa, std[:, rows_a])
        std[:, rows_a + 1] = torch.where(ok_seg, sr, std[:, rows_a + 1])
        vis_cur = vis[:, acs]
        vis[:, acs] = vis_cur | ok_seg

        # --- palm sides: the image's left/right line to the model edge on the same side
        pc = table.palm_comp.to(dev)  # (E,)
        h_ref = obs(x_ref)
        ref_lines = torch.stack([h_ref[:, 2 * pc], h_ref[:, 2 * pc + 1]], -1)  # (B, E, 2)
        img_lines = feats.palm_lines.to(dev, dt)  # (B, 2, 2)
        img_ok = feats.palm_lines_valid.to(dev)
        if pc.numel() == 2 and cfg.use_palm_lines:
            def cost(perm):
                L_ = img_lines[:, perm]
                da = torch.remainder(L_[..., 0] - ref_lines[..., 0] + math.pi,
                                     2 * math.pi) - math.pi
                dr = L_[..., 1] - ref_lines[..., 1]
                c = (da / math.radians(10)) ** 2 + (dr / 15.0) ** 2
                return torch.where(img_ok[:, perm], c, 0.0).sum(-1)
            swap = cost([1, 0]) < cost([0, 1])  # (B,)
            perm_idx = torch.where(swap[:, None], torch.tensor([1, 0], device=dev),
                                   torch.tensor([0, 1], device=dev))  # (B, 2)
            lines = img_lines.gather(1, perm_idx[..., None].expand(B, 2, 2))
            lines_ok = img_ok.gather(1, perm_idx)
            da = torch.remainder(lines[..., 0] - ref_lines[..., 0] + math.pi,
                                 2 * math.pi) - math.pi
            lines_ok = lines_ok & (da.abs() < math.radians(30))
            prow = torch.stack([2 * pc, 2 * pc + 1], -1)  # (E, 2)
            cur = y[:, prow]
            y[:, prow] = torch.where(lines_ok[..., None], lines, cur)
            std[:, 2 * pc] = math.radians(cfg.palm_angle_std_deg)
            std[:, 2 * pc + 1] = cfg.palm_rho_std
            vis[:, pc] = lines_ok

        # --- wrist, where no forearm makes it a guess
        wc = table.wrist_comp
        w_ok = feats.wrist_valid.to(dev) & ~feats.forearm.to(dev)
        wr = feats.wrist.to(dev, dt)
        y[:, 2 * wc: 2 * wc + 2] = torch.where(w_ok[:, None], wr, y[:, 2 * wc: 2 * wc + 2])
        std[:, 2 * wc: 2 * wc + 2] = cfg.wrist_std
        vis[:, wc] = w_ok
        rows_vis = obs.rows(vis)
        y = torch.where(rows_vis, y, math.nan)
        return SilhouetteObservations(y, std, vis, torch.where(has, match, -1), width_ratio)


def finger_scale(ratios: Tensor, lo: float = 0.5, hi: float = 2.0) -> Tensor:
    """How thick each sequence's fingers are against the model's, from ``ratios`` (B, N) of
    :attr:`SilhouetteObservations.width_ratio` (NaN = none): their median, clamped to
    ``[lo, hi]``; 1 where there is none. The median: a protrusion of two fingers side by side
    measures twice one finger's width, and such frames are common."""
    return scale_of_median(torch.nanmedian(ratios, dim=1).values, lo, hi)


def scale_of_median(med: Tensor, lo: float = 0.5, hi: float = 2.0) -> Tensor:
    """:func:`finger_scale` from the median width ratio ``med`` (B,) already taken (NaN:
    none seen)."""
    return torch.where(torch.isfinite(med), med.clamp(lo, hi), torch.ones_like(med))
