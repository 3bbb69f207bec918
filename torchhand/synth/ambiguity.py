"""A synthetic scenario built for the mirror-depth ambiguity (digest §5, Fig. 12).

The palm is tilted back by τ about its width axis, so finger 1's first link is parallel to the
image plane — its depth turning point — at θ11 = τ. The finger approaches that angle (from
below or above, per seed), holds there nearly still, so nothing in the data tells the two
branches θ11 and 2τ − θ11 apart, then bends towards τ + Δ. Only the true branch stays inside
the bending-direction limit 0 <= θ11 <= 90: its mirror 2τ − (τ + Δ) = τ − Δ is well below 0.
Finger 1's other joints stay straight, so its whole image is mirror-symmetric; finger 2 holds
22° past its own turning point, with a bend of its own.

Frames (T = 30 by default): approach 0..hold_start, hold until ``bend_start`` (≈ 10), bend
until ``bend_end`` (≈ 16), then small motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..model.hand import HandModel
from .rotation import axis_angle_to_quat, quat_mul
from .sequences import SyntheticBatch, observe

__all__ = ["AmbiguityScenario", "ambiguity_sequences"]


@dataclass(frozen=True)
class AmbiguityScenario:
    """Settings, in degrees and frames.

    Attributes:
        tilt_deg: (lo, hi) of the palm's backward tilt τ (finger 1's turning point).
        approach_deg: distance from τ where finger 1 starts.
        bend_deg_margin: the final bend Δ keeps the mirror τ − Δ at least this far below 0.
        max_bend_deg: the largest Δ.
        hold: (hold_start, bend_start, bend_end) frames.
        roll_deg: amplitude of an in-image rotation of the hand (keeps the mirror exact).
        wobble_deg: amplitude of small rotations about the other axes (makes it approximate).
        scale: weak-perspective scale.
    """

    tilt_deg: tuple[float, float] = (22.0, 30.0)
    approach_deg: float = 8.0
    bend_deg_margin: float = 8.0
    max_bend_deg: float = 50.0
    hold: tuple[int, int, int] = (5, 10, 16)
    roll_deg: float = 10.0
    wobble_deg: float = 2.0
    scale: float = 1.0


def _ease(t: Tensor, t0: float, t1: float) -> Tensor:
    """0 before t0, 1 after t1, a cosine ramp between."""
    u = ((t - t0) / max(t1 - t0, 1e-9)).clamp(0, 1)
    return 0.5 - 0.5 * torch.cos(math.pi * u)


def ambiguity_sequences(model: HandModel, shape: Tensor, T: int, seed: int, *,
                        scenario: AmbiguityScenario = AmbiguityScenario(),
                        point_std: float = 1.0, angle_std_deg: float = 1.0,
                        rho_std: float = 1.0, dtype=torch.float64
                        ) -> tuple[SyntheticBatch, Tensor]:
    """B sequences of the scenario for a two-finger hand (``theta1j``, ``theta2j``).

    Args:
        shape: (B, S + 3) true link lengths and palm size, one row per sequence.
        T: frames (at least ``scenario.hold[2] + 1``).
        seed: seeds the motion and the noise.

    Returns:
        ``(batch, tilt (B,) radians)``.
    """
    sc = scenario
    if T <= sc.hold[2]:
        raise ValueError(f"T: expected more than {sc.hold[2]} frames for the scenario, got {T}")
    L = model.layout
    g = torch.Generator().manual_seed(seed)
    B = shape.shape[0]
    u = lambda lo, hi: lo + (hi - lo) * torch.rand(B, 1, generator=g, dtype=torch.float64)  # noqa
    d = math.radians
    t = torch.arange(T, dtype=torch.float64)[None, :]
    tau = d(1) * u(*sc.tilt_deg)  # (B, 1)
    side = torch.where(torch.rand(B, 1, generator=g, dtype=torch.float64) < 0.5, -1.0, 1.0)
    lo_delta = tau + d(sc.bend_deg_margin)
    delta = lo_delta + (d(sc.max_bend_deg) - lo_delta).clamp(min=0) * u(0, 1)
    h0, h1, h2 = sc.hold
    th11 = (tau + side * d(sc.approach_deg) * (1 - _ease(t, 0, h0))
            + delta * _ease(t, h1, h2) + d(2) * torch.sin(0.4 * t) * _ease(t, h2, h2 + 4))
    theta = torch.zeros(B, T, len(model.joint_names), dtype=torch.float64)
    ix = lambda name: L.index(name) - L.theta.start  # noqa: E731
    # finger 1 straight (θ12 = θ13 = 0, their limit): one rigid part, mirrored as a whole
    theta[..., ix("theta10")] = -d(1) * u(0, 3)
    theta[..., ix("theta11")] = th11
    # finger 2 holds 22° past its own turning point (well observed), within 35° of finger 1
    # on the true branch throughout; its coupling rejects the wrong branch only ~10° past τ
    theta[..., ix("theta20")] = d(1) * u(2, 15)
    theta[..., ix("theta21")] = tau + d(22) + d(2) * torch.sin(0.2 * t + 6 * u(0, 1))
    b2 = d(1) * u(15, 40) + d(5) * torch.sin(0.2 * t + 6 * u(0, 1))
    theta[..., ix("theta22")] = b2
    theta[..., ix("theta23")] = b2 + d(1) * u(-5, 5)
    dtheta = torch.gradient(theta, dim=1)[0]

    # palm tilted back by τ (about its width axis), rolled in the image, wobbling a little
    base = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64).expand(B, T, 4)
    tilt = torch.zeros(B, T, 3, dtype=torch.float64)
    tilt[..., 0] = -tau
    wob = d(sc.wobble_deg) * torch.sin(0.25 * t[..., None] + 6 * u(0, 1)[..., None]
                                       * torch.tensor([1.0, 2.0, 3.0]))
    wob[..., 0] = 0
    roll = torch.zeros(B, T, 3, dtype=torch.float64)
    roll[..., 2] = d(sc.roll_deg) * torch.sin(0.15 * t + 6 * u(0, 1))
    q = quat_mul(axis_angle_to_quat(roll), quat_mul(base, axis_angle_to_quat(tilt + wob)))
    q = q * math.sqrt(sc.scale)
    wrist = torch.tensor([160.0, 220.0], dtype=torch.float64) + 5 * torch.sin(
        0.1 * t[..., None] + 6 * u(0, 1)[..., None])

    x = torch.zeros(B, T, L.n, dtype=torch.float64)
    x[..., L.t] = wrist
    x[..., L.q] = q
    x[..., L.theta] = theta
    x[..., L.dtheta] = dtheta
    x[..., L.shape] = model.full_shape(shape.to(torch.float64))[:, None, :]
    A, upper, lower = model.constraints.tensors(x)
    ax = x.reshape(-1, L.n) @ A.T
    slack = torch.minimum(upper - ax, ax - lower).amin()
    if slack < -1e-9:  # the construction keeps every relation; say so if a model breaks it
        raise ValueError(f"model {model.name!r}: the ambiguity scenario violates its "
                         f"constraints by {-float(slack):.3g}; it is built for two_finger")
    batch = observe(model, x.to(dtype), g, point_std, angle_std_deg, rho_std)
    return batch, tau[:, 0]
