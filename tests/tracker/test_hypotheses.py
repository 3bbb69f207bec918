"""Multi-hypothesis tracking of the mirror-depth ambiguity: mirror geometry, spawn, reject,
merge, capacity, batching and the H = 1 identity with the constrained EKF."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from torchhand.experiments.paper import USERS
from torchhand.model import load_model
from torchhand.model.mirror import MirrorParts
from torchhand.synth.ambiguity import ambiguity_sequences
from torchhand.synth.rotation import axis_angle_to_quat, quat_mul
from torchhand.tracker import ConstrainedEKF, TrackerConfig, initial_belief
from torchhand.tracker.hypotheses import HypothesisSet, MultiHypothesisEKF

F64 = torch.float64
CFG = TrackerConfig(min_line_px=25.0, iterations=2)


@pytest.fixture(scope="module")
def model():
    return load_model("two_finger")


def _tilted_states(model, B: int, seed: int = 0) -> torch.Tensor:
    """Random poses whose finger-1 flexion axes lie in the image plane (θ10 = 0, palm turned
    about its width axis and rolled in the image): there the mirror is exact."""
    L = model.layout
    g = torch.Generator().manual_seed(seed)
    x = torch.zeros(B, L.n, dtype=F64)
    x[:, L.shape] = model.rough_shape()
    x[:, L.t] = torch.tensor([160.0, 220.0])
    tilt = torch.zeros(B, 3, dtype=F64)
    tilt[:, 0] = -0.2 - 0.6 * torch.rand(B, generator=g, dtype=F64)
    roll = torch.zeros(B, 3, dtype=F64)
    roll[:, 2] = 0.8 * (torch.rand(B, generator=g, dtype=F64) - 0.5)
    base = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=F64).expand(B, 4)
    x[:, L.q] = quat_mul(axis_angle_to_quat(roll), quat_mul(base, axis_angle_to_quat(tilt))) * 0.9
    lo, hi = model.joint_limits()
    x[:, L.theta] = lo + (hi - lo) * torch.rand(B, len(lo), generator=g, dtype=F64)
    x[:, L.index("theta10")] = 0.0
    x[:, L.dtheta] = 0.01 * torch.randn(B, len(lo), generator=g, dtype=F64)
    return x


def test_mirror_reproduces_the_part_observation(model):
    """θ_sym = θ + δ gives the same image of the part (its end point and its axis line) to
    1e-4 px in float64, for every link of finger 1; the reflected velocity is reversed."""
    x = _tilted_states(model, 16)
    parts = MirrorParts(model)
    obs = model.observation
    u = obs.image_points(x)
    h = obs(x)
    for s, name in enumerate(parts.names):
        if not name.startswith("r1"):
            continue
        xm = parts.mirror(x, s)
        end = int(parts._end[s])
        assert (obs.image_points(xm)[:, end] - u[:, end]).norm(dim=-1).max() <= 1e-4
        c = obs.component(f"axis:{name}")
        r = obs.residual(obs(xm), h)[:, 2 * c: 2 * c + 2]
        assert r[:, 0].abs().max() <= 1e-6 and r[:, 1].abs().max() <= 1e-4
        k = model.layout.index(f"d{name.replace('r', 'theta')}")
        assert torch.equal(xm[:, k], -x[:, k])
        # the mirror really is a different pose (not the identity) for most draws
        assert (parts.analyse(x).delta[:, s].abs() > 1e-3).float().mean() > 0.8


def test_eq28_measure_vanishes_at_the_turning_point(model):
    """At θ = θ* (link parallel to the image plane) the normalised derivative is 0 and the
    mirror is the pose itself; away from it, the measure is |sin(θ - θ*)|."""
    x = _tilted_states(model, 8, seed=1)
    parts = MirrorParts(model)
    an = parts.analyse(x)
    i = model.layout.index("theta11")
    x_star = x.clone()
    x_star[:, i] += 0.5 * an.delta[:, 0]  # the turning point lies half way to the mirror
    at = parts.analyse(x_star)
    assert at.ambiguity[:, 0].max() < 1e-9
    assert at.delta[:, 0].abs().max() < 1e-9
    torch.testing.assert_close(an.ambiguity[:, 0], (0.5 * an.delta[:, 0]).sin().abs(),
                               rtol=0, atol=1e-12)


def _belief(model, x0: torch.Tensor, seed: int = 7):
    L = model.layout
    mean, cov = initial_belief(model, x0[:, L.pose].clone(), model.rough_shape(), CFG)
    g = torch.Generator().manual_seed(seed)
    std = cov[:, L.pose, L.pose].diagonal(dim1=-2, dim2=-1).sqrt()
    mean[:, L.pose] += torch.randn(std.shape, generator=g, dtype=F64) * std
    return mean, cov


@pytest.fixture(scope="module")
def scenario(model):
    B = 6
    shape = torch.tensor(USERS["r13_35"], dtype=F64).expand(B, -1)
    f = math.sqrt(0.5)
    batch, _ = ambiguity_sequences(model, shape, 20, 3, point_std=f, angle_std_deg=f, rho_std=f)
    return batch


def test_spawn_reflects_mean_and_covariance_and_splits_weight(model):
    x = _tilted_states(model, 4, seed=2)
    L = model.layout
    parts = MirrorParts(model)
    i = L.index("theta11")
    # put finger 1 near its turning point (a small step from it) so eq. 28 fires for r11
    an = parts.analyse(x)
    x[:, i] += 0.5 * an.delta[:, 0] - 0.1
    x[:, L.index("theta12")] = 0.3  # keep the other links well away from theirs
    x[:, L.index("theta13")] = 0.3
    mean, cov = _belief(model, x)
    mean = x.clone()
    mh = MultiHypothesisEKF(model, replace(CFG, hypotheses=4))
    M = torch.randn(4, 4, L.n, 3, generator=torch.Generator().manual_seed(5), dtype=F64)
    hs = HypothesisSet.from_belief(mean, cov, 4).replace(bias_gain=M)
    out, n_new = mh.spawn(hs)
    assert (n_new >= 1).all()
    assert (out.n_live == 1 + n_new).all()
    an = parts.analyse(mean)
    di = L.index("dtheta11")
    for b in range(4):
        slots = out.active[b].nonzero()[:, 0]
        assert int(slots[0]) == 0 and torch.equal(out.mean[b, 0], mean[b])  # parent in place
        m = out.mean[b, slots[1:]]
        hit = (m[:, i] - (mean[b, i] + an.delta[b, 0])).abs() < 1e-12
        assert hit.any(), "the r11 mirror must be among the new branches"
        j = int(slots[1:][hit][0])
        expect = mean[b].clone()
        expect[i] += an.delta[b, 0]
        expect[di] = -mean[b, di]
        torch.testing.assert_close(out.mean[b, j], expect, rtol=0, atol=1e-12)
        sign = torch.ones(L.n, dtype=F64)
        sign[i] = sign[di] = -1
        torch.testing.assert_close(out.cov[b, j], cov[b] * sign[:, None] * sign[None, :],
                                   rtol=0, atol=0)
        # the error's sensitivity to repeating errors is reflected like the state
        torch.testing.assert_close(out.bias_gain[b, 0], M[b, 0], rtol=0, atol=0)
        torch.testing.assert_close(out.bias_gain[b, j], M[b, 0] * sign[:, None], rtol=0, atol=0)
        w = out.log_weight[b].exp()
        torch.testing.assert_close(w.sum(), torch.tensor(1.0, dtype=F64))
        torch.testing.assert_close(w[0], w[j])  # a branch takes half of its parent's weight


def test_predict_moves_the_bias_gain_like_the_state(model):
    """The prediction's ``F M``: each joint angle's row gains its velocity's row (F x adds
    the velocity to the angle), every other row stays; without a bias gain there is none."""
    L = model.layout
    x = _tilted_states(model, 2, seed=4)
    mean, cov = _belief(model, x)
    mh = MultiHypothesisEKF(model, replace(CFG, hypotheses=2))
    M = torch.randn(2, 2, L.n, 4, generator=torch.Generator().manual_seed(6), dtype=F64)
    out = mh.predict(HypothesisSet.from_belief(mean, cov, 2).replace(bias_gain=M))
    expect = M.clone()
    expect[:, :, L.theta] += M[:, :, L.dtheta]
    torch.testing.assert_close(out.bias_gain, expect, rtol=0, atol=0)
    assert mh.predict(HypothesisSet.from_belief(mean, cov, 2)).bias_gain is None


def test_a_hypothesis_violating_a_constraint_by_far_is_rejected(model, scenario):
    L = model.layout
    mean, cov = _belief(model, scenario.x[:, 0])
    ekf = ConstrainedEKF(model, CFG)
    mean, cov, _ = ekf.step(mean, cov, scenario.y[:, 0], scenario.visible[:, 0], predict=False)
    mh = MultiHypothesisEKF(model, replace(CFG, hypotheses=3))
    hs = HypothesisSet.from_belief(mean, cov, 3)
    hs.active[:, :2] = True
    hs.log_weight[:, :2] = math.log(0.5)
    i = L.index("theta11")
    hs.mean[:, :, L.index("theta21")] = math.radians(20)  # keep |θ11 - θ21| <= 35 out of it
    sd = cov[:, i, i].sqrt()
    hs.mean[:, 1, i] = -(mh.config.reject_below + 2) * sd  # θ11 < 0 by reject_below + 2 σ
    hs.mean[:, 2, i] = -(mh.config.reject_below + 2) * sd  # the same, but inactive
    out, n = mh.reject(hs)
    assert torch.equal(n, torch.ones_like(n))
    assert out.active[:, 0].all() and not out.active[:, 1:].any()
    # a violation inside the threshold survives
    hs.mean[:, 1, i] = -(mh.config.reject_below - 1) * sd
    out, n = mh.reject(hs)
    assert (n == 0).all() and out.active[:, :2].all()
    # a sequence never ends up empty: its least violating hypothesis stays
    hs.mean[:, 0, i] = -(mh.config.reject_below + 1) * sd
    hs.mean[:, 1, i] = -(mh.config.reject_below + 5) * sd
    out, n = mh.reject(hs)
    assert out.active[:, 0].all() and not out.active[:, 1].any() and (n == 1).all()


def test_merge_absorbs_duplicates_and_prunes_light_ones(model, scenario):
    mean, cov = _belief(model, scenario.x[:, 0])
    mh = MultiHypothesisEKF(model, replace(CFG, hypotheses=4))
    hs = HypothesisSet.from_belief(mean, cov, 4)
    hs.active[:, :3] = True
    # slot 1 is an exact duplicate of slot 0
    hs.mean[:, 2, model.layout.index("theta11")] += 1.0  # far (1 rad, σ 10°)
    hs.log_weight[:, :3] = torch.log(torch.tensor([0.5, 0.3, 0.2], dtype=F64))
    out, merged, pruned = mh.merge(hs)
    assert (merged == 1).all() and (pruned == 0).all()
    assert out.active[:, 0].all() and not out.active[:, 1].any() and out.active[:, 2].all()
    torch.testing.assert_close(out.log_weight[:, 0].exp(), torch.full((6,), 0.8, dtype=F64))
    torch.testing.assert_close(out.log_weight[:, 2].exp(), torch.full((6,), 0.2, dtype=F64))
    hs.log_weight[:, :3] = torch.log(torch.tensor([0.5, 0.5 - 1e-6, 1e-6], dtype=F64))
    out, merged, pruned = mh.merge(hs)
    assert not out.active[:, 2].any() and (pruned == 1).all()  # 2e-6 of the best


def test_capacity_is_never_exceeded(model, scenario):
    mean, cov = _belief(model, scenario.x[:, 0])
    for H in (2, 3):
        mh = MultiHypothesisEKF(model, replace(CFG, hypotheses=H))
        tr = mh.run(scenario.y, mean, cov, scenario.visible, keep_hypotheses=True)
        assert tr.n_live.max() <= H and tr.n_live.min() >= 1
        assert tr.hyp_mean.shape[2] == H
        assert torch.equal((tr.hyp_weight > 0).sum(-1), tr.n_live)
        torch.testing.assert_close(tr.hyp_weight.sum(-1), torch.ones_like(tr.hyp_weight[..., 0]))
        assert tr.spawned.sum() > 0  # the scenario does branch


def test_batched_hypotheses_equal_one_sequence_at_a_time(model, scenario):
    mean, cov = _belief(model, scenario.x[:, 0])
    mh = MultiHypothesisEKF(model, replace(CFG, hypotheses=4))
    tr = mh.run(scenario.y, mean, cov, scenario.visible, keep_hypotheses=True)
    for b in range(scenario.x.shape[0]):
        one = mh.run(scenario.y[b:b + 1], mean[b:b + 1], cov[b:b + 1],
                     scenario.visible[b:b + 1], keep_hypotheses=True)
        torch.testing.assert_close(one.mean[0], tr.mean[b], rtol=0, atol=1e-8)
        torch.testing.assert_close(one.cov[0], tr.cov[b], rtol=0, atol=1e-8)
        assert torch.equal(one.n_live[0], tr.n_live[b])
        assert torch.equal(one.spawned[0], tr.spawned[b])
        assert torch.equal(one.rejected[0], tr.rejected[b])
        torch.testing.assert_close(one.hyp_weight[0], tr.hyp_weight[b], rtol=0, atol=1e-8)


def test_one_hypothesis_is_exactly_the_constrained_ekf(model, scenario):
    mean, cov = _belief(model, scenario.x[:, 0])
    ekf = ConstrainedEKF(model, CFG).run(scenario.y, mean, cov, scenario.visible)
    mh = MultiHypothesisEKF(model, replace(CFG, hypotheses=1)).run(
        scenario.y, mean, cov, scenario.visible)
    assert torch.equal(mh.mean, ekf.mean)
    assert torch.equal(mh.cov, ekf.cov)
    assert torch.equal(mh.log_likelihood, ekf.log_likelihood)
    assert (mh.n_live == 1).all() and (mh.spawned == 0).all() and (mh.rejected == 0).all()


@pytest.mark.parametrize("H", [1, 4])
def test_report_truncated_reports_the_truncation_and_filters_alike(model, scenario, H):
    """The reported belief is the public ``truncate`` of the update's, frame by frame; the
    filter itself (likelihoods, hypotheses) runs the same. With one hypothesis it is still
    the constrained EKF's report."""
    from torchhand.filter import truncate

    mean, cov = _belief(model, scenario.x[:, 0])
    cfg = replace(CFG, hypotheses=H)
    plain = MultiHypothesisEKF(model, cfg).run(scenario.y, mean, cov, scenario.visible)
    cut = MultiHypothesisEKF(model, replace(cfg, report_truncated=True)).run(
        scenario.y, mean, cov, scenario.visible)
    assert torch.equal(cut.log_likelihood, plain.log_likelihood)
    assert torch.equal(cut.n_live, plain.n_live)
    A, upper, lower = model.constraints.tensors(mean)
    B, T, n = plain.mean.shape
    m, c = truncate(plain.mean.reshape(B * T, n), plain.cov.reshape(B * T, n, n), A, upper,
                    lower, cfg.skip_above)
    torch.testing.assert_close(cut.mean, m.reshape(B, T, n), rtol=0, atol=1e-12)
    torch.testing.assert_close(cut.cov, c.reshape(B, T, n, n), rtol=0, atol=1e-12)
    # it moves the reports inside where the update had left them outside
    v0 = model.constraints.violation(plain.mean.reshape(-1, n).numpy()).max(-1)
    v1 = model.constraints.violation(cut.mean.reshape(-1, n).numpy()).max(-1)
    assert v0.max() > 1e-3 and (v1 <= v0 + 1e-9).all() and v1.max() < 0.2 * v0.max()
    if H == 1:
        ekf = ConstrainedEKF(model, replace(cfg, report_truncated=True)).run(
            scenario.y, mean, cov, scenario.visible)
        assert torch.equal(ekf.mean, cut.mean) and torch.equal(ekf.cov, cut.cov)


