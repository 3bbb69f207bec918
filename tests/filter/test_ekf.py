"""EKF predict/update against filterpy 2.0.0, closed forms, finite differences and scipy.

filterpy 2.0.0's ``KalmanFilter.update`` and ``ExtendedKalmanFilter.update`` both use the Joseph
form ``P = (I-KH)P(I-KH)ᵀ + KRKᵀ`` with ``K = P Hᵀ inv(S)``, as ours does; we additionally pin
our posterior against the textbook ``P - K S Kᵀ``, which equals it for the optimal gain.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _helpers.tolerances import TOL
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter
from scipy.stats import multivariate_normal
from torch.testing import assert_close

from torchhand.core import ShapeError
from torchhand.filter import batched_jacobian, predict, update

F64 = torch.float64


def _t(x, dtype=F64):
    return torch.as_tensor(np.asarray(x), dtype=dtype)


def _spd(rng, n, scale=1.0):
    L = rng.normal(size=(n, n))
    return scale * (L @ L.T / n + 0.2 * np.eye(n))


# ------------------------------------------------------------------------------ models
DT = 0.1
F_CV = np.array([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
LANDMARK = np.array([-5.0, -4.0])


def range_bearing(x: torch.Tensor) -> torch.Tensor:
    """(B, 4) state (px, py, vx, vy) -> (B, 2) range and bearing from LANDMARK."""
    dx = x[:, 0] - LANDMARK[0]
    dy = x[:, 1] - LANDMARK[1]
    return torch.stack([torch.sqrt(dx * dx + dy * dy), torch.atan2(dy, dx)], -1)


def range_bearing_np(x):
    dx, dy = x[0] - LANDMARK[0], x[1] - LANDMARK[1]
    return np.array([math.hypot(dx, dy), math.atan2(dy, dx)])


def range_bearing_jac_np(x):
    dx, dy = x[0] - LANDMARK[0], x[1] - LANDMARK[1]
    r2 = dx * dx + dy * dy
    r = math.sqrt(r2)
    return np.array([[dx / r, dy / r, 0, 0], [-dy / r2, dx / r2, 0, 0]])


def range_bearing_jac(x: torch.Tensor) -> torch.Tensor:
    dx = x[:, 0] - LANDMARK[0]
    dy = x[:, 1] - LANDMARK[1]
    r2 = dx * dx + dy * dy
    r = r2.sqrt()
    z = torch.zeros_like(dx)
    return torch.stack([torch.stack([dx / r, dy / r, z, z], -1),
                        torch.stack([-dy / r2, dx / r2, z, z], -1)], -2)


G_OVER_L, PEND_L = 9.81, 1.0


def pendulum_f(x: torch.Tensor) -> torch.Tensor:
    th, om = x[:, 0], x[:, 1]
    return torch.stack([th + DT * om, om - DT * G_OVER_L * torch.sin(th)], -1)


def pendulum_f_jac(x: torch.Tensor) -> torch.Tensor:
    th = x[:, 0]
    one = torch.ones_like(th)
    return torch.stack([torch.stack([one, DT * one], -1),
                        torch.stack([-DT * G_OVER_L * torch.cos(th), one], -1)], -2)


def pendulum_h(x: torch.Tensor) -> torch.Tensor:
    th = x[:, 0]
    return torch.stack([PEND_L * torch.sin(th), -PEND_L * torch.cos(th)], -1)


def pendulum_h_jac(x: torch.Tensor) -> torch.Tensor:
    th = x[:, 0]
    z = torch.zeros_like(th)
    return torch.stack([torch.stack([PEND_L * torch.cos(th), z], -1),
                        torch.stack([PEND_L * torch.sin(th), z], -1)], -2)


def central_differences(f, x: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(B, m, n) Jacobian of a batched f by central differences."""
    cols = []
    for j in range(x.shape[1]):
        e = torch.zeros_like(x)
        e[:, j] = eps
        cols.append((f(x + e) - f(x - e)) / (2 * eps))
    return torch.stack(cols, -1)


