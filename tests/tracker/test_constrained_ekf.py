"""The constrained EKF tracker on synthetic two-finger sequences: batching, equivalence with the
public filter functions, visibility, the process model, constraint satisfaction, dtypes."""

from __future__ import annotations

import math

import pytest
import torch
from torch.testing import assert_close

import torchhand
from torchhand.filter import predict, truncate, update
from torchhand.synth import synthesize
from torchhand.tracker import (ConstrainedEKF, TrackerConfig, initial_belief, process_noise,
                               transition_matrix)
from torchhand.tracker.process import quaternion_noise

F64 = torch.float64

# true shapes (r11 r12 r13 r21 r22 r23 rw rh rd) = rough shape + these; all feasible
SHAPE_DELTAS = torch.tensor([[3, 2, -2, 2, 3, 1, 2, -2, 0],
                             [-4, -3, 1, -3, -2, 2, -3, 3, 0],
                             [5, 4, 3, 6, 5, 4, 4, 4, 0],
                             [-6, -6, -5, -5, -5, -4, -5, -6, 0]], dtype=F64)


@pytest.fixture(scope="module")
def model():
    return torchhand.load_model("two_finger")


def true_shapes(model) -> torch.Tensor:
    shapes = model.rough_shape() + SHAPE_DELTAS  # (4, 9)
    x = torch.zeros(4, model.n, dtype=F64)
    x[:, model.layout.shape] = shapes
    assert model.constraints.violation(x.numpy()).max() == 0.0
    return shapes


def make_data(model, T: int, seed: int, cfg: TrackerConfig, B: int = 4):
    """A synthetic batch and an initial belief: the true first pose (slightly off) and the
    model's rough shape."""
    b = synthesize(model, true_shapes(model)[:B], T, seed)
    L = model.layout
    pose = b.x[:, 0, L.pose].clone()
    pose[:, L.t] += 1.5
    pose[:, L.theta] += math.radians(3.0)
    mean0, cov0 = initial_belief(model, pose, model.rough_shape(), cfg)
    return b, mean0, cov0


def noise_matrix(model, cfg: TrackerConfig) -> torch.Tensor:
    """R = diag(point_std² on points, angle_std² (rad) on α, rho_std² on ρ)."""
    obs = model.observation
    std = torch.full((obs.m,), cfg.point_std, dtype=F64)
    for c in range(obs.n_points, obs.n_components):
        std[2 * c] = math.radians(cfg.angle_std_deg)
        std[2 * c + 1] = cfg.rho_std
    return torch.diag(std**2)


# ----------------------------------------------------------------------------- process model
def test_process_model(model):
    L = model.layout
    cfg = TrackerConfig()
    Q = process_noise(L, cfg, dtype=F64)
    F = transition_matrix(L, dtype=F64)
    assert Q.shape == F.shape == (L.n, L.n)
    assert (Q[L.shape, :] == 0).all() and (Q[:, L.shape] == 0).all()
    assert (Q[L.q, :] == 0).all()  # the quaternion block comes from quaternion_noise
    assert_close(Q, Q.T, rtol=0, atol=0)
    assert torch.linalg.eigvalsh(Q).min() > -1e-15
    assert_close(Q[L.t, L.t], cfg.translation_std**2 * torch.eye(2, dtype=F64), rtol=0, atol=0)
    x = torch.randn(3, L.n, generator=torch.Generator().manual_seed(0), dtype=F64)
    y = x @ F.T
    expect = x.clone()
    expect[:, L.theta] += x[:, L.dtheta]
    assert_close(y, expect, rtol=0, atol=1e-15)
    Qq = quaternion_noise(x[:, L.q], cfg)
    assert Qq.shape == (3, 4, 4) and torch.linalg.eigvalsh(Qq).min() > -1e-15
    # radial (scale) direction gets the scale std, tangential ones the rotation std
    u = x[:, L.q] / x[:, L.q].norm(dim=-1, keepdim=True)
    qq = (x[:, L.q] ** 2).sum(-1)
    assert_close((u.unsqueeze(1) @ Qq @ u.unsqueeze(-1)).squeeze(), 0.25 * qq * cfg.scale_std**2,
                 rtol=1e-12, atol=0)


