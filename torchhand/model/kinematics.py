"""Batched forward kinematics through pytorch-kinematics, with per-element shape.

The model file becomes one URDF chain whose degrees of freedom are the joint angles *and* the
shape: every link length is a prismatic joint along the finger's +y, and every palm point (a
finger base, an outline corner) hangs off the palm through prismatic joints along the columns of
its linear dependence on (rw, rh, rd). So each batch element has its own lengths and palm size in
one batched pk call, and the geometric Jacobian of every point is exact for angles and shape.

Convention:
    Positions are in the palm frame (origin at the wrist), in pixels. pk's ``(L, B, 4, 4)``
    output is turned batch-first here and nowhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytorch_kinematics as pk
import torch
from torch import Tensor

from ..core.linalg import on_whole_blocks
from .layout import ParameterLayout
from .spec import PALM_DIMS, ModelSpec

__all__ = ["Kinematics"]


@dataclass(frozen=True)
class _Dof:
    state_index: int
    scale: float


def _point_matrix(point) -> tuple[np.ndarray, np.ndarray]:
    """A palm point ``(Linear, Linear, Linear)`` -> (C (3, 3) over PALM_DIMS, const (3,))."""
    C = np.zeros((3, 3))
    c = np.zeros(3)
    for axis, (coefs, const) in enumerate(point):
        c[axis] = const
        for name, v in coefs:
            C[axis, PALM_DIMS.index(name)] = v
    return C, c


def _homogeneous(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


class _AnchoredChain:
    """Positions of chosen frames of a pk chain, computed through its revolute joints alone.

    Between two revolute joints a frame's pose relative to the nearer one (its *anchor*) is a
    constant rotation and a translation affine in the prismatic DOFs (here: link lengths and
    palm dimensions). So only the revolute frames are composed, level by level, and every
    point is ``p_A + R_A (c + G q)``, with ``q`` the DOF vector. For the hand that is 8 (20)
    rotations of depth 4 instead of 37 (72) general 4×4 products: the same positions, several
    times faster, differentiable by autograd.

    Args:
        chain: the pk chain, with exact offsets and axes (see ``Kinematics._tables``).
        frames: (P,) frame indices whose positions are wanted.
    """

    def __init__(self, chain, frames: Tensor):
        so = chain._static_offsets.detach().cpu().double().numpy()
        axes = chain.axes.detach().cpu().double().numpy()
        parent = chain._direct_parent_idx.tolist()
        kind = chain.joint_type_indices.tolist()  # 0 fixed, 1 revolute, 2 prismatic
        dof = chain.joint_indices.tolist()
        J = axes.shape[0]
        # per frame: anchor node, rotation from the anchor Ra (3, 3), offset c (3,), G (3, J)
        anchor, Ra, c, G = [], [], [], []
        nodes = []  # revolute frames: (parent node, Rc, c, G, axis, dof, depth)
        # per DOF: the node whose rotation carries its axis (-1 the root) and that axis there
        dof_node, dof_axis = [-1] * J, [np.zeros(3)] * J
        for f in range(len(parent)):
            Sr, St = so[f, :3, :3], so[f, :3, 3]
            if parent[f] < 0:
                base = (-1, np.eye(3), np.zeros(3), np.zeros((3, J)))
            else:
                p = parent[f]
                base = (anchor[p], Ra[p], c[p], G[p])
            a, R0, c0, G0 = base
            if kind[f] == 1:  # a new anchor: R = R_parent Rc Rot(axis, θ)
                depth = 0 if a < 0 else nodes[a][6] + 1
                nodes.append((a, R0 @ Sr, c0 + R0 @ St, G0.copy(), axes[dof[f]], dof[f], depth))
                anchor.append(len(nodes) - 1)
                dof_node[dof[f]], dof_axis[dof[f]] = len(nodes) - 1, axes[dof[f]]
                Ra.append(np.eye(3)), c.append(np.zeros(3)), G.append(np.zeros((3, J)))
                continue
            Gf = G0.copy()
            if kind[f] == 2:  # a slide along its axis, seen from the anchor
                dof_node[dof[f]], dof_axis[dof[f]] = a, R0 @ Sr @ axes[dof[f]]
                Gf[:, dof[f]] += dof_axis[dof[f]]
            anchor.append(a), Ra.append(R0 @ Sr), c.append(c0 + R0 @ St), G.append(Gf)
        kw = dict(dtype=chain.axes.dtype, device=chain.axes.device)
        t = lambda v: torch.tensor(np.asarray(v), **kw)  # noqa: E731
        fr = frames.tolist()
        # slots: 0 the root, then the nodes level by level; a node's parent is one level up
        order = sorted(range(len(nodes)), key=lambda i: (nodes[i][6], i))
        slot = {-1: 0, **{i: k + 1 for k, i in enumerate(order)}}
        self.levels = []  # per depth: (parent's index in the level above, Rc, c, G, axis, dof)
        for d in range(max((n[6] for n in nodes), default=-1) + 1):
            ids = [i for i in order if nodes[i][6] == d]
            above = [i for i in order if nodes[i][6] == d - 1]
            par = [above.index(nodes[i][0]) if d else 0 for i in ids]
            self.levels.append((torch.tensor(par, device=kw["device"]),
                                t([nodes[i][1] for i in ids]), t([nodes[i][2] for i in ids]),
                                t([nodes[i][3] for i in ids]), _skew(t([nodes[i][4] for i in ids])),
                                torch.tensor([nodes[i][5] for i in ids], device=kw["device"])))
        self.dof_slot = torch.tensor([slot[a] for a in dof_node], device=kw["device"])  # (J,)
        self.dof_axis = t(dof_axis)  # (J, 3) in that slot's frame
        self.point_slot = torch.tensor([slot[anchor[f]] for f in fr], device=kw["device"])
        self.point_c = t([c[f] for f in fr])  # (P, 3) in the anchor's frame
        self.point_G = t([G[f] for f in fr])  # (P, 3, J)

    def positions(self, q: Tensor) -> Tensor:
        """(B, J) DOF values -> (B, P, 3) positions of the chosen frames."""
        R, p = self._nodes(q)
        return self._points(q, R, p)

    def positions_and_axes(self, q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(B, J) DOF values -> positions of the chosen frames (B, P, 3), and every DOF's
        world axis (B, J, 3) and a point on that axis (B, J, 3): a revolute DOF's pivot (for a
        prismatic one, its anchor's origin)."""
        R, p = self._nodes(q)
        axis = (R[:, self.dof_slot] @ self.dof_axis[..., None])[..., 0]  # (B, J, 3)
        return self._points(q, R, p), axis, p[:, self.dof_slot]

    def _nodes(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """The root and the revolute frames, level by level: rotations (B, slots, 3, 3) and
        origins (B, slots, 3)."""
        B = q.shape[0]
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        Rs, ps = [eye.expand(B, 1, 3, 3)], [q.new_zeros(B, 1, 3)]
        # sin and cos of every entry at once, on whole SIMD blocks: a few angles per state, so
        # a state's would otherwise round by its place in the batch
        sin_q, cos_q = on_whole_blocks(lambda a: (torch.sin(a), torch.cos(a)), q)
        for d, (par, Rc, c, G, Kx, dof) in enumerate(self.levels):
            off = c + torch.einsum("kij,bj->bki", G, q)  # (B, k, 3) in the parent's frame
            s, co = sin_q[:, dof][..., None, None], cos_q[:, dof][..., None, None]  # (B,k,1,1)
            rot = eye + s * Kx + (1 - co) * (Kx @ Kx)  # Rodrigues
            if d == 0:  # the parent is the root
                R, p = Rc @ rot, off
            else:
                Rp, pp = Rs[-1][:, par], ps[-1][:, par]
                R, p = Rp @ Rc @ rot, pp + (Rp @ off[..., None])[..., 0]
            Rs.append(R), ps.append(p)
        return torch.cat(Rs, 1), torch.cat(ps, 1)

    def _points(self, q: Tensor, R: Tensor, p: Tensor) -> Tensor:
        """The chosen frames' positions (B, P, 3) from the nodes of :meth:`_nodes`."""
        off = self.point_c + torch.einsum("pij,bj->bpi", self.point_G, q)  # (B, P, 3)
        return p[:, self.point_slot] + (R[:, self.point_slot] @ off[..., None])[..., 0]


def _skew(v: Tensor) -> Tensor:
    """(k, 3) -> (k, 3, 3) cross-product matrices."""
    z = torch.zeros_like(v[:, 0])
    return torch.stack([torch.stack([z, -v[:, 2], v[:, 1]], -1),
                        torch.stack([v[:, 2], z, -v[:, 0]], -1),
                        torch.stack([-v[:, 1], v[:, 0], z], -1)], -2)


class Kinematics:
    """Positions of the model's points, ``(B, P, 3)``, and their Jacobians w.r.t. the state.

    Points, in order: the wrist, every finger's keypoints (base, then the end of each link),
    then both ends of every palm outline edge. ``keypoint_slice`` selects the first group.
    """

    def __init__(self, spec: ModelSpec, layout: ParameterLayout):
        self.spec, self.layout = spec, layout
        parts = ['<robot name="%s"><link name="palm"/>' % spec.name]
        dofs: dict[str, _Dof] = {}
        # pk parses URDF numbers in float32; keep exact float64 copies to restore (see _tables)
        offsets: dict[str, np.ndarray] = {}
        axes: dict[str, np.ndarray] = {}
        frames: list[str] = ["palm"]
        names: list[str] = [spec.wrist_keypoint]

        def palm_point(prefix: str, point, rpy=(0.0, 0.0, 0.0)) -> str:
            """Emit a chain palm -> point (prismatic along palm-dim columns); return last link."""
            C, c = _point_matrix(point)
            parent = "palm"
            parts.append(f'<link name="{prefix}_o"/><joint name="{prefix}_o" type="fixed">'
                         f'<parent link="{parent}"/><child link="{prefix}_o"/>'
                         f'<origin xyz="{c[0]} {c[1]} {c[2]}"/></joint>')
            offsets[f"{prefix}_o"] = _homogeneous(np.eye(3), c)
            parent = f"{prefix}_o"
            for d, dim in enumerate(PALM_DIMS):
                col = C[:, d]
                norm = float(np.linalg.norm(col))
                if norm == 0:
                    continue
                jn = f"{prefix}_{dim}"
                ax = col / norm
                parts.append(f'<link name="{jn}"/><joint name="{jn}" type="prismatic">'
                             f'<parent link="{parent}"/><child link="{jn}"/>'
                             f'<axis xyz="{ax[0]} {ax[1]} {ax[2]}"/>'
                             f'<limit lower="-1e6" upper="1e6" effort="0" velocity="0"/></joint>')
                dofs[jn] = _Dof(layout.index(dim), norm)
                axes[jn] = ax
                parent = jn
            r = [math.radians(v) for v in rpy]
            parts.append(f'<link name="{prefix}"/><joint name="{prefix}_rot" type="fixed">'
                         f'<parent link="{parent}"/><child link="{prefix}"/>'
                         f'<origin xyz="0 0 0" rpy="{r[0]} {r[1]} {r[2]}"/></joint>')
            offsets[prefix] = _homogeneous(_rpy(*r), np.zeros(3))
            return prefix

        for f in spec.fingers:
            parent = palm_point(f"f{f.name}_base", f.base, f.rotation)
            frames.append(parent)
            names.append(f.keypoints[0])
            k = 1
            for jt in f.joints:
                jn = jt.name
                parts.append(f'<link name="{jn}"/><joint name="{jn}" type="revolute">'
                             f'<parent link="{parent}"/><child link="{jn}"/>'
                             f'<axis xyz="{jt.axis[0]} {jt.axis[1]} {jt.axis[2]}"/>'
                             f'<limit lower="-1e3" upper="1e3" effort="0" velocity="0"/></joint>')
                dofs[jn] = _Dof(layout.index(jn), 1.0)
                axes[jn] = np.asarray(jt.axis, dtype=float) / np.linalg.norm(jt.axis)
                parent = jn
                if jt.link is not None:
                    ln = jt.link.name
                    parts.append(f'<link name="{ln}"/><joint name="{ln}" type="prismatic">'
                                 f'<parent link="{parent}"/><child link="{ln}"/>'
                                 f'<axis xyz="0 1 0"/>'
                                 f'<limit lower="-1e6" upper="1e6" effort="0" velocity="0"/></joint>')
                    dofs[ln] = _Dof(layout.index(ln), 1.0)
                    axes[ln] = np.array([0.0, 1.0, 0.0])
                    parent = ln
                    frames.append(ln)
                    names.append(f.keypoints[k])
                    k += 1
        self.n_keypoints = len(frames)
        self.keypoint_names = tuple(names)
        for e in spec.palm.outline:
            for end, point in (("start", e.start), ("end", e.end)):
                frames.append(palm_point(f"edge_{e.name}_{end}", point))
        parts.append("</robot>")
        self.urdf = "".join(parts)
        chain = pk.build_chain_from_urdf(self.urdf)
        pk_names = chain.get_joint_parameter_names()
        M = np.zeros((len(pk_names), layout.n))  # dof = M x
        for i, jn in enumerate(pk_names):
            M[i, dofs[jn].state_index] = dofs[jn].scale
        self._M = M
        self._axes = np.stack([axes[jn] for jn in pk_names])  # (J, 3) exact
        self._offsets = offsets
        self._frame_names = frames
        self._cache: dict[tuple, tuple] = {}

    @property
    def keypoint_slice(self) -> slice:
        return slice(0, self.n_keypoints)

    @property
    def n_points(self) -> int:
        return len(self._frame_names)

    def _tables(self, like: Tensor):
        key = (like.dtype, like.device)
        if key not in self._cache:
            chain = pk.build_chain_from_urdf(self.urdf).to(dtype=like.dtype, device=like.device)
            # pk rounds URDF origins and axes to float32 before any .to(): restore exact values
            kw = dict(dtype=like.dtype, device=like.device)
            chain.axes = torch.tensor(self._axes, **kw)
            so = chain._static_offsets.clone()
            for name, T in self._offsets.items():
                so[chain.frame_to_idx[name]] = torch.tensor(T, **kw)
            chain._static_offsets = so
            fidx = torch.tensor(chain.get_frame_indices(*self._frame_names).tolist(),
                                device=like.device)
            M = torch.tensor(self._M, dtype=like.dtype, device=like.device)
            mask = chain._dof_ancestor_mask[:, fidx]  # (J, P) 1 where DOF j moves point p
            self._cache[key] = (chain, fidx, M, mask, _AnchoredChain(chain, fidx))
        return self._cache[key]

    def _pairs(self, chain, mask: Tensor, M: Tensor):
        """Index tables of the (point, DOF) pairs that move: point, DOF, state column, scale,
        is-revolute; cached per dtype/device with the chain."""
        key = ("pairs", M.dtype, M.device)
        if key not in self._cache:
            pp, jj = mask.T.nonzero(as_tuple=True)  # (Q,), (Q,)
            col_j = M.abs().argmax(1)  # (J,) the state entry of each DOF
            scale_j = M.gather(1, col_j[:, None]).squeeze(1)  # (J,)
            self._cache[key] = (pp, jj, col_j[jj], scale_j[jj], chain._dof_is_revolute[jj])
        return self._cache[key]

    def points(self, x: Tensor) -> Tensor:
        """Palm-frame positions of all points.

        Args:
            x: (B, n) states.

        Returns:
            (B, P, 3), differentiable w.r.t. ``x`` (angles and shape).
        """
        _, _, M, _, anchored = self._tables(x)
        return anchored.positions(x @ M.T)

    def points_and_joint_axes(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Positions of all points and the palm-frame axis of every joint angle, one FK call.

        Args:
            x: (B, n).

        Returns:
            ``(p (B, P, 3), origin (B, J, 3), axis (B, J, 3))``; joint ``k`` is the state's
            ``theta`` entry ``k``; ``axis`` is a unit vector. Not differentiable (geometry for
            decisions, like the ambiguity test).
        """
        _, _, M, _, anchored = self._tables(x)
        key = ("theta_dofs", x.device)
        if key not in self._cache:
            col = M.abs().argmax(1)  # (Jdof,) state entry of each DOF
            th = self.layout.theta
            dof = torch.stack([(col == th.start + k).nonzero()[0, 0]
                               for k in range(th.stop - th.start)])
            self._cache[key] = dof
        dof = self._cache[key]
        p, axis, origin = anchored.positions_and_axes(x.detach() @ M.T)  # (B, P|Jdof|Jdof, 3)
        return p, origin[:, dof], axis[:, dof]

    def points_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Positions and their geometric Jacobian w.r.t. the state.

        Args:
            x: (B, n).

        Returns:
            ``(p (B, P, 3), dp_dx (B, P, 3, n))``. For a revolute DOF j with world axis z_j at
            o_j, ``dp/dq_j = z_j × (p - o_j)``; for a prismatic one ``dp/dq_j = z_j``.
        """
        chain, _, M, mask, anchored = self._tables(x)
        pp, jj, col, scale, rev = self._pairs(chain, mask, M)
        # the revolute frames alone (the same poses as pk's general FK, several times faster)
        p, z, o = anchored.positions_and_axes(x.detach() @ M.T)  # (B, P|J|J, 3)
        # only the (point, DOF) pairs where the DOF moves the point (~1/6 of all pairs)
        zj = z[:, jj]  # (B, Q, 3)
        lever = p[:, pp] - o[:, jj]  # (B, Q, 3)
        jd = torch.where(rev[None, :, None], torch.linalg.cross(zj, lever, dim=-1), zj)
        jd = jd * scale[None, :, None]  # (B, Q, 3), in state units
        # each DOF is one state entry times a scale: scatter-add into (point, state) columns
        # (several DOFs may share an entry, e.g. rw in every finger base)
        B, P = p.shape[:2]
        n = self.layout.n
        J = p.new_zeros(B, P * n, 3).index_add_(1, pp * n + col, jd)  # (B, P*n, 3)
        J = J.view(B, P, n, 3).transpose(-1, -2)
        return p, J  # (B, P, 3, n)