# ------------------------------------------------------------------------------ vs filterpy
def test_linear_kf_matches_filterpy_over_steps():
    rng = np.random.default_rng(0)
    n, m, B, steps = 4, 2, 2, 8
    H = rng.normal(size=(m, n))
    Q = _spd(rng, n, 0.05)
    R = _spd(rng, m, 0.3)
    x0 = rng.normal(size=(B, n))
    P0 = np.stack([_spd(rng, n) for _ in range(B)])
    ys = rng.normal(size=(steps, B, m)) * 3

    kfs = []
    for i in range(B):
        kf = KalmanFilter(dim_x=n, dim_z=m)
        kf.x = x0[i].reshape(n, 1).copy()
        kf.P = P0[i].copy()
        kf.F, kf.Q, kf.H, kf.R = F_CV.copy(), Q.copy(), H.copy(), R.copy()
        kfs.append(kf)

    Ht = _t(H)
    mean, cov = _t(x0), _t(P0)
    for k in range(steps):
        mean, cov = predict(mean, cov, _t(F_CV), _t(Q))
        for i, kf in enumerate(kfs):
            kf.predict()
            assert_close(mean[i], _t(kf.x[:, 0]), rtol=1e-8, atol=1e-8)
            assert_close(cov[i], _t(kf.P), rtol=1e-8, atol=1e-8)
        prior_mean, prior_cov = mean, cov
        mean, cov, info = update(mean, cov, _t(ys[k]), lambda x: x @ Ht.mT, _t(R),
                                 return_info=True)
        for i, kf in enumerate(kfs):
            kf.update(ys[k, i].reshape(m, 1))
            assert_close(mean[i], _t(kf.x[:, 0]), rtol=1e-8, atol=1e-8)
            assert_close(cov[i], _t(kf.P), rtol=1e-8, atol=1e-8)
            assert_close(info.gain[i], _t(kf.K), rtol=1e-8, atol=1e-8)
            assert_close(info.S[i], _t(kf.S), rtol=1e-8, atol=1e-8)
            assert_close(info.innovation[i], _t(kf.y[:, 0]), rtol=1e-8, atol=1e-8)
            assert_close(info.log_likelihood[i], torch.tensor(kf.log_likelihood, dtype=F64),
                         rtol=1e-8, atol=1e-8)
            # Joseph form == exact posterior P - K S Kᵀ (optimal gain), up to round-off.
            P = prior_cov[i].numpy()
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T
            assert_close(cov[i], _t(P - K @ S @ K.T), rtol=1e-10, atol=1e-10)
            q = prior_mean[i].numpy()
            assert_close(mean[i], _t(q + K @ (ys[k, i] - H @ q)), rtol=1e-10, atol=1e-10)


def test_ekf_range_bearing_matches_filterpy_over_steps():
    rng = np.random.default_rng(1)
    n, m, steps = 4, 2, 10
    Q = _spd(rng, n, 0.01)
    R = np.diag([0.05**2, 0.02**2])
    x_true = np.array([1.0, 2.0, 0.5, -0.3])
    x0 = x_true + rng.normal(size=n) * 0.3
    P0 = np.diag([0.3, 0.3, 0.2, 0.2]) ** 2

    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=m)
    ekf.x = x0.reshape(n, 1).copy()
    ekf.P, ekf.F, ekf.Q, ekf.R = P0.copy(), F_CV.copy(), Q.copy(), R.copy()
    mean, cov = _t(x0)[None], _t(P0)[None]
    for _ in range(steps):
        x_true = F_CV @ x_true
        z = range_bearing_np(x_true) + rng.normal(size=m) * np.sqrt(np.diag(R))
        ekf.predict()
        mean, cov = predict(mean, cov, _t(F_CV), _t(Q))
        assert_close(mean[0], _t(ekf.x[:, 0]), rtol=1e-8, atol=1e-8)
        assert_close(cov[0], _t(ekf.P), rtol=1e-8, atol=1e-8)
        ekf.update(z.reshape(m, 1), lambda x: range_bearing_jac_np(x[:, 0]),
                   lambda x: range_bearing_np(x[:, 0]).reshape(m, 1))
        mean, cov = update(mean, cov, _t(z)[None], range_bearing, _t(R))  # autodiff Jacobian
        assert_close(mean[0], _t(ekf.x[:, 0]), rtol=1e-8, atol=1e-8)
        assert_close(cov[0], _t(ekf.P), rtol=1e-8, atol=1e-8)


