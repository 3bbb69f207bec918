"""Shared checks, errors and small linear-algebra helpers."""

from .angles import wrap_angle
from .checks import (as_batched, check_config_numbers, check_float, check_same_device,
                     check_shape)
from .errors import ConstraintError, DeviceError, DTypeError, ModelFileError, ShapeError
from .linalg import symmetrize

__all__ = [
    "ShapeError", "DTypeError", "DeviceError", "ModelFileError", "ConstraintError",
    "check_shape", "check_float", "check_same_device", "as_batched", "symmetrize",
    "check_config_numbers", "wrap_angle",
]
