"""Model-agnostic batched filtering: EKF predict/update and constraint truncation.

Beliefs are Gaussians ``mean (B, n)``, ``cov (B, n, n)``; nothing here knows about hands.
"""

from .consider import carry_bias_gain, persistent_cov, update_bias_gain
from .ekf import UpdateInfo, batched_jacobian, predict, update
from .truncation import normalized_distances, truncate
from .truncnorm import truncnorm_moments

__all__ = ["predict", "update", "truncate", "normalized_distances", "truncnorm_moments",
           "batched_jacobian", "UpdateInfo", "carry_bias_gain", "persistent_cov",
           "update_bias_gain"]