class _PendulumEKF(ExtendedKalmanFilter):
    """filterpy's documented extension point for a nonlinear process model."""

    def predict_x(self, u=0):
        self.x = pendulum_f(torch.as_tensor(self.x[:, 0])[None]).numpy()[0].reshape(-1, 1)


def test_ekf_pendulum_callable_f_matches_filterpy():
    rng = np.random.default_rng(2)
    Q = np.diag([1e-4, 1e-3])
    R = np.eye(2) * 0.01
    x_true = np.array([0.8, 0.0])
    x0 = np.array([0.6, 0.2])
    P0 = np.diag([0.1, 0.2])
    ekf = _PendulumEKF(dim_x=2, dim_z=2)
    ekf.x = x0.reshape(2, 1).copy()
    ekf.P, ekf.Q, ekf.R = P0.copy(), Q.copy(), R.copy()
    mean, cov = _t(x0)[None], _t(P0)[None]
    for _ in range(12):
        x_true = pendulum_f(_t(x_true)[None]).numpy()[0]
        z = pendulum_h(_t(x_true)[None]).numpy()[0] + rng.normal(size=2) * 0.1
        ekf.F = pendulum_f_jac(_t(ekf.x[:, 0])[None]).numpy()[0]  # linearise at the posterior
        ekf.predict()
        mean, cov = predict(mean, cov, pendulum_f, _t(Q))  # autodiff Jacobian
        assert_close(mean[0], _t(ekf.x[:, 0]), rtol=1e-8, atol=1e-8)
        assert_close(cov[0], _t(ekf.P), rtol=1e-8, atol=1e-8)
        ekf.update(z.reshape(2, 1), lambda x: pendulum_h_jac(_t(x[:, 0])[None]).numpy()[0],
                   lambda x: pendulum_h(_t(x[:, 0])[None]).numpy()[0].reshape(2, 1))
        mean, cov = update(mean, cov, _t(z)[None], pendulum_h, _t(R))
        assert_close(mean[0], _t(ekf.x[:, 0]), rtol=1e-8, atol=1e-8)
        assert_close(cov[0], _t(ekf.P), rtol=1e-8, atol=1e-8)


# ------------------------------------------------------------------------------ Jacobians
def _rb_state(B=4, seed=3):
    rng = np.random.default_rng(seed)
    return _t(rng.normal(size=(B, 4)) + np.array([1.0, 1.0, 0.0, 0.0]))


@pytest.mark.parametrize("f,jac", [(range_bearing, range_bearing_jac),
                                   (pendulum_f, pendulum_f_jac), (pendulum_h, pendulum_h_jac)])
def test_autodiff_jacobian_equals_analytic_and_finite_differences(f, jac):
    x = _rb_state() if f is range_bearing else _rb_state()[:, :2]
    J = batched_jacobian(f, x)
    assert_close(J, jac(x), rtol=1e-12, atol=1e-12)
    assert_close(J, central_differences(f, x), rtol=1e-7, atol=1e-8)


def test_update_default_jacobian_equals_analytic():
    rng = np.random.default_rng(4)
    mean = _rb_state()
    cov = _t(np.stack([_spd(rng, 4, 0.2) for _ in range(4)]))
    y = range_bearing(mean) + _t(rng.normal(size=(4, 2)) * 0.1)
    R = _t(np.diag([0.01, 0.004]))
    m0, c0 = update(mean, cov, y, range_bearing, R)
    m1, c1 = update(mean, cov, y, range_bearing, R, jacobian=range_bearing_jac)
    m2, c2 = update(mean, cov, y, range_bearing, R, jacobian=range_bearing_jac(mean))
    for m, c in ((m1, c1), (m2, c2)):
        assert_close(m, m0, rtol=1e-12, atol=1e-12)
        assert_close(c, c0, rtol=1e-12, atol=1e-12)
    assert (m0 - mean).abs().max() > 1e-3  # the update did something


