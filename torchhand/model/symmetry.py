"""The image symmetry of a mirror-symmetric hand: two states no silhouette can tell apart.

A weak-perspective (or orthographic) camera drops depth, so a configuration and its reflection
in depth, ``S_cam = diag(1, 1, -1)``, give the same image. A reflection is not a pose, but if the
hand is symmetric under the palm's own reflection ``S_palm = diag(-1, 1, 1)`` (fingers mirrored
in pairs across the palm's centre line, with mirrored joints, limits, links and constraints),
``S_cam R S_palm`` is a proper rotation and the reflected hand is the *same* hand with its
fingers relabelled. The two states

    x = (t, q, θ, r)   and   x' = (t, q_z(π) ⊗ q ⊗ q_x(π), P θ, P r)

then project to identical silhouettes (``S_cam = -R_z(π)``, ``S_palm = -R_x(π)``), where ``P``
swaps each finger with its mirror partner and flips the sign of joints whose axis the
reflection reverses (abduction). The two-finger model is such a hand: which finger is which
cannot be seen from a silhouette, so an evaluation against labelled truth must allow for it
(the paper's two fingers differ by 2 px in length, which the estimated shape absorbs).

A hand with a thumb is not symmetric and has none (:func:`mirror_symmetry` returns None).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..synth.rotation import quat_mul

__all__ = ["MirrorSymmetry", "mirror_symmetry"]

_QZ = (0.0, 0.0, 0.0, 1.0)  # R_z(π)
_QX = (0.0, 1.0, 0.0, 0.0)  # R_x(π)


@dataclass(frozen=True)
class MirrorSymmetry:
    """The relabelling ``x -> x'`` of a mirror-symmetric hand (an involution).

    Attributes:
        fingers: (F,) mirror partner of each finger (itself for a finger on the centre line).
        index: (n,) state index each entry of ``x'`` is taken from (t, q: themselves).
        sign: (n,) sign applied after the gather (-1 for mirrored abduction angles and their
            velocities).
        keypoints: (Kp,) the keypoint each keypoint of ``x'`` is drawn where ``x``'s was:
            a finger's its partner's (the wrist itself), so ``kp[:, keypoints]`` is a
            keypoint array in the other labelling.
    """

    fingers: tuple[int, ...]
    index: Tensor
    sign: Tensor
    q: slice
    keypoints: Tensor

    def apply(self, x: Tensor) -> Tensor:
        """x (..., n) -> x' (..., n): the other labelling of the same silhouette."""
        out = x[..., self.index.to(x.device)] * self.sign.to(x)
        q = x[..., self.q]
        qz = torch.tensor(_QZ, dtype=x.dtype, device=x.device).expand_as(q)
        qx = torch.tensor(_QX, dtype=x.dtype, device=x.device).expand_as(q)
        out[..., self.q] = quat_mul(quat_mul(qz, q), qx)
        return out

    def signed_permutation(self, n: int) -> tuple[Tensor, Tensor]:
        """``(perm, sign)`` (n,) each with ``apply(x) == x[..., perm] * sign``: the relabelling
        is a signed permutation of the state, its quaternion block included (products with
        R_z(π) on the left and R_x(π) on the right permute a quaternion's entries up to
        sign), so a covariance maps by :meth:`apply_cov` exactly."""
        A = self.apply(torch.eye(n, dtype=torch.float64)).T  # column j: the image of e_j
        perm = A.abs().argmax(1)
        sign = A.gather(1, perm[:, None])[:, 0]
        if not torch.equal(A.abs().sum(1), torch.ones(n, dtype=torch.float64)):
            raise AssertionError("MirrorSymmetry: the relabelling is not a signed permutation")
        return perm, sign

    def apply_cov(self, cov: Tensor) -> Tensor:
        """cov (..., n, n) of x -> that of x' = apply(x)."""
        perm, sign = self.signed_permutation(cov.shape[-1])
        perm, sign = perm.to(cov.device), sign.to(cov)
        return cov[..., perm, :][..., :, perm] * sign[:, None] * sign