def test_multi_beats_single_on_the_ambiguity_scenario(model):
    """A small version of scripts/ambiguity.py: the true branch survives where the single EKF
    takes the wrong one (the full 200-seed figure lives in the script)."""
    from torchhand.experiments.ambiguity import AmbiguityExperiment, run_ambiguity_experiment

    res = run_ambiguity_experiment(AmbiguityExperiment(seeds=24, seed=5,
                                                       tracker=replace(CFG, iterations=3)))
    assert res["success_multi"] >= 0.9
    assert res["success_multi"] > res["success_single"]
    assert res["seeds_with_a_branch"] > 0


def test_bad_inputs_are_named(model, scenario):
    mh = MultiHypothesisEKF(model, CFG)
    mean, cov = _belief(model, scenario.x[:, 0])
    with pytest.raises(Exception, match="y"):
        mh.run(scenario.y[..., :-1], mean, cov)
    with pytest.raises(ValueError, match="hypotheses"):
        TrackerConfig(hypotheses=0)


def test_swap_branch_exchanges_the_distal_joints_of_neighbouring_fingers(model):
    """With swap_within_px > 0, fingers whose ends are close in the image get a branch with
    their distal joints (and velocities) exchanged, covariance permuted alike."""
    L = model.layout
    x = _tilted_states(model, 3, seed=4)
    x[:, L.index("theta10")] = 0.0
    x[:, L.index("theta20")] = 0.0
    x[:, L.index("theta12")], x[:, L.index("theta13")] = 0.2, 0.25
    x[:, L.index("theta22")], x[:, L.index("theta23")] = 1.2, 1.25
    mean, cov = _belief(model, x)
    mean = x.clone()
    cfg = replace(CFG, hypotheses=4, swap_within_px=1e4, ambiguity_below=0.0)  # swaps only
    mh = MultiHypothesisEKF(model, cfg)
    out, n_new = mh.spawn(HypothesisSet.from_belief(mean, cov, 4))
    assert (n_new == 1).all()
    a = [L.index(k) for k in ("theta12", "theta13", "dtheta12", "dtheta13")]
    b = [L.index(k) for k in ("theta22", "theta23", "dtheta22", "dtheta23")]
    perm = torch.arange(model.n)
    perm[a], perm[b] = torch.tensor(b), torch.tensor(a)
    j = out.active[0].nonzero()[1, 0]
    torch.testing.assert_close(out.mean[:, j], mean[:, perm], rtol=0, atol=0)
    torch.testing.assert_close(out.cov[:, j], cov[:, perm][:, :, perm], rtol=0, atol=0)
    far = replace(cfg, swap_within_px=1e-3)
    _, none = MultiHypothesisEKF(model, far).spawn(HypothesisSet.from_belief(mean, cov, 4))
    assert (none == 0).all()


def test_mirror_angles_round_the_same_in_any_batch(model):
    """A state's mirror angles (float32) are the same bits alone and in batches of any size:
    a few parts per state would otherwise land in a kernel's scalar tail by the batch's size."""
    x = _tilted_states(model, 37).float()
    parts = MirrorParts(model)
    whole = parts.analyse(x).delta
    for rows in (slice(0, 1), slice(5, 6), slice(3, 10), slice(30, 37)):
        assert torch.equal(parts.analyse(x[rows].clone()).delta, whole[rows])
