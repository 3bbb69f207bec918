"""The named parameter layout: which slice of one state vector holds what.

State (digest eq. 2), in this order::

    x = (tx, ty,  q0..q3,  theta.., dtheta..,  r..,  rw, rh, rd [, rc])

``t`` is the image translation (the wrist, px); ``q`` the unnormalised quaternion
(w, x, y, z) carrying rotation and weak-perspective scale ``|q|²``; angles in radians,
velocities in radians per frame. Only joint angles carry velocities (the digest's caveat at
eq. 5: ``t`` and ``q`` follow a random walk). Pose = (t, q, theta, dtheta); shape = (r, palm,
and ``rc`` where the model file estimates the palm's corner cut: a fraction, not px,
:mod:`torchhand.model.palm`).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from ..core.errors import ModelFileError

__all__ = ["ParameterLayout"]


@dataclass(frozen=True)
class ParameterLayout:
    names: tuple[str, ...]
    t: slice
    q: slice
    theta: slice
    dtheta: slice
    r: slice
    palm: slice
    corner: slice  # (rc,) or empty

    @classmethod
    def build(cls, joint_names: list[str], link_names: list[str],
              corner: bool = False) -> "ParameterLayout":
        J, L = len(joint_names), len(link_names)
        names = (["tx", "ty", "q0", "q1", "q2", "q3"] + list(joint_names)
                 + [f"d{j}" for j in joint_names] + list(link_names) + ["rw", "rh", "rd"]
                 + (["rc"] if corner else []))
        o = 6
        p = o + 2 * J + L
        return cls(tuple(names), slice(0, 2), slice(2, 6), slice(o, o + J),
                   slice(o + J, o + 2 * J), slice(o + 2 * J, p), slice(p, p + 3),
                   slice(p + 3, p + 3 + int(corner)))

    @property
    def n(self) -> int:
        return len(self.names)

    @property
    def pose(self) -> slice:
        """Time-varying part: t, q, theta, dtheta."""
        return slice(0, self.dtheta.stop)

    @property
    def shape(self) -> slice:
        """Time-invariant part: link lengths, palm dimensions (and its corner cut)."""
        return slice(self.r.start, self.corner.stop)

    def index(self, name: str) -> int:
        """Position of a parameter in the state vector, e.g. ``layout.index("r13")``."""
        try:
            return self._lookup[name]
        except KeyError:
            close = difflib.get_close_matches(str(name), self.names, n=4, cutoff=0.5)
            hint = f"did you mean {', '.join(close)}? " if close else ""
            raise KeyError(f"unknown parameter {name!r}; {hint}(all {self.n}: layout.names)") \
                from None

    def indices(self, names: list[str]) -> list[int]:
        return [self.index(n) for n in names]

    def is_angle(self, name: str) -> bool:
        i = self.index(name)
        return self.theta.start <= i < self.dtheta.stop

    @property
    def _lookup(self) -> dict[str, int]:
        d = self.__dict__.get("_lookup_cache")
        if d is None:
            d = {n: i for i, n in enumerate(self.names)}
            if len(d) != len(self.names):
                raise ModelFileError(f"duplicate parameter names in {self.names}")
            object.__setattr__(self, "_lookup_cache", d)
        return d