@pytest.mark.parametrize("keep", [1.0, 0.5, 0.0])
def test_the_prediction_is_the_dense_transition(model, keep):
    """``predict`` (F applied entry-wise) equals F x and F P Fᵀ + U with the dense
    ``transition_matrix`` (float64): with ``velocity_keep`` ρ, θ̇ ← ρ θ̇ and θ ← θ + ρ θ̇;
    at ρ = 0 the joints are a random walk (the velocity forgotten each frame)."""
    L = model.layout
    cfg = TrackerConfig(velocity_keep=keep)
    ekf = ConstrainedEKF(model, cfg)
    g = torch.Generator().manual_seed(4)
    x = torch.randn(3, L.n, generator=g, dtype=F64)
    A = torch.randn(3, L.n, L.n, generator=g, dtype=F64)
    P = A @ A.mT + torch.eye(L.n, dtype=F64)
    F = transition_matrix(L, dtype=F64, velocity_keep=keep)
    U = process_noise(L, cfg, dtype=F64).expand(3, -1, -1).clone()
    U[:, L.q, L.q] = quaternion_noise(x[:, L.q], cfg)
    m_, P_ = ekf.predict(x, P)
    assert_close(m_, x @ F.T, rtol=0, atol=1e-12)
    assert_close(P_, F @ P @ F.T + U, rtol=1e-12, atol=1e-12)
    assert_close(m_[:, L.dtheta], keep * x[:, L.dtheta], rtol=0, atol=0)
    assert_close(m_[:, L.theta], x[:, L.theta] + keep * x[:, L.dtheta], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="TrackerConfig.velocity_keep"):
        TrackerConfig(velocity_keep=1.5)


def test_shape_drift_is_a_random_walk_on_the_shape_alone(model):
    """shape_drift_std puts σ² on each shape entry of U and nothing else changes; the filter's
    prediction then adds exactly σ² to every shape variance (and keeps the rest)."""
    L = model.layout
    base, drift = TrackerConfig(), TrackerConfig(shape_drift_std=0.3)
    Q0, Q1 = process_noise(L, base, dtype=F64), process_noise(L, drift, dtype=F64)
    sh = torch.arange(L.n)[L.shape]
    expect = Q0.clone()
    expect[sh, sh] = 0.09
    assert_close(Q1, expect, rtol=0, atol=0)
    _, mean0, cov0 = make_data(model, 2, 0, base, B=2)
    m0, c0 = ConstrainedEKF(model, base).predict(mean0, cov0)
    m1, c1 = ConstrainedEKF(model, drift).predict(mean0, cov0)
    assert_close(m1, m0, rtol=0, atol=0)
    bump = torch.zeros(L.n, dtype=F64)
    bump[L.shape] = 0.09
    assert_close(c1, c0 + torch.diag(bump), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="shape_drift_std"):
        TrackerConfig(shape_drift_std=-0.1)


def test_initial_belief(model):
    cfg = TrackerConfig(init_size_std=0.05)
    L = model.layout
    b, mean0, cov0 = make_data(model, 2, 0, cfg, B=2)
    assert mean0.shape == (2, L.n) and cov0.shape == (2, L.n, L.n)
    assert_close(mean0[:, L.shape], model.rough_shape().expand(2, -1), rtol=0, atol=0)
    d = cov0.diagonal(dim1=-2, dim2=-1)
    assert_close(d[:, L.t], torch.full((2, 2), 9.0, dtype=F64), rtol=0, atol=1e-12)
    assert_close(d[:, L.theta], torch.full((2, 8), math.radians(10) ** 2, dtype=F64),
                 rtol=1e-12, atol=0)
    r = model.rough_shape()
    base = torch.full_like(r, cfg.init_length_std**2)
    base[-3:] = cfg.init_palm_std**2
    expect = base + (0.05 * r) ** 2
    assert_close(d[0, L.shape], expect, rtol=1e-12, atol=0)
    assert_close(cov0[0, L.index("r11"), L.index("rw")], 0.05**2 * r[0] * r[6], rtol=1e-12, atol=0)
    assert (cov0[:, L.pose, L.shape] == 0).all()