def test_predict_callable_default_jacobian_equals_analytic():
    rng = np.random.default_rng(5)
    mean = _t(rng.normal(size=(3, 2)))
    cov = _t(np.stack([_spd(rng, 2) for _ in range(3)]))
    Q = _t(np.diag([1e-3, 1e-2]))
    m0, c0 = predict(mean, cov, pendulum_f, Q)
    m1, c1 = predict(mean, cov, pendulum_f, Q, jacobian=pendulum_f_jac)
    assert_close(m1, m0, rtol=0.0, atol=0.0)
    assert_close(c1, c0, rtol=1e-12, atol=1e-12)
    Fm = pendulum_f_jac(mean).numpy()
    ref = Fm @ cov.numpy() @ np.swapaxes(Fm, -1, -2) + Q.numpy()
    assert_close(c0, _t(ref), rtol=1e-12, atol=1e-12)
    assert_close(m0, pendulum_f(mean), rtol=0.0, atol=0.0)


# ------------------------------------------------------------------------------ masks
def _masked_problem(seed=6):
    rng = np.random.default_rng(seed)
    B, n, m = 4, 3, 3
    Hm = rng.normal(size=(m, n))

    def h(x):  # mildly nonlinear
        lin = x @ _t(Hm).mT
        return lin + 0.1 * torch.sin(lin)

    mean = _t(rng.normal(size=(B, n)))
    cov = _t(np.stack([_spd(rng, n) for _ in range(B)]))
    R = _t(_spd(rng, m, 0.5))  # correlated noise, so dropping a row must drop its cross terms
    y = h(mean) + _t(rng.normal(size=(B, m)))
    mask = torch.tensor([[True, False, True], [True, True, True], [False, True, True],
                         [True, True, False]])
    return mean, cov, y, h, R, mask


def test_mask_equals_reduced_problem():
    mean, cov, y, h, R, mask = _masked_problem()
    m_all, c_all = update(mean, cov, y, h, R, mask)
    for i in range(mean.shape[0]):
        idx = mask[i].nonzero().flatten()
        m_i, c_i = update(mean[i:i + 1], cov[i:i + 1], y[i:i + 1, idx],
                          lambda x: h(x)[:, idx], R[idx][:, idx])
        assert_close(m_all[i:i + 1], m_i, **TOL[F64])
        assert_close(c_all[i:i + 1], c_i, **TOL[F64])
    # and the mask mattered: the unmasked update differs
    m_full, _ = update(mean, cov, y, h, R)
    assert (m_full[0] - m_all[0]).abs().max() > 1e-3


def test_nan_observation_acts_as_masked():
    mean, cov, y, h, R, mask = _masked_problem()
    y_nan = torch.where(mask, y, torch.full_like(y, math.nan))
    m0, c0, i0 = update(mean, cov, y, h, R, mask, return_info=True)
    m1, c1, i1 = update(mean, cov, y_nan, h, R, return_info=True)
    assert torch.equal(i1.observed, mask)
    assert_close(m1, m0, rtol=0.0, atol=0.0)
    assert_close(c1, c0, rtol=0.0, atol=0.0)
    assert torch.isfinite(m1).all() and torch.isfinite(c1).all()


def test_masking_everything_leaves_belief_unchanged():
    mean, cov, y, h, R, _ = _masked_problem()
    cov = 0.5 * (cov + cov.mT)
    none = torch.zeros(y.shape, dtype=torch.bool)
    m, c, info = update(mean, cov, y, h, R, none, return_info=True)
    assert_close(m, mean, rtol=0.0, atol=0.0)
    assert_close(c, cov, rtol=0.0, atol=0.0)
    assert_close(info.log_likelihood, torch.zeros(mean.shape[0], dtype=F64), rtol=0.0, atol=0.0)
    m, c = update(mean, cov, torch.full_like(y, math.nan), h, R)
    assert_close(m, mean, rtol=0.0, atol=0.0)
    assert_close(c, cov, rtol=0.0, atol=0.0)


