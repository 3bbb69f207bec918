"""Quaternion helpers for synthetic motion (w, x, y, z order)."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["quat_mul", "axis_angle_to_quat"]


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of (..., 4) quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], -1)


def axis_angle_to_quat(v: Tensor) -> Tensor:
    """(..., 3) rotation vectors (radians) -> (..., 4) unit quaternions."""
    ang = v.norm(dim=-1, keepdim=True)
    half = 0.5 * ang
    safe = torch.where(ang > 1e-12, ang, torch.ones_like(ang))
    k = torch.where(ang > 1e-12, torch.sin(half) / safe, 0.5 * torch.ones_like(ang))
    return torch.cat([torch.cos(half), v * k], -1)
