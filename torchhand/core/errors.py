"""Error types. Each derives from a builtin so ``except ValueError`` still works."""

from __future__ import annotations

__all__ = ["ShapeError", "DTypeError", "DeviceError", "ModelFileError", "ConstraintError"]


class ShapeError(ValueError):
    """A tensor argument has the wrong shape."""


class DTypeError(TypeError):
    """A tensor argument has the wrong dtype."""


class DeviceError(ValueError):
    """Tensor arguments live on different devices."""


class ModelFileError(ValueError):
    """A model file is missing a field, has an unknown one, or a bad value."""


class ConstraintError(ValueError):
    """A constraint is malformed, refers to an unknown parameter, or is infeasible."""