def test_element_with_singular_S_keeps_its_prediction():
    # Element 0 has no uncertainty and noiseless observations: S = 0 is not positive definite.
    mean = torch.tensor([[0.5, -1.0], [0.2, 0.3]], dtype=F64)
    cov = torch.stack([torch.zeros(2, 2, dtype=F64), torch.eye(2, dtype=F64)])
    R = torch.stack([torch.zeros(2, 2, dtype=F64), 0.5 * torch.eye(2, dtype=F64)])
    y = torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=F64)
    m, c, info = update(mean, cov, y, lambda x: x, R, return_info=True)
    assert info.ok.tolist() == [False, True]
    assert_close(m[0], mean[0], rtol=0, atol=0)
    assert_close(c[0], cov[0], rtol=0, atol=0)
    assert_close(m[1], mean[1] + (y[1] - mean[1]) / 1.5, rtol=1e-12, atol=1e-12)
    assert_close(c[1], torch.eye(2, dtype=F64) / 3, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ residual
def _wrap_first(y, y_hat):
    r = y - y_hat
    return torch.cat([torch.remainder(r[:, :1] + math.pi, 2 * math.pi) - math.pi, r[:, 1:]], -1)


def test_residual_wraps_angles():
    mean = torch.tensor([[-math.pi + 0.01, 0.5]], dtype=F64)
    cov = torch.diag(torch.tensor([0.1, 0.2], dtype=F64))[None]
    R = torch.diag(torch.tensor([0.01, 0.05], dtype=F64))
    y = torch.tensor([[math.pi - 0.01, 0.7]], dtype=F64)
    m, c, info = update(mean, cov, y, lambda x: x, R, residual=_wrap_first, return_info=True)
    assert_close(info.innovation, torch.tensor([[-0.02, 0.2]], dtype=F64), rtol=0, atol=1e-12)
    k = torch.tensor([0.1 / 0.11, 0.2 / 0.25], dtype=F64)
    assert_close(m, mean + k * torch.tensor([-0.02, 0.2], dtype=F64), rtol=0, atol=1e-12)
    assert_close(c, torch.diag(torch.tensor([0.1 * 0.01 / 0.11, 0.2 * 0.05 / 0.25],
                                            dtype=F64))[None], rtol=0, atol=1e-12)
    # without the residual the same observation looks ~2π away
    _, _, raw = update(mean, cov, y, lambda x: x, R, return_info=True)
    assert_close(raw.innovation[0, 0], torch.tensor(2 * math.pi - 0.02, dtype=F64), rtol=0,
                 atol=1e-12)


# ------------------------------------------------------------------------------ batching
def _rb_batch(dtype, B=5, seed=7):
    rng = np.random.default_rng(seed)
    mean = _rb_state(B, seed)
    cov = _t(np.stack([_spd(rng, 4, 0.2) for _ in range(B)]))
    y = range_bearing(mean) + _t(rng.normal(size=(B, 2)) * 0.1)
    F_b = _t(np.stack([F_CV + 0.01 * rng.normal(size=(4, 4)) for _ in range(B)]))
    Q_b = _t(np.stack([_spd(rng, 4, 0.01) for _ in range(B)]))
    R_b = _t(np.stack([_spd(rng, 2, 0.02) for _ in range(B)]))
    mask = torch.tensor(rng.random((B, 2)) > 0.2)
    return [t.to(dtype) if t.is_floating_point() else t
            for t in (mean, cov, y, F_b, Q_b, R_b, mask)]


@pytest.mark.parametrize("shared", [True, False], ids=["shared", "per_element"])
def test_predict_batched_equals_one_at_a_time(dtype, shared):
    mean, cov, _, F_b, Q_b, _, _ = _rb_batch(dtype)
    F = F_b[0] if shared else F_b
    Q = Q_b[0] if shared else Q_b
    m_all, c_all = predict(mean, cov, F, Q)
    mf_all, cf_all = predict(mean, cov, _pend4, Q)
    assert m_all.dtype == c_all.dtype == dtype
    for i in range(mean.shape[0]):
        Fi = F if shared else F[i:i + 1]
        Qi = Q if shared else Q[i:i + 1]
        m_i, c_i = predict(mean[i:i + 1], cov[i:i + 1], Fi, Qi)
        assert_close(m_all[i:i + 1], m_i, **TOL[dtype])
        assert_close(c_all[i:i + 1], c_i, **TOL[dtype])
        mf_i, cf_i = predict(mean[i:i + 1], cov[i:i + 1], _pend4, Qi)
        assert_close(mf_all[i:i + 1], mf_i, **TOL[dtype])
        assert_close(cf_all[i:i + 1], cf_i, **TOL[dtype])


def _pend4(x):
    """A nonlinear (B, 4) -> (B, 4) process model (pendulum on the first two coordinates)."""
    return torch.cat([pendulum_f(x[:, :2]), x[:, 2:] + DT * torch.tanh(x[:, :2])], -1)


@pytest.mark.parametrize("shared", [True, False], ids=["shared", "per_element"])
def test_update_batched_equals_one_at_a_time(dtype, shared):
    mean, cov, y, _, _, R_b, mask = _rb_batch(dtype)
    R = R_b[0] if shared else R_b
    m_all, c_all, info = update(mean, cov, y, range_bearing, R, mask, return_info=True)
    assert m_all.dtype == c_all.dtype == dtype
    assert info.ok.all()
    for i in range(mean.shape[0]):
        Ri = R if shared else R[i:i + 1]
        m_i, c_i, info_i = update(mean[i:i + 1], cov[i:i + 1], y[i:i + 1], range_bearing, Ri,
                                  mask[i:i + 1], return_info=True)
        assert_close(m_all[i:i + 1], m_i, **TOL[dtype])
        assert_close(c_all[i:i + 1], c_i, **TOL[dtype])
        assert_close(info.log_likelihood[i:i + 1], info_i.log_likelihood, **TOL[dtype])


# ------------------------------------------------------------------------------ log-likelihood
def test_log_likelihood_equals_scipy_on_observed_rows():
    mean, cov, y, _, _, R_b, _ = _rb_batch(F64, B=4, seed=8)
    mask = torch.tensor([[True, True], [True, False], [False, True], [True, True]])
    _, _, info = update(mean, cov, y, range_bearing, R_b, mask, return_info=True)
    for i in range(4):
        obs = mask[i].numpy()
        x, P = mean[i].numpy(), cov[i].numpy()
        H = range_bearing_jac_np(x)[obs]
        S = H @ P @ H.T + R_b[i].numpy()[np.ix_(obs, obs)]
        r = (y[i].numpy() - range_bearing_np(x))[obs]
        ref = multivariate_normal.logpdf(r, mean=np.zeros(obs.sum()), cov=S)
        assert_close(info.log_likelihood[i], torch.tensor(ref, dtype=F64), rtol=1e-10,
                     atol=1e-10)
        assert_close(info.innovation[i][mask[i]], _t(r), rtol=1e-12, atol=1e-12)
        assert_close(info.innovation[i][~mask[i]], torch.zeros(int((~mask[i]).sum()),
                                                               dtype=F64), rtol=0, atol=0)
    assert torch.equal(info.observed, mask)


# ------------------------------------------------------------------------------ errors
def _lin_problem():
    mean = torch.zeros(2, 3, dtype=F64)
    cov = torch.eye(3, dtype=F64).expand(2, 3, 3).clone()
    H = torch.eye(3, dtype=F64)[:2]
    return mean, cov, torch.zeros(2, 2, dtype=F64), (lambda x: x @ H.mT), torch.eye(2, dtype=F64)


def test_update_wrong_y_shape_names_y():
    mean, cov, y, h, R = _lin_problem()
    with pytest.raises(ShapeError, match=r"^y:"):
        update(mean, cov, y[0], h, R)
    with pytest.raises(ShapeError, match=r"^y:"):
        update(mean, cov, torch.zeros(3, 2, dtype=F64), h, R)


def test_update_mask_errors():
    mean, cov, y, h, R = _lin_problem()
    with pytest.raises(TypeError, match="mask"):
        update(mean, cov, y, h, R, torch.ones(2, 2, dtype=torch.int64))
    with pytest.raises(TypeError, match="mask"):
        update(mean, cov, y, h, R, torch.ones(2, 2, dtype=F64))
    with pytest.raises(ShapeError, match="mask"):
        update(mean, cov, y, h, R, torch.ones(2, 3, dtype=torch.bool))


def test_update_non_psd_R_names_R():
    mean, cov, y, h, R = _lin_problem()
    with pytest.raises(ValueError, match=r"^R:"):
        update(mean, cov, y, h, torch.tensor([[1.0, 0.0], [0.0, -0.5]], dtype=F64))
    with pytest.raises(ValueError, match=r"^R:"):
        update(mean, cov, y, h, torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=F64))
    with pytest.raises(ShapeError, match=r"^R:"):
        update(mean, cov, y, h, torch.eye(3, dtype=F64))


