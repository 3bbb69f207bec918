"""Synthetic sequences: seeding, feasibility of the truth, joint sweeps, noise levels, velocities."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.testing import assert_close

import torchhand
from torchhand.synth import Motion, synthesize

F64 = torch.float64
MODELS = ("two_finger", "five_finger")


_CACHE: dict = {}


def model(name: str):
    if name not in _CACHE:
        _CACHE[name] = torchhand.load_model(name)
    return _CACHE[name]


def shapes(m, B: int) -> torch.Tensor:
    """(B, S + 3) feasible shapes: the rough shape scaled by a few percent (ranges permitting)."""
    s = m.rough_shape() * torch.linspace(0.97, 1.03, B, dtype=F64)[:, None]
    x = torch.zeros(B, m.n, dtype=F64)
    x[:, m.layout.shape] = s
    assert m.constraints.violation(x.numpy()).max() <= 1e-12
    return s


def coupled_joints(m) -> set[str]:
    """Joints that appear in a constraint row together with another parameter."""
    out = set()
    for a in m.constraints.A:
        nz = np.flatnonzero(a)
        if len(nz) > 1:
            out |= {m.layout.names[i] for i in nz}
    return out & set(m.joint_names)


# -------------------------------------------------------------------------------- seeding
@pytest.mark.parametrize("name", MODELS)
def test_same_seed_same_tensors_different_seed_different(name):
    m = model(name)
    s = shapes(m, 2)
    a = synthesize(m, s, 12, seed=7, drop_prob=0.2)
    b = synthesize(m, s, 12, seed=7, drop_prob=0.2)
    c = synthesize(m, s, 12, seed=8, drop_prob=0.2)
    for f in ("x", "y", "y_clean", "visible"):
        assert torch.equal(getattr(a, f), getattr(b, f)), f
    assert not torch.allclose(a.x, c.x)
    assert not torch.allclose(a.y, c.y)
    assert not torch.equal(a.visible, c.visible)
    # the global RNG plays no part
    torch.manual_seed(123)
    d = synthesize(m, s, 12, seed=7, drop_prob=0.2)
    assert torch.equal(d.y, a.y)


@pytest.mark.parametrize("name", MODELS)
def test_shapes_dtypes_and_clean_observation(name):
    m = model(name)
    L = m.layout
    s = shapes(m, 3)
    b = synthesize(m, s, 9, seed=1)
    C = m.observation.n_components
    assert b.x.shape == (3, 9, m.n) and b.y.shape == b.y_clean.shape == (3, 9, m.observation.m)
    assert b.visible.shape == (3, 9, C) and b.visible.dtype == torch.bool
    assert b.x.dtype == b.y.dtype == F64
    assert_close(b.x[..., L.shape], s[:, None].expand(3, 9, -1), rtol=0, atol=0)  # constant shape
    flat = b.x.reshape(-1, m.n)
    assert_close(b.y_clean.reshape(-1, m.observation.m), m.observation(flat), rtol=0, atol=1e-12)
    assert torch.equal(b.visible.reshape(-1, C), m.observation.usable(flat))
    assert_close((b.x[..., L.q] ** 2).sum(-1), torch.ones(3, 9, dtype=F64), rtol=0, atol=1e-12)
    b32 = synthesize(m, s, 9, seed=1, dtype=torch.float32)
    assert b32.x.dtype == b32.y.dtype == torch.float32
    assert_close(b32.x.double(), b.x, rtol=1e-5, atol=1e-4)


def test_motion_scale_sets_quaternion_norm():
    m = model("two_finger")
    b = synthesize(m, shapes(m, 2), 5, seed=0, motion=Motion(scale=2.25))
    assert_close((b.x[..., m.layout.q] ** 2).sum(-1), torch.full((2, 5), 2.25, dtype=F64),
                 rtol=0, atol=1e-12)


def test_drop_prob_hides_about_that_fraction():
    m = model("five_finger")
    b0 = synthesize(m, shapes(m, 4), 40, seed=3)
    b = synthesize(m, shapes(m, 4), 40, seed=3, drop_prob=0.3)
    assert not (b.visible & ~b0.visible).any()  # occlusion only ever hides more
    frac = 1 - b.visible[b0.visible].double().mean().item()
    assert abs(frac - 0.3) < 0.03  # ~12000 draws: std of the fraction ~0.004


# ------------------------------------------------------------------------------ the truth
@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("seed", [0, 1])
def test_truth_satisfies_every_constraint(name, seed):
    m = model(name)
    b = synthesize(m, shapes(m, 4), 55, seed=seed)
    v = m.constraints.violation(b.x.numpy())  # (B, T, K)
    assert v.shape == (4, 55, m.constraints.K)
    assert v.max() <= 1e-9


def _limit_gaps_deg(m, seed):
    b = synthesize(m, shapes(m, 4), 55, seed=seed)
    th = b.x[..., m.layout.theta]  # (B, T, J)
    lo, hi = m.joint_limits()
    return (torch.rad2deg(th.amin(1) - lo), torch.rad2deg(hi - th.amax(1)))  # (B, J) each


def _half_ranges_deg(m) -> torch.Tensor:
    lo, hi = m.joint_limits()
    return torch.rad2deg(0.5 * (hi - lo))


def _smoothing_gap_deg(m, slack_deg: float) -> torch.Tensor:
    """(J,) how far short of a limit the time smoothing may stop a sweep, plus ``slack_deg``."""
    mo = Motion()
    f = mo.cycles[1] / 54
    shrink = 1 - math.exp(-2 * math.pi**2 * mo.smoothing_frames**2 * f**2)
    return _half_ranges_deg(m) * shrink + slack_deg


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("seed", [0, 1])
def test_free_joints_sweep_near_both_limits(name, seed):
    """Joints in no relation with another joint come within a few degrees of both limits.

    Each sweeps its range with a cosine of at most ``Motion.cycles[1]`` cycles over T - 1
    frames; the Gaussian time smoothing (std ``smoothing_frames``) shrinks a cosine of f cycles
    per frame by the factor exp(-2π²σ²f²), so a joint may stop short of a limit by
    half_range (1 - exp(-2π²σ²f²)) (about 5° for a 100° range at 2 cycles in 55 frames) plus
    a fraction of a degree of sampling.
    """
    m = model(name)
    below, above = _limit_gaps_deg(m, seed)
    free = [j for j, nm in enumerate(m.joint_names) if nm not in coupled_joints(m)]
    assert len(free) >= 2
    bound = _smoothing_gap_deg(m, 1.0)
    assert (below[:, free] >= -1e-9).all() and (above[:, free] >= -1e-9).all()
    assert (below[:, free] <= bound[free]).all(), (below[:, free], bound[free])
    assert (above[:, free] <= bound[free]).all(), (above[:, free], bound[free])
    if name == "two_finger":  # the abductions span 20°: within a degree or two
        assert (below[:, free] < 2.0).all() and (above[:, free] < 2.0).all()


@pytest.mark.parametrize("name", MODELS)
def test_coupled_joints_sweep_near_both_limits(name):
    """Joints tied by a relation sweep together (shared frequency, phases within
    ``coupled_phase_jitter``), so they too come near both limits: within the smoothing bound of
    the free joints plus 2° for the phase spread the relations must absorb."""
    m = model(name)
    below, above = _limit_gaps_deg(m, 0)
    cj = [j for j, nm in enumerate(m.joint_names) if nm in coupled_joints(m)]
    bound = _smoothing_gap_deg(m, 3.0)
    assert (below[:, cj] <= bound[cj]).all(), (below[:, cj], bound[cj])
    assert (above[:, cj] <= bound[cj]).all(), (above[:, cj], bound[cj])


@pytest.mark.parametrize("name", MODELS)
def test_velocities_are_finite_differences_of_the_angles(name):
    m = model(name)
    L = m.layout
    b = synthesize(m, shapes(m, 3), 20, seed=5)
    th, dth = b.x[..., L.theta], b.x[..., L.dtheta]
    assert_close(dth[:, 1:-1], 0.5 * (th[:, 2:] - th[:, :-2]), rtol=0, atol=1e-14)
    assert_close(dth[:, 0], th[:, 1] - th[:, 0], rtol=0, atol=1e-14)
    assert_close(dth[:, -1], th[:, -1] - th[:, -2], rtol=0, atol=1e-14)
    # a free joint's speed is at most that of its cosine sweep: half range * 2π * cycles/(T-1)
    free = [j for j, nm in enumerate(m.joint_names) if nm not in coupled_joints(m)]
    lo, hi = m.joint_limits()
    vmax = 0.5 * (hi - lo) * 2 * math.pi * Motion().cycles[1] / 19
    assert (dth[..., free].abs() <= vmax[free] * (1 + 1e-9)).all()
    assert dth.abs().max() > math.radians(1.0)  # and the angles do move


# ---------------------------------------------------------------------------------- noise
@pytest.mark.parametrize("name", MODELS)
def test_noise_std_matches_the_request(name):
    m = model(name)
    obs = m.observation
    point_std, angle_std_deg, rho_std = 2.0, 3.0, 1.5
    b = synthesize(m, shapes(m, 4), 55, seed=9, point_std=point_std,
                   angle_std_deg=angle_std_deg, rho_std=rho_std)
    e = obs.residual(b.y.reshape(-1, obs.m), b.y_clean.reshape(-1, obs.m))  # α wrapped
    pts = torch.arange(obs.m) < 2 * obs.n_points
    ang = obs.angle_rows
    rho = ~pts & ~ang
    for rows, want in ((pts, point_std), (ang, math.radians(angle_std_deg)), (rho, rho_std)):
        r = e[:, rows]
        assert abs(r.std().item() / want - 1) < 0.1, (r.std().item(), want)
        assert abs(r.mean().item()) < 4 * want / math.sqrt(r.numel())
    # observed angles are wrapped into (-π, π]
    ya = b.y.reshape(-1, obs.m)[:, ang]
    assert (ya > -math.pi).all() and (ya <= math.pi).all()


def test_zero_noise_gives_clean_observations():
    m = model("two_finger")
    b = synthesize(m, shapes(m, 2), 6, seed=0, point_std=0.0, angle_std_deg=0.0, rho_std=0.0)
    assert_close(b.y, b.y_clean, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_flexion_fraction_keeps_the_fingers_near_straight(name):
    """Flexion joints (those carrying a link) stay in [lo, lo + f (hi - lo)] and reach most of
    it; abductions keep their full sweep; a fraction outside (0, 1] is refused."""
    from torchhand.synth import synthesize_motion
    m = model(name)
    L = m.layout
    lo, hi = m.joint_limits()
    flex = torch.tensor([j.link is not None for f in m.spec.fingers for j in f.joints])
    f = 1 / 3
    x = synthesize_motion(m, shapes(m, 16), 55, torch.Generator().manual_seed(0),
                          Motion(flexion_fraction=f))
    th = x[..., L.theta]
    top = lo + f * (hi - lo)
    assert (th[..., flex] >= lo[flex] - 1e-9).all() and (th[..., flex] <= top[flex] + 1e-9).all()
    reach = (th[..., flex].amax((0, 1)) - lo[flex]) / (top[flex] - lo[flex])
    assert (reach > 0.8).all(), reach
    full = synthesize_motion(m, shapes(m, 16), 55, torch.Generator().manual_seed(0), Motion())
    torch.testing.assert_close(th[..., ~flex], full[..., L.theta][..., ~flex], rtol=0,
                               atol=1e-12)  # the same draws: abductions as before
    with pytest.raises(ValueError, match="flexion_fraction"):
        synthesize_motion(m, shapes(m, 2), 5, torch.Generator(), Motion(flexion_fraction=0.0))


def test_a_synthetic_data_set_through_a_pinhole(tmp_path):
    """``focal_px``: keypoints and masks seen through the pinhole (principal point the image's
    centre); the same hands as without it, so the masks and keypoints differ only by it."""
    from torchhand.model import Camera
    from torchhand.synth.dataset import SynthSettings, write_synthetic_dataset

    kw = dict(sequences=2, frames=3, masks=True, size=(120, 160), keypoint_noise_px=0.0)
    weak = write_synthetic_dataset(tmp_path / "weak", SynthSettings(**kw))
    pin = write_synthetic_dataset(tmp_path / "pin", SynthSettings(**kw, focal_px=150.0))
    m = torchhand.load_model("two_finger")
    cam = m.with_camera(Camera("perspective", focal_px=150.0, principal_point=(79.5, 59.5)))
    for a, b in zip(weak, pin):
        a, b = np.load(a), np.load(b)
        np.testing.assert_array_equal(a["truth_mean"], b["truth_mean"])
        want = cam.keypoints_2d(torch.from_numpy(b["truth_mean"])).numpy()
        np.testing.assert_allclose(b["truth_keypoints"], want, atol=1e-9)
        assert np.abs(b["truth_keypoints"] - a["truth_keypoints"]).max() > 2.0
        assert (a["masks"] != b["masks"]).sum() > 50 and b["masks"].sum() > 300
    with pytest.raises(ValueError, match="focal_px"):
        SynthSettings(focal_px=5.0)
