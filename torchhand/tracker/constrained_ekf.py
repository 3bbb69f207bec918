"""The constrained EKF tracker of digest §4.2: predict -> truncate -> update, batched.

One step for a batch of B sequences::

    (x̄, P̄) = predict(x, P)                   eq. 3, 5
    (x̄, P̄) = truncate(x̄, P̄; lower <= A x <= upper)   eqs. 19-27, rows in model order
    (x, P)  = update(x̄, P̄, y_t)              eqs. 17-18, h linearised at the truncated mean

With ``config.truncate = False`` the same code is the plain EKF.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..core import check_shape, symmetrize
from ..core.linalg import matvec
from ..filter.ekf import _update_impl
from ..filter.truncation import _truncate_impl
from ..model.hand import HandModel
from .config import TrackerConfig
from .process import process_noise, quaternion_noise, retract_quaternion

__all__ = ["ConstrainedEKF", "Track", "initial_belief"]


@dataclass
class Track:
    """Filtered estimates of B sequences over T frames."""

    mean: Tensor  # (B, T, n)
    cov: Tensor  # (B, T, n, n)
    log_likelihood: Tensor  # (B, T) of each frame's observation under the prediction

    @property
    def std(self) -> Tensor:
        """(B, T, n) marginal standard deviations."""
        return self.cov.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt()


def check_run_inputs(model: HandModel, y: Tensor, mean0: Tensor, cov0: Tensor,
                     visible: Tensor | None) -> dict[str, int]:
    """Shapes of a whole-sequence run: y (B, T, m), mean0 (B, n), cov0 (B, n, n), visible
    (B, T, C) or None; returns the bound sizes."""
    obs = model.observation
    dims = check_shape(y, "B T m", name="y", dims={"m": obs.m})
    check_shape(mean0, "B n", name="mean0", dims={"B": dims["B"], "n": model.n})
    check_shape(cov0, "B n n", name="cov0", dims={"B": dims["B"], "n": model.n})
    if visible is not None:
        check_shape(visible, "B T C", name="visible",
                    dims={"B": dims["B"], "T": dims["T"], "C": obs.n_components})
    return dims


def initial_belief(model: HandModel, pose: Tensor, shape: Tensor, cfg: TrackerConfig
                   ) -> tuple[Tensor, Tensor]:
    """A diagonal initial belief from a rough pose and a rough shape.

    Args:
        pose: (B, 6 + 2J) translation, quaternion, angles (rad), velocities (rad/frame).
        shape: (B, S + 3) or (S + 3,) link lengths and palm size, px (S + 4 with the palm's
            corner cut where the model estimates it).

    Returns:
        ``(mean (B, n), cov (B, n, n))`` with the ``init_*`` stds of ``cfg``.
    """
    L = model.layout
    B = pose.shape[0]
    mean = torch.cat([pose, shape.to(pose).expand(B, -1)], -1)
    std = pose.new_zeros(L.n)
    std[L.t] = cfg.init_translation_std
    std[L.q] = cfg.init_quat_std
    std[L.theta] = math.radians(cfg.init_angle_std_deg)
    std[L.dtheta] = math.radians(cfg.init_velocity_std_deg)
    std[L.r] = cfg.init_length_std
    std[L.palm] = cfg.init_palm_std
    std[L.corner] = cfg.init_corner_std
    cov = torch.diag_embed(std**2).expand(B, -1, -1).clone()
    size = cfg.init_size_std * mean[:, L.shape]  # (B, S + 3) common-size direction
    size[:, L.corner.start - L.r.start:L.corner.stop - L.r.start] = 0  # rc: a fraction
    cov[:, L.shape, L.shape] += size.unsqueeze(-1) * size.unsqueeze(-2)
    return mean, cov


class ConstrainedEKF:
    """Tracks pose and shape of B sequences at once with the model's constraints.

    Args:
        model: the hand (layout, constraints, observation model).
        config: noise levels and truncation settings.
        rows: (m',) indices of the observation rows this filter ever uses, or None for all.
            Inputs that never fill some rows (keypoints alone leave every line unobserved)
            run a smaller innovation; the result equals the full one with those rows hidden.
    """

    def __init__(self, model: HandModel, config: TrackerConfig = TrackerConfig(),
                 rows: Tensor | None = None):
        self.model, self.config = model, config
        self._consts: dict = {}
        m = model.observation.m
        self.rows = None if rows is None else torch.as_tensor(rows, dtype=torch.long)
        if self.rows is not None and (self.rows.dim() != 1 or not len(self.rows)
                                      or self.rows.min() < 0 or self.rows.max() >= m):
            raise ValueError(f"rows: expected a non-empty 1-d index into the {m} observation "
                             f"rows, got {rows!r}")

    def _tensors(self, like: Tensor):
        key = (like.dtype, like.device)
        if key not in self._consts:
            L, cfg, obs = self.model.layout, self.config, self.model.observation
            kw = dict(dtype=like.dtype, device=like.device)
            Q = process_noise(L, cfg, **kw)
            A, upper, lower = self.model.constraints.tensors(like)
            r = obs.row_std(cfg.point_std, cfg.angle_std, cfg.rho_std, **kw)
            self._consts[key] = (Q, A, upper, lower, r**2)  # R diagonal, as a vector
        return self._consts[key]

    def truncated(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor]:
        """The belief ``(B, n), (B, n, n)`` truncated by the model's constraints (eqs. 19-27),
        skipping rows farther out than ``config.skip_above``."""
        _, A, upper, lower, _ = self._tensors(mean)
        if not A.shape[0]:
            return mean, cov
        B = mean.shape[0]
        return _truncate_impl(mean, cov, A.expand(B, -1, -1), upper.expand(B, -1),
                              lower.expand(B, -1), self.config.skip_above)

    def reported(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor]:
        """The belief as a frame's estimate is reported: :meth:`truncated` where
        ``config.report_truncated``, else as given."""
        return self.truncated(mean, cov) if self.config.report_truncated else (mean, cov)

    def predict(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor]:
        """The motion model (eqs. 3, 5): ``(B, n), (B, n, n)`` -> the prediction."""
        Q, *_ = self._tensors(mean)
        B = mean.shape[0]
        Qb = Q.expand(B, -1, -1).clone()
        L = self.model.layout
        Qb[:, L.q, L.q] = quaternion_noise(mean[:, L.q], self.config)
        FP = self.transition(cov, -2)
        return self.transition(mean, -1), symmetrize(self.transition(FP, -1) + Qb)

    def transition(self, t: Tensor, dim: int) -> Tensor:
        """The motion model's ``F`` applied along ``dim`` of ``t`` (F x: dim -1 of (B, n);
        F P Fᵀ: dims -2 then -1): F = I + (θ ← θ̇) is a 0/1 matrix (with ``velocity_keep``
        ρ < 1 the velocity entries scaled by ρ first), so each joint angle's entry gains its
        velocity's, O(n²) instead of a dense n³ product."""
        L = self.model.layout
        out = t.clone()
        rho = self.config.velocity_keep
        v = t.narrow(dim, L.dtheta.start, L.dtheta.stop - L.dtheta.start)
        if rho != 1:
            v = v * rho
            out.narrow(dim, L.dtheta.start, L.dtheta.stop - L.dtheta.start).copy_(v)
        out.narrow(dim, L.theta.start, L.theta.stop - L.theta.start).add_(v)
        return out

    def correct(self, mean: Tensor, cov: Tensor, y: Tensor, visible: Tensor | None,
                noise_var: Tensor | None = None, start: Tensor | None = None
                ) -> tuple[Tensor, Tensor, Tensor]:
        """Truncate a prediction by the constraints, then the (iterated) update with ``y``.

        Args:
            mean: (B, n); cov: (B, n, n) the prediction.
            y: (B, m) observations (NaN = not observed).
            visible: (B, C) bool component visibility, or None.
            noise_var: (B, m) per-row observation variances for this frame (e.g. from a
                feature extractor), or None for the config's.
            start: (B, n) where the iterated update first linearises h (e.g. a coarse
                match), or None for the (truncated) prediction. The prior stays the prediction.

        Returns:
            ``(mean, cov, log_likelihood (B,))``.
        """
        R = self._tensors(mean)[4]
        R = R.expand(mean.shape[0], -1) if noise_var is None else noise_var.to(mean)
        if self.config.truncate:
            mean, cov = self.truncated(mean, cov)
        obs = self.model.observation
        sel = self.rows
        residual = obs.residual
        if sel is not None:
            y, R = y[:, sel], R[:, sel]
            residual = lambda a, b: obs.residual(a, b, sel)  # noqa: E731
        prior_mean, prior_cov, x_lin = mean, cov, mean if start is None else start.to(mean)
        for it in range(self.config.iterations):  # iterated EKF: relinearise at the new mean
            y_hat, H, ell = obs.value_and_jacobian(x_lin)
            if it == 0:  # which lines have a direction is decided once, at the prediction
                use = obs.usable_from_lengths(ell, self.config.min_line_px)  # (B, C)
                if visible is not None:
                    use = use & visible
                rows = obs.rows(use)
                if sel is not None:
                    rows = rows[:, sel]
            if sel is not None:
                y_hat, H = y_hat[:, sel], H[:, sel]
            # h linearised at x_lin, evaluated at the prior mean: h(x_lin) + H (x̄ - x_lin)
            y_lin = y_hat + matvec(H, prior_mean - x_lin)
            last = it == self.config.iterations - 1  # inner iterations move the mean only
            x_lin, cov, info = _update_impl(prior_mean, prior_cov, y, y_lin, H, R, rows,
                                            residual, need_cov=last)
            x_lin = self.retract(prior_mean, x_lin)
        return x_lin, cov, info.log_likelihood

    def retract(self, prior: Tensor, post: Tensor) -> Tensor:
        """``post (B, n)`` with its quaternion's rotation step kept off the scale
        (:func:`retract_quaternion`)."""
        qs = self.model.layout.q
        out = post.clone()
        out[:, qs] = retract_quaternion(prior[:, qs], post[:, qs])
        return out

    def step(self, mean: Tensor, cov: Tensor, y: Tensor, visible: Tensor | None,
             predict: bool = True) -> tuple[Tensor, Tensor, Tensor]:
        """One frame for the batch: :meth:`predict` (unless ``predict=False``, for a prior
        that is already the first frame's), then :meth:`correct`.

        Args:
            mean: (B, n); cov: (B, n, n) the previous posterior (or the prior).
            y: (B, m) observations (NaN = not observed).
            visible: (B, C) bool component visibility, or None.

        Returns:
            ``(mean, cov, log_likelihood (B,))``.
        """
        if predict:
            mean, cov = self.predict(mean, cov)
        return self.correct(mean, cov, y, visible)

    def constraint_rows(self, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(A (K, n), upper (K,), lower (K,))`` in ``like``'s dtype and device."""
        _, A, upper, lower, _ = self._tensors(like)
        return A, upper, lower

    def run(self, y: Tensor, mean0: Tensor, cov0: Tensor, visible: Tensor | None = None,
            keep_cov: bool = True) -> Track:
        """Filter whole sequences.

        Args:
            y: (B, T, m) observations.
            mean0: (B, n), cov0: (B, n, n) belief before the first frame.
            visible: (B, T, C) bool or None.
            keep_cov: store every frame's covariance (else only its diagonal).

        Returns:
            A :class:`Track`.
        """
        dims = check_run_inputs(self.model, y, mean0, cov0, visible)
        y = y.to(mean0.dtype)
        means, covs, lls = [], [], []
        mean, cov = mean0, cov0
        for t in range(dims["T"]):
            mean, cov, ll = self.step(mean, cov, y[:, t], None if visible is None else visible[:, t],
                                      predict=t > 0)
            m, c = self.reported(mean, cov)
            means.append(m)
            covs.append(c if keep_cov else torch.diag_embed(c.diagonal(dim1=-2, dim2=-1)))
            lls.append(ll)
        return Track(torch.stack(means, 1), torch.stack(covs, 1), torch.stack(lls, 1))