def test_update_callable_h_wrong_output_names_it():
    mean, cov, y, _, R = _lin_problem()
    with pytest.raises(ShapeError, match=r"h\(mean\)"):
        update(mean, cov, y, lambda x: x, R)  # (B, 3), not (B, 2)
    with pytest.raises(ShapeError, match=r"h\(mean\)"):
        update(mean, cov, y, lambda x: x[0, :2], R)  # unbatched


def test_predict_errors_name_the_argument():
    mean, cov, _, _, _ = _lin_problem()
    Q = torch.eye(3, dtype=F64)
    with pytest.raises(ShapeError, match=r"^F:"):
        predict(mean, cov, torch.eye(2, dtype=F64), Q)
    with pytest.raises(ShapeError, match=r"^Q:"):
        predict(mean, cov, torch.eye(3, dtype=F64), torch.eye(2, dtype=F64))
    with pytest.raises(ValueError, match=r"^Q:"):
        predict(mean, cov, torch.eye(3, dtype=F64), -Q)
    with pytest.raises(ShapeError, match=r"F\(mean\)"):
        predict(mean, cov, lambda x: x[:, :2], Q)
    with pytest.raises(ValueError, match=r"^cov:"):
        predict(mean, -cov, torch.eye(3, dtype=F64), Q)


