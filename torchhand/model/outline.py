"""Points on the model's image outline, with their Jacobians: the model side of a contour
observation (each point should lie on the observed silhouette's boundary).

The parts are those of the renderer (:mod:`torchhand.render.primitives`): every finger link a
capsule (radius ``thickness/2`` times the image scale), the palm a box. Samples:

- each capsule's two sides at ``side_fractions`` of its length, ``a + f (b - a) ± r n̂``;
- the end cap of every finger's last link at ``cap_angles`` from its axis;
- points along the palm box's 12 edges (24 with its corners cut, :mod:`.palm`) at
  ``box_fractions``, of which only those on the projected palm's outline count.

A sample counts (``visible``) only where it is on the outline of the whole hand: not inside
another part (a finger over the palm, two fingers crossing), and for the palm on its hexagon.
Jacobians are analytic, from the keypoints' (``Kinematics`` + ``Camera``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .hand import HandModel
from .palm import slab_normals

__all__ = ["OutlineSamples"]


def _rot90(v: Tensor) -> Tensor:
    return torch.stack([-v[..., 1], v[..., 0]], -1)


class OutlineSamples:
    """Outline sample points of a hand model.

    Args:
        model: the hand.
        side_fractions: positions along each capsule where both sides are sampled.
        cap_angles_deg: angles from the axis of the tip cap samples.
        box_fractions: positions along each palm box edge.
        other_finger_margin: px; a sample closer than this to another finger's capsule is not
            used.
    """

    def __init__(self, model: HandModel, side_fractions=(0.2, 0.5, 0.8),
                 cap_angles_deg=(-50.0, 0.0, 50.0), box_fractions=(0.25, 0.5, 0.75),
                 other_finger_margin: float = 3.0):
        self.model = model
        lk = model.links
        self.start, self.end, self.finger, self.is_last = lk.start, lk.end, lk.finger, lk.is_last
        self.half_thick = 0.5 * lk.thickness
        self.other_finger_margin = other_finger_margin
        S = lk.S
        fr = torch.tensor(side_fractions, dtype=torch.float64)
        # side samples: (capsule, fraction, side ±1)
        cs, ff, sd = torch.meshgrid(torch.arange(S), torch.arange(len(fr)), torch.tensor([-1, 1]),
                                    indexing="ij")
        self.side_capsule, self.side_f, self.side_sign = cs.reshape(-1), fr[ff.reshape(-1)], \
            sd.reshape(-1).to(torch.float64)
        caps = torch.nonzero(self.is_last)[:, 0]
        ang = torch.tensor(cap_angles_deg, dtype=torch.float64) * (math.pi / 180)
        cc, aa = torch.meshgrid(caps, torch.arange(len(ang)), indexing="ij")
        self.cap_capsule, self.cap_angle = cc.reshape(-1), ang[aa.reshape(-1)]
        # points along the palm prism's edges (the box's 12, or 24 with its corners cut), in
        # palm-box units; where the cut is the state rc, a + rc b
        solid = model.palm_solid
        bf = torch.tensor(box_fractions, dtype=torch.float64)[None, :, None]  # (1, F, 1)

        def along(e):  # (E, 2, 3) -> (E · F, 3)
            return (e[:, None, 0] + bf * (e[:, None, 1] - e[:, None, 0])).reshape(-1, 3)

        if not model.estimates_corner:
            self.box_coef, self.box_coef_rc = along(solid.edges), None  # (Q, 3)
        else:
            self.box_coef, self.box_coef_rc = (along(v) for v in solid.edge_terms)
        self.K = len(self.side_capsule) + len(self.cap_capsule) + len(self.box_coef)
        # the palm's samples come last
        self.palm_samples = slice(len(self.side_capsule) + len(self.cap_capsule), self.K)

    # ------------------------------------------------------------------------------------
    def points_and_jacobian(self, x: Tensor, finger_scale: Tensor | None = None,
                            thickness: bool = False, link_factor: Tensor | None = None,
                            overhang: bool = False) -> tuple[Tensor, ...]:
        """``(p (B, K, 2), dp_dx (B, K, 2, n), visible (B, K))`` at states ``x`` (B, n);
        ``finger_scale`` (B,): each hand's finger radii as a multiple of the model's (None: 1);
        ``link_factor`` (B, S): each link's radius besides, as a multiple of the model file's
        (a tapered finger, :meth:`~torchhand.model.hand.HandModel.finger_taper`; None: 1).
        With ``thickness``, also ``dp_df`` (B, K, 2): the samples' derivative with respect to
        the fingers' thickness as a multiple of the model file's (zero on the palm). With
        ``overhang`` (and ``thickness``), after it ``dp_do`` (B, K, 2): their derivative with
        respect to how far each fingertip reaches past its last joint, in units of the tip's
        radius (1 is the capsule's half sphere): the tip caps stretched along their bones, as
        seen (foreshortened); zero off the tip caps.
        """
        model = self.model
        L = model.layout
        cam = model.camera
        dt, dev = x.dtype, x.device
        B, n = x.shape
        t, q = x[:, L.t], x[:, L.q]
        pk_, dpk = model.kinematics.points_and_jacobian(x)
        # (the magnification only where it is not 1 everywhere)
        u, du, *mag = cam.project_jacobian(t, q, pk_, dpk, L.t, L.q,
                                           magnification=cam.is_perspective)
        st, en = self.start.to(dev), self.end.to(dev)
        a, b = u[:, st], u[:, en]  # (B, S, 2)
        da, db = du[:, st], du[:, en]  # (B, S, 2, n)
        d = b - a
        ell = d.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        dh = d / ell  # (B, S, 2)
        nh = _rot90(dh)
        proj = torch.eye(2, dtype=dt, device=dev) - dh[..., :, None] * dh[..., None, :]
        ddh = (proj @ (db - da)) / ell[..., None]  # (B, S, 2, n)
        dnh = torch.stack([-ddh[..., 1, :], ddh[..., 0, :]], -2)
        # radius: thickness/2 times the image scale (|q|², or fixed for orthographic)
        ht = self.half_thick.to(dt).to(dev).expand(B, -1)  # (B, S)
        if link_factor is not None:
            ht = ht * link_factor.to(dt).to(dev)
        ht_file = ht  # the file's radii (tapered): what dp_df scales
        if finger_scale is not None:
            ht = ht * finger_scale.to(dt).to(dev)[:, None]
        s_img = cam.image_scale(q)[:, None]
        dr = torch.zeros(B, ht.shape[1], n, dtype=dt, device=dev)
        if cam.kind != "orthographic":  # ∂|q|²/∂q = 2q
            dr[..., L.q] = ht[..., None] * 2 * q[:, None, :]
        if cam.is_perspective:  # times the capsule ends' mean magnification, as the renderer
            g, dg = mag
            gm, dgm = 0.5 * (g[:, st] + g[:, en]), 0.5 * (dg[:, st] + dg[:, en])
            dr = dr * gm[..., None] + (ht * s_img)[..., None] * dgm
            s_img = s_img * gm
        r = ht * s_img  # (B, S)
        # sides
        c, f, sg = self.side_capsule.to(dev), self.side_f.to(dt).to(dev), \
            self.side_sign.to(dt).to(dev)
        p_side = (1 - f)[:, None] * a[:, c] + f[:, None] * b[:, c] \
            + (sg[:, None] * r[:, c, None]) * nh[:, c]
        j_side = (1 - f)[:, None, None] * da[:, c] + f[:, None, None] * db[:, c] \
            + sg[:, None, None] * (nh[:, c, :, None] * dr[:, c, None, :]
                                   + r[:, c, None, None] * dnh[:, c])
        # tip caps
        cc, an = self.cap_capsule.to(dev), self.cap_angle.to(dt).to(dev)
        ca, sa = an.cos()[:, None], an.sin()[:, None]
        dirc = ca * dh[:, cc] + sa * nh[:, cc]  # (B, Kc, 2)
        p_cap = b[:, cc] + r[:, cc, None] * dirc
        ddir = ca[..., None] * ddh[:, cc] + sa[..., None] * dnh[:, cc]
        j_cap = db[:, cc] + dirc[..., None] * dr[:, cc, None, :] + r[:, cc, None, None] * ddir
        # palm box edge points: (α rw, β rh, γ rd) in the palm frame
        coef = self.box_coef.to(dt).to(dev)[None]  # (1, Q, 3), or (B, Q, 3) with rc
        dims = x[:, L.palm]  # (B, 3)
        k = model.palm_corner(x)
        if k is not None:
            coef_rc = self.box_coef_rc.to(dt).to(dev)
            coef = coef + k[:, None, None] * coef_rc
        pb = coef * dims[:, None]  # (B, Q, 3)
        dpb = torch.zeros(B, pb.shape[1], 3, n, dtype=dt, device=dev)
        pal = torch.arange(L.palm.start, L.palm.stop, device=dev)
        dpb[:, :, torch.arange(3), pal] = coef.expand(B, -1, -1)
        if k is not None:
            dpb[..., L.corner.start] = coef_rc[None] * dims[:, None]
        p_box, j_box = cam.project_jacobian(t, q, pb, dpb, L.t, L.q)
        p = torch.cat([p_side, p_cap, p_box], 1)
        J = torch.cat([j_side, j_cap, j_box], 1)
        vis = self._visible(p, a, b, r, x)
        if not thickness:
            return p, J, vis
        r0 = ht_file * s_img  # ∂r/∂f: the file's radius, (B, S)
        df = torch.cat([(sg[:, None] * r0[:, c, None]) * nh[:, c], r0[:, cc, None] * dirc,
                        torch.zeros_like(p_box)], 1)  # (B, K, 2)
        if not overhang:
            return p, J, vis, df
        # the cap as a half spheroid stretched by (1 + o) along its bone: its outline's support
        # in the sample's direction e_φ grows by r (e_φ · û)² = r c² cos² φ per unit of o,
        # c = the bone's in-plane share (a foreshortened bone's tip hardly moves)
        l3 = (pk_[:, en] - pk_[:, st]).norm(dim=-1)  # (B, S) model units
        seen = (ell[..., 0] / (l3 * s_img).clamp(min=1e-9)).clamp(max=1.0)  # (B, S)
        do = torch.cat([torch.zeros_like(p_side),
                        (r[:, cc] * seen[:, cc].square() * ca[:, 0])[..., None] * dh[:, cc],
                        torch.zeros_like(p_box)], 1)  # (B, K, 2)
        return p, J, vis, df, do

    def _visible(self, p: Tensor, a: Tensor, b: Tensor, r: Tensor, x: Tensor) -> Tensor:
        """(B, K) bool: the sample lies on the outline of the union of all parts."""
        model = self.model
        with torch.no_grad():
            B, K, _ = p.shape
            S = a.shape[1]
            # capsule distances of every sample: (B, K, S)
            d = b - a
            dd = (d * d).sum(-1).clamp(min=1e-12)
            w = p[:, :, None] - a[:, None]
            h = ((w * d[:, None]).sum(-1) / dd[:, None]).clamp(0, 1)
            dist = (w - h[..., None] * d[:, None]).norm(dim=-1) - r[:, None]
            own = torch.full((K,), -1, dtype=torch.long, device=p.device)
            ns, nc = len(self.side_capsule), len(self.cap_capsule)
            own[:ns] = self.side_capsule.to(p.device)
            own[ns:ns + nc] = self.cap_capsule.to(p.device)
            is_own = own[:, None] == torch.arange(S, device=p.device)[None]
            dist = torch.where(is_own[None], torch.inf, dist)
            # a sample near another finger could belong to either: it is not used (when two
            # fingers cross, their outlines would otherwise trade places)
            fing = self.finger.to(p.device)
            own_f = torch.where(own >= 0, fing[own.clamp(min=0)], -1)
            other = own_f[:, None] != fing[None]  # (K, S)
            margin = torch.where(other, self.other_finger_margin, -0.5)
            in_caps = (dist < margin[None]).any(-1)
            # the palm zonotope
            centre, gen = model.palm_zonotope(x)  # (B, 2), (B, G, 2)
            nrm = slab_normals(gen)
            half = 0.5 * (nrm @ gen.mT).abs().sum(-1)  # (B, G)
            slab = ((p - centre[:, None]) @ nrm.mT).abs() - half[:, None]  # (B, K, G)
            palm_sdf = slab.amax(-1)  # (B, K)
            is_box = torch.zeros(K, dtype=torch.bool, device=p.device)
            is_box[self.palm_samples] = True
            in_palm = palm_sdf < -0.5
            on_hull = palm_sdf > -0.5
            return torch.where(is_box[None], on_hull & ~in_caps, ~in_palm & ~in_caps)