def _canonical_rows(A: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> set[tuple]:
    """Two-sided constraint rows as a set, a row and its negation being one row."""
    rows = set()
    for a, lo_k, hi_k in zip(A, lo, hi):
        nz = np.flatnonzero(np.abs(a) > 1e-12)
        if len(nz) and a[nz[0]] < 0:
            a, lo_k, hi_k = -a, -hi_k, -lo_k
        rows.add(tuple(np.round(np.concatenate([a, [lo_k, hi_k]]), 9)))
    return rows


def mirror_symmetry(model, checks: int = 16, tol: float = 1e-9) -> MirrorSymmetry | None:
    """The model's mirror relabelling, or None where the hand is not mirror-symmetric.

    The finger pairing comes from the finger bases (mirrored across the palm's centre line);
    each joint's sign from which choice mirrors that joint's motion. Then everything is checked
    numerically, so nothing is assumed about the model file: every keypoint of ``x'`` is the
    mirror of its partner in ``x`` at ``checks`` random states (float64, ``tol`` px), the links
    have equal thicknesses, and the constraint set maps onto itself.
    """
    L = model.layout
    spec = model.spec
    F = len(spec.fingers)
    dt = torch.float64
    g = torch.Generator().manual_seed(0)
    lo, hi = (v.to(dt) for v in model.joint_limits())
    r = model.rough_shape()
    x0 = torch.zeros(L.n, dtype=dt)
    x0[L.q] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=dt)
    x0[L.shape] = r
    S = torch.tensor([-1.0, 1.0, 1.0], dtype=dt)

    names = model.kinematics.keypoint_names
    kp_of = [[names.index(k) for k in f.keypoints] for f in spec.fingers]
    base = model.keypoints_3d(x0[None])[0]  # (Kp, 3) at the rough shape, all angles 0
    partner = []
    for f in range(F):
        d = torch.stack([(base[kp_of[h][0]] - S * base[kp_of[f][0]]).norm() for h in range(F)])
        h = int(d.argmin())
        if d[h] > 1e-6 or len(spec.fingers[h].joints) != len(spec.fingers[f].joints):
            return None
        partner.append(h)
    if any(partner[partner[f]] != f for f in range(F)):
        return None

    joint = {j.name: L.index(j.name) for fs in spec.fingers for j in fs.joints}
    index = torch.arange(L.n)
    sign = torch.ones(L.n, dtype=dt)
    th0, dth0 = L.theta.start, L.dtheta.start
    link_of = {j.name: j.link.name for fs in spec.fingers for j in fs.joints if j.link}
    pairs = [(joint[jf.name], joint[jh.name], f, h, jf, jh) for f, h in enumerate(partner)
             for jf, jh in zip(spec.fingers[f].joints, spec.fingers[h].joints)]
    for a, b, f, h, jf, jh in pairs:
        index[b], index[dth0 + b - th0] = a, dth0 + a - th0
        if (jf.link is None) != (jh.link is None):
            return None
        if jf.link is not None:
            if jf.link.thickness != jh.link.thickness:
                return None
            index[L.index(link_of[jh.name])] = L.index(link_of[jf.name])
    # a mirror-symmetric shape (partners' lengths averaged) for the sign tests
    x0[L.shape] = 0.5 * (x0[L.shape] + x0[index[L.shape]])
    for a, b, f, h, jf, jh in pairs:
        # the sign: which of ±θ on the partner mirrors θ on this joint
        xa = x0.clone()
        xa[a] = 0.3
        pa = S * model.keypoints_3d(xa[None])[0][kp_of[f]]
        err = []
        for s in (1.0, -1.0):
            xb = x0.clone()
            xb[b] = s * 0.3
            err.append(float((model.keypoints_3d(xb[None])[0][kp_of[h]] - pa).abs().max()))
        if min(err) > tol * float(r.abs().max()):
            return None
        s = 1.0 if err[0] <= err[1] else -1.0
        sign[b] = sign[dth0 + b - th0] = s
    kp = torch.arange(len(names))
    for f in range(F):
        kp[kp_of[f]] = torch.tensor(kp_of[partner[f]])
    sym = MirrorSymmetry(tuple(partner), index, sign, L.q, kp)

    # whole-hand check at random states inside the joint limits
    x = x0.expand(checks, -1).clone()
    x[:, L.theta] = lo + (hi - lo) * torch.rand(checks, len(lo), generator=g, dtype=dt)
    x[:, L.shape] = r * (0.9 + 0.2 * torch.rand(checks, len(r), generator=g, dtype=dt))
    own = [0] + [k for f in range(F) for k in kp_of[f]]
    p = model.keypoints_3d(x)[:, own] * S
    p2 = model.keypoints_3d(sym.apply(x))[:, kp[own]]
    if float((p - p2).abs().max()) > tol * float(r.abs().max()):
        return None
    cs = model.constraints
    M = np.zeros((L.n, L.n))  # x' = M x on everything but q
    M[np.arange(L.n), index.numpy()] = sign.numpy()
    if _canonical_rows(cs.A @ M, cs.lower, cs.upper) != _canonical_rows(cs.A, cs.lower, cs.upper):
        return None
    return sym