def test_a_gain_for_less_noise_than_the_data_has_gets_its_true_covariance():
    """``cov_R``: the gain is computed for R, the data have noise R_t; the posterior
    covariance is then that gain's error covariance (I-KH)P(I-KH)ᵀ + K R_t Kᵀ (numpy), which a
    Monte-Carlo of prior error and data noise confirms; the mean does not change, unobserved
    rows are ignored, and R_t = R gives the usual posterior."""
    from torchhand.filter.ekf import _update_impl

    rng = np.random.default_rng(7)
    B, n, m = 3, 4, 6
    P = np.stack([_spd(rng, n) for _ in range(B)])
    H = rng.normal(size=(B, m, n))
    r = rng.uniform(0.2, 1.0, size=(B, m))
    rt = r * rng.uniform(1.0, 5.0, size=(B, m))
    mask = np.ones((B, m), bool)
    mask[1, 2] = False
    mean, y, yh = rng.normal(size=(B, n)), rng.normal(size=(B, m)), rng.normal(size=(B, m))
    t = lambda v: torch.as_tensor(v, dtype=F64)  # noqa: E731
    args = (t(mean), t(P), t(y), t(yh), t(H), t(r), torch.as_tensor(mask))
    x0, P0, _ = _update_impl(*args)
    x1, P1, _ = _update_impl(*args, cov_R=t(rt))
    assert_close(x1, x0, rtol=0, atol=1e-12)
    for b in range(B):
        o = mask[b]
        Hb, R, Rt = H[b][o], np.diag(r[b][o]), np.diag(rt[b][o])
        K = P[b] @ Hb.T @ np.linalg.inv(Hb @ P[b] @ Hb.T + R)
        IKH = np.eye(n) - K @ Hb
        ref = IKH @ P[b] @ IKH.T + K @ Rt @ K.T
        assert_close(P1[b], t(ref), rtol=1e-10, atol=1e-12)
        assert_close(P0[b], t(P[b] - K @ Hb @ P[b]), rtol=1e-10, atol=1e-12)
        # Monte-Carlo: the error after the update, prior error e and data noise v
        e = rng.multivariate_normal(np.zeros(n), P[b], size=200_000)
        v = rng.normal(size=(200_000, o.sum())) * np.sqrt(rt[b][o])
        err = e @ IKH.T - v @ K.T
        assert np.abs(np.cov(err.T) - ref).max() < 0.03 * np.abs(ref).max()
    same = _update_impl(*args, cov_R=t(r))[1]
    assert_close(same, P0, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ whitened form
def _whitened_problem(rng, B=5, n=6, m=14):
    P = np.stack([_spd(rng, n) for _ in range(B)])
    P[:, :2] *= 1e-3  # two states known 1000× better than the rest, as shape is after a while
    P[:, :, :2] *= 1e-3
    H = rng.normal(size=(B, m, n))
    var = rng.uniform(0.2, 2.0, size=(B, m))
    mask = rng.uniform(size=(B, m)) > 0.3
    return rng.normal(size=(B, n)), P, rng.normal(size=(B, m)), H, var, mask


@pytest.mark.parametrize("cov_factor", [1.0, 2.5])
def test_whitened_update_equals_the_covariance_form_in_numpy(cov_factor):
    """``_update_whitened`` (solved in the state's dimension, Woodbury) against the textbook
    update written in NumPy on the observed rows alone: ``S = H P Hᵀ + R``, ``K = P Hᵀ S⁻¹``,
    Joseph form with the data's noise ``cov_factor · R``, and scipy's log-density of the
    innovation; with ``need_cov=False`` the same mean."""
    from torchhand.filter.ekf import _update_whitened

    rng = np.random.default_rng(11)
    mean, P, yh, H, var, mask = _whitened_problem(rng)
    t = lambda v: torch.as_tensor(v, dtype=F64)  # noqa: E731
    cov_R = t(var * cov_factor) if cov_factor != 1 else None
    x, Pw, info = _update_whitened(t(mean), t(P), t(yh), t(H), t(var), torch.as_tensor(mask),
                                   cov_R=cov_R)
    x_only, none_P, none_info = _update_whitened(t(mean), t(P), t(yh), t(H), t(var),
                                                 torch.as_tensor(mask), need_cov=False)
    assert none_P is None and none_info is None
    assert_close(x_only, x, rtol=1e-12, atol=1e-12)
    assert info.S is None and bool(info.ok.all())
    for b in range(len(mean)):
        o = mask[b]
        Hb, r = H[b][o], -yh[b][o]
        S = Hb @ P[b] @ Hb.T + np.diag(var[b][o])
        K = P[b] @ Hb.T @ np.linalg.inv(S)
        IKH = np.eye(len(mean[b])) - K @ Hb
        ref_P = IKH @ P[b] @ IKH.T + K @ np.diag(cov_factor * var[b][o]) @ K.T
        assert_close(x[b], t(mean[b] + K @ r), rtol=1e-10, atol=1e-12)
        assert_close(Pw[b], t(ref_P), rtol=1e-8, atol=1e-14)
        gain = np.zeros((len(mean[b]), len(o)))
        gain[:, o] = K
        assert_close(info.gain[b], t(gain), rtol=1e-9, atol=1e-12)
        ref_ll = multivariate_normal.logpdf(r, mean=np.zeros(o.sum()), cov=S)
        assert_close(info.log_likelihood[b], torch.tensor(ref_ll, dtype=F64), rtol=1e-10,
                     atol=1e-9)
    assert torch.equal(info.observed, torch.as_tensor(mask))


def test_whitened_update_equals_the_general_one_batched_and_in_float32():
    """The same numbers as ``_update_impl`` (the (m, m) form) for a batch with many more
    observations than states, in float64 and float32; a non-finite prediction drops its row,
    and an element whose prior has no Cholesky factor keeps its prediction."""
    from torchhand.filter.ekf import _update_impl, _update_whitened

    rng = np.random.default_rng(12)
    mean, P, yh, H, var, mask = _whitened_problem(rng, B=9, n=7, m=40)
    yh[0, 3] = np.nan
    for dtype, tol in ((F64, dict(rtol=1e-9, atol=1e-11)), (torch.float32,
                                                            dict(rtol=2e-3, atol=2e-4))):
        t = lambda v: torch.as_tensor(v, dtype=dtype)  # noqa: E731
        args = (t(mean), t(P)), (t(yh), t(H), t(var), torch.as_tensor(mask))
        ref = _update_impl(*args[0], torch.zeros_like(t(yh)), *args[1])
        got = _update_whitened(*args[0], *args[1])
        for a, b in ((ref[0], got[0]), (ref[1], got[1]), (ref[2].gain, got[2].gain),
                     (ref[2].log_likelihood, got[2].log_likelihood)):
            assert_close(b, a, **tol)
        assert not bool(got[2].observed[0, 3])
    bad = P.copy()
    bad[4] = -np.eye(P.shape[-1])
    t = lambda v: torch.as_tensor(v, dtype=F64)  # noqa: E731
    x, Pw, info = _update_whitened(t(mean), t(bad), t(yh), t(H), t(var), torch.as_tensor(mask))
    assert torch.equal(x[4], t(mean[4])) and torch.equal(Pw[4], t(bad[4]))
    assert not bool(info.ok[4]) and bool(info.ok[:4].all())
    assert torch.equal(info.gain[4], torch.zeros_like(info.gain[4]))
