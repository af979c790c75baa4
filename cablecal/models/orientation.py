"""The orientation error of a dataset's rows: what an orientation error model learns.

Conventions of ``../shared/notes/platforms.md``: ``R_err = R_meas R_cmd^T`` (world frame), its
rotation vector ``w = log R_err`` (rad) is the error; a correction table stores the predicted
``w`` (3 columns) and the controller commands ``exp(-w) R_cmd``. A model's residual on a row is
the rotation left after that correction, ``log(exp(w) exp(-w_pred))`` (the angle between the
measured orientation and the predicted one, ``exp(w_pred) R_cmd``).

``R_cmd`` is the row's ``target_rx,target_ry,target_rz`` where the file has them, else the
commanded orientation of the robot that simulated it (the sidecar's
``robot.platform.command_rotvec_rad``); a file with measured orientations and neither is
refused: its commanded orientation is not known, and cablecal does not guess it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.data.orientation import (
    MEASURED_ROT_COLUMNS,
    TARGET_ROT_COLUMNS,
    matrix_to_rotvec,
    rotvec_to_matrix,
)
from cablecal.errors import InputError

__all__ = [
    "CORRECTION_COLUMNS",
    "has_orientation",
    "commanded_rotvec_rad",
    "orientation_errors_rad",
    "compose_rotvecs",
    "residual_rad",
]

CORRECTION_COLUMNS = ("correction_rx", "correction_ry", "correction_rz")
"""A table's orientation columns: the predicted error ``w`` (rad) at the target; the controller
commands ``exp(-w) R_cmd``."""


def has_orientation(data: Any) -> bool:
    """The dataset carries the measured orientation (``measured_rx,measured_ry,measured_rz``)."""
    return getattr(data, "measured_rot_rad", None) is not None


def commanded_rotvec_rad(data: Any) -> np.ndarray:
    """(N, 3) each row's commanded orientation (rotation vector, rad).

    Raises:
      InputError: neither ``target_rx,target_ry,target_rz`` columns nor a sidecar that names
        the robot's commanded orientation.
    """
    if data.target_rot_rad is not None:
        return np.asarray(data.target_rot_rad, dtype=np.float64)
    platform = (data.meta.get("robot") or {}).get("platform") or {}
    w = platform.get("command_rotvec_rad")
    if w is None:
        raise InputError(
            f"{data.source}: columns '{','.join(MEASURED_ROT_COLUMNS)}' come without the "
            f"commanded orientation: add columns '{','.join(TARGET_ROT_COLUMNS)}' (rotation "
            "vectors, rad, robot frame) or the sidecar of the robot that was commanded"
        )
    return np.broadcast_to(np.asarray(w, dtype=np.float64), (len(data), 3)).copy()


def orientation_errors_rad(data: Any) -> np.ndarray:
    """(N, 3) ``log(R_meas R_cmd^T)`` of every row (rad, world frame).

    Raises:
      InputError: no measured orientation, or no commanded one (:func:`commanded_rotvec_rad`).
    """
    if not has_orientation(data):
        raise InputError(f"{data.source}: no columns '{','.join(MEASURED_ROT_COLUMNS)}'")
    cmd = rotvec_to_matrix(commanded_rotvec_rad(data))
    meas = rotvec_to_matrix(data.measured_rot_rad)
    return matrix_to_rotvec(meas @ np.swapaxes(cmd, -1, -2))


def compose_rotvecs(a_rad: np.ndarray, b_rad: np.ndarray) -> np.ndarray:
    """(N, 3) ``log(exp(a) exp(b))`` (rad)."""
    return matrix_to_rotvec(rotvec_to_matrix(a_rad) @ rotvec_to_matrix(b_rad))


def residual_rad(error_rad: np.ndarray, predicted_rad: np.ndarray) -> np.ndarray:
    """(N, 3) what a correction by ``predicted_rad`` leaves of ``error_rad``:
    ``log(exp(w) exp(-w_pred))`` (rad; ``w - w_pred`` to first order)."""
    return compose_rotvecs(error_rad, -np.asarray(predicted_rad, dtype=np.float64))