# ------------------------------------------------------------------------------------ batching
@pytest.mark.parametrize("truncate_on", [True, False], ids=["truncated", "plain"])
def test_batched_run_equals_one_sequence_at_a_time(model, truncate_on):
    cfg = TrackerConfig(truncate=truncate_on)
    b, mean0, cov0 = make_data(model, 8, seed=2, cfg=cfg)
    ekf = ConstrainedEKF(model, cfg)
    tr = ekf.run(b.y, mean0, cov0, b.visible)
    assert tr.mean.shape == (4, 8, model.n) and tr.cov.shape == (4, 8, model.n, model.n)
    assert tr.log_likelihood.shape == (4, 8) and torch.isfinite(tr.log_likelihood).all()
    for i in range(4):
        s = slice(i, i + 1)
        one = ekf.run(b.y[s], mean0[s], cov0[s], b.visible[s])
        assert_close(tr.mean[s], one.mean, rtol=1e-9, atol=1e-9)
        assert_close(tr.cov[s], one.cov, rtol=1e-9, atol=1e-9)
        assert_close(tr.log_likelihood[s], one.log_likelihood, rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------- equivalence, by hand
@pytest.mark.parametrize("truncate_on", [False, True], ids=["plain", "truncated"])
def test_step_equals_public_filter_functions(model, truncate_on):
    cfg = TrackerConfig(truncate=truncate_on, iterations=1, point_std=1.5, angle_std_deg=2.0,
                        rho_std=0.7)
    L, obs = model.layout, model.observation
    b, mean0, cov0 = make_data(model, 5, seed=4, cfg=cfg)
    ekf = ConstrainedEKF(model, cfg)
    prior = ekf.run(b.y[:, :4], mean0, cov0, b.visible[:, :4])
    mean, cov = prior.mean[:, -1], prior.cov[:, -1]
    y, vis = b.y[:, 4].clone(), b.visible[:, 4].clone()
    vis[1, obs.component("axis:r12")] = False  # some hidden rows on the way
    vis[2, obs.component("point:2_r23")] = False
    got_mean, got_cov, got_ll = ekf.step(mean, cov, y, vis)

    B = mean.shape[0]
    F = transition_matrix(L, dtype=F64)
    Q = process_noise(L, cfg, dtype=F64).expand(B, -1, -1).clone()
    Q[:, L.q, L.q] = quaternion_noise(mean[:, L.q], cfg)
    m_, P_ = predict(mean, cov, F, Q)
    if truncate_on:
        A, upper, lower = model.constraints.tensors(m_)
        m_, P_ = truncate(m_, P_, A, upper, lower, skip_above=cfg.skip_above)
    # lines shorter than the tracker's min_line_px (at the truncated prediction) are not used
    ell = obs.segment_lengths(m_)
    usable = torch.cat([torch.ones(B, obs.n_points, dtype=torch.bool), ell >= cfg.min_line_px], -1)
    rows = obs.rows(usable & vis)
    q0 = m_[:, L.q]
    m_, P_, info = update(m_, P_, y, obs, noise_matrix(model, cfg), mask=rows,
                          jacobian=obs.jacobian, residual=obs.residual, return_info=True)
    # the tracker keeps the rotation part of the quaternion step off the scale |q|²
    q1 = m_[:, L.q]
    norm = q0.norm(dim=-1) + ((q1 - q0) * q0).sum(-1) / q0.norm(dim=-1)
    m_ = m_.clone()
    m_[:, L.q] = q1 / q1.norm(dim=-1, keepdim=True) * norm[:, None]
    assert_close(got_mean, m_, rtol=1e-9, atol=1e-9)
    assert_close(got_cov, P_, rtol=1e-9, atol=1e-9)
    assert_close(got_ll, info.log_likelihood, rtol=1e-9, atol=1e-9)
    assert torch.equal(info.observed, rows)
    # and the step is not the identity
    assert (got_mean - mean).abs().max() > 1e-3


def test_truncation_changes_the_step(model):
    """The two configurations of the test above really differ on this data."""
    b, mean0, cov0 = make_data(model, 6, seed=4, cfg=TrackerConfig())
    a = ConstrainedEKF(model, TrackerConfig(truncate=True)).run(b.y, mean0, cov0, b.visible)
    p = ConstrainedEKF(model, TrackerConfig(truncate=False)).run(b.y, mean0, cov0, b.visible)
    assert (a.mean[:, 1:] - p.mean[:, 1:]).abs().max() > 1e-3


# ---------------------------------------------------------------------------------- visibility
def test_hidden_component_changes_only_its_sequence_and_nan_means_hidden(model):
    # one linearisation per frame, so that at the first hidden frame both runs linearise at the
    # same prediction and "fewer rows, less information" holds exactly
    cfg = TrackerConfig(iterations=1)
    obs = model.observation
    b, mean0, cov0 = make_data(model, 6, seed=6, cfg=cfg, B=3)
    ekf = ConstrainedEKF(model, cfg)
    base = ekf.run(b.y, mean0, cov0, b.visible)

    comps = [obs.component("axis:r12"), obs.component("point:1_r13")]
    vis = b.visible.clone()
    vis[1, 2:5, comps] = False
    hid = ekf.run(b.y, mean0, cov0, vis)
    for i in (0, 2):
        assert_close(hid.mean[i], base.mean[i], rtol=1e-12, atol=1e-12)
        assert_close(hid.cov[i], base.cov[i], rtol=1e-12, atol=1e-12)
    assert_close(hid.mean[1, :2], base.mean[1, :2], rtol=1e-12, atol=1e-12)
    assert (hid.mean[1, 2:] - base.mean[1, 2:]).abs().max() > 1e-4
    # less information: the marginal variances at frame 2 do not shrink as much
    d_hid, d_base = hid.cov[1, 2].diagonal(), base.cov[1, 2].diagonal()
    assert (d_hid >= d_base - 1e-12).all() and (d_hid > d_base + 1e-9).any()

    rows = torch.cat([torch.tensor([2 * c, 2 * c + 1]) for c in comps])
    y = b.y.clone()
    y[1, 2:5, rows] = float("nan")
    nan = ekf.run(y, mean0, cov0, b.visible)
    assert_close(nan.mean, hid.mean, rtol=1e-12, atol=1e-12)
    assert_close(nan.cov, hid.cov, rtol=1e-12, atol=1e-12)
    assert_close(nan.log_likelihood, hid.log_likelihood, rtol=1e-12, atol=1e-12)
    assert torch.isfinite(nan.mean).all()


# ------------------------------------------------------------------- constraints and shape
@pytest.fixture(scope="module")
def long_runs(model):
    """30-frame runs on two seeds, truncated and plain."""
    out = []
    for seed in (0, 1):
        cfg = TrackerConfig()
        b, mean0, cov0 = make_data(model, 30, seed=seed, cfg=cfg)
        runs = {trunc: ConstrainedEKF(model, TrackerConfig(truncate=trunc)).run(
            b.y, mean0, cov0, b.visible) for trunc in (True, False)}
        out.append((b, runs))
    return out


def test_truncated_estimates_violate_constraints_less(model, long_runs):
    for b, runs in long_runs:
        v = {k: model.constraints.violation(r.mean[:, -1].numpy()).sum(-1).mean()
             for k, r in runs.items()}
        assert v[True] < 0.5 * v[False], v
        # over the whole run too
        vt = {k: model.constraints.violation(r.mean.numpy()).sum(-1).mean() for k, r in runs.items()}
        assert vt[True] < 0.5 * vt[False], vt


def test_shape_variance_never_grows(model, long_runs):
    L = model.layout
    for b, runs in long_runs:
        for trunc, r in runs.items():
            d = r.cov.diagonal(dim1=-2, dim2=-1)[..., L.shape]  # (B, T, 9)
            assert torch.isfinite(d).all()
            assert (d[:, 1:] <= d[:, :-1] * (1 + 1e-9)).all(), trunc
            # lengths and rw, rh are learnt: below half their independent prior variance
            cfg = TrackerConfig()
            assert (d[:, -1, :8] < 0.5 * cfg.init_length_std**2).all()
            # rd enters no observation and no constraint of two_finger: only its share of the
            # common size factor is learnt, never its independent prior part
            assert (d[..., 8] >= cfg.init_palm_std**2 * (1 - 1e-9)).all()


def test_covariances_stay_symmetric_psd(model, long_runs):
    for _, runs in long_runs:
        for r in runs.values():
            P = r.cov[:, -1]
            assert_close(P, P.mT, rtol=0, atol=0)
            assert torch.linalg.eigvalsh(P).min() > -1e-9


def test_keep_cov_false_stores_the_diagonal(model):
    cfg = TrackerConfig()
    b, mean0, cov0 = make_data(model, 3, seed=0, cfg=cfg, B=2)
    ekf = ConstrainedEKF(model, cfg)
    full = ekf.run(b.y, mean0, cov0, b.visible)
    diag = ekf.run(b.y, mean0, cov0, b.visible, keep_cov=False)
    assert_close(diag.mean, full.mean, rtol=0, atol=0)
    assert_close(diag.std, full.std, rtol=0, atol=0)
    assert (diag.cov - torch.diag_embed(diag.cov.diagonal(dim1=-2, dim2=-1)) == 0).all()


# -------------------------------------------------------------------------------------- dtype
def test_float32_run_close_to_float64(model):
    # Segments foreshortened to a few px make α (a 1/ℓ Jacobian) so nonlinear that the
    # single-iteration EKF amplifies any round-off (float64 too: a 1e-3 px change of y can move
    # an angle by degrees). Ignoring lines shorter than 25 px keeps the comparison about dtype.
    cfg = TrackerConfig(min_line_px=25.0)
    L = model.layout
    b, mean0, cov0 = make_data(model, 10, seed=0, cfg=cfg)
    ekf = ConstrainedEKF(model, cfg)
    t64 = ekf.run(b.y, mean0, cov0, b.visible)
    t32 = ekf.run(b.y.float(), mean0.float(), cov0.float(), b.visible)
    assert t32.mean.dtype == t32.cov.dtype == torch.float32
    assert torch.isfinite(t32.mean).all() and torch.isfinite(t32.cov).all()
    assert torch.isfinite(t32.log_likelihood).all()
    m32, m64 = t32.mean[:, -1].double(), t64.mean[:, -1]
    assert_close(m32[:, L.r], m64[:, L.r], rtol=0, atol=2e-3)
    assert_close(m32[:, L.palm], m64[:, L.palm], rtol=0, atol=2e-3)
    assert_close(m32[:, L.theta], m64[:, L.theta], rtol=0, atol=math.radians(0.01))
    assert_close(m32[:, L.t], m64[:, L.t], rtol=0, atol=2e-3)
    assert_close(t32.std[:, -1].double(), t64.std[:, -1], rtol=1e-3, atol=1e-5)


def test_run_rejects_wrong_shapes(model):
    cfg = TrackerConfig()
    b, mean0, cov0 = make_data(model, 2, seed=0, cfg=cfg, B=2)
    ekf = ConstrainedEKF(model, cfg)
    with pytest.raises(ValueError, match="y"):
        ekf.run(b.y[..., :-1], mean0, cov0)
    with pytest.raises(ValueError, match="visible"):
        ekf.run(b.y, mean0, cov0, b.visible[..., :-1])
    with pytest.raises(ValueError, match="mean0"):
        ekf.run(b.y, mean0[:1], cov0)


def test_quaternion_retraction_keeps_rotations_off_the_scale():
    from torchhand.tracker.process import retract_quaternion
    g = torch.Generator().manual_seed(0)
    q = torch.randn(64, 4, generator=g, dtype=F64)
    d = 0.05 * torch.randn(64, 4, generator=g, dtype=F64)
    u = q / q.norm(dim=-1, keepdim=True)
    tangent = d - (d * u).sum(-1, keepdim=True) * u
    # a tangential step (a rotation) leaves |q|, i.e. the scale, as it was
    r = retract_quaternion(q, q + tangent)
    assert_close(r.norm(dim=-1), q.norm(dim=-1), rtol=1e-12, atol=0)
    assert_close(r / r.norm(dim=-1, keepdim=True), (q + tangent) / (q + tangent).norm(
        dim=-1, keepdim=True), rtol=0, atol=1e-12)
    # a radial step (a change of scale) is kept exactly
    radial = 0.1 * u
    assert_close(retract_quaternion(q, q + radial), q + radial, rtol=1e-12, atol=1e-12)
    # and a general step agrees with the linear one to first order: the gap shrinks as |d|²
    gaps = [(retract_quaternion(q, q + s * d) - (q + s * d)).norm(dim=-1).max() for s in (1, 0.1)]
    assert 80 < gaps[0] / gaps[1] < 120
