"""Error metrics of residuals (m in, mm out): the paper's per-axis MAE and honest companions.

``mae_mm`` is the mean over x, y, z of absolute errors (the paper's metric, sklearn's
``mean_absolute_error``); ``euclid_mm`` is the mean Euclidean error (about 2x larger);
``p95_mm`` and ``max_mm`` are the 95th percentile and maximum of the Euclidean error.
:func:`rotation_metrics` summarises orientation errors (rotation vectors, rad in, mrad out).
"""

from __future__ import annotations

import numpy as np

__all__ = ["METRIC_KEYS", "ROTATION_KEYS", "error_metrics", "rotation_metrics"]

METRIC_KEYS = ("mae_mm", "euclid_mm", "p95_mm", "max_mm", "mae_x_mm", "mae_y_mm", "mae_z_mm")
ROTATION_KEYS = (
    "mae_rot_mrad",
    "max_rot_mrad",
    "mae_rot_x_mrad",
    "mae_rot_y_mrad",
    "mae_rot_z_mrad",
)


def error_metrics(residual_m: np.ndarray) -> dict[str, float]:
    """Summaries of residual errors.

    Args:
      residual_m: (N, 3) residuals (m), e.g. ``target - measured``.

    Returns:
      Dict with the keys of :data:`METRIC_KEYS` (mm) and ``n``.

    Example:
      >>> error_metrics(np.array([[0.003, 0.0, -0.004]]))["euclid_mm"]
      5.0
    """
    r = np.asarray(residual_m, dtype=np.float64).reshape(-1, 3) * 1e3
    if r.shape[0] == 0:
        raise ValueError("error_metrics needs at least one residual")
    eu = np.linalg.norm(r, axis=1)
    axis = np.abs(r).mean(axis=0)
    return {
        "n": int(r.shape[0]),
        "mae_mm": float(np.abs(r).mean()),
        "euclid_mm": float(eu.mean()),
        "p95_mm": float(np.percentile(eu, 95)),
        "max_mm": float(eu.max()),
        "mae_x_mm": float(axis[0]),
        "mae_y_mm": float(axis[1]),
        "mae_z_mm": float(axis[2]),
    }


def rotation_metrics(err_rotvec_rad: np.ndarray) -> dict[str, float]:
    """Summaries of orientation errors.

    Args:
      err_rotvec_rad: (N, 3) error rotation vectors (rad), ``log(R_meas R_cmd^T)`` (world-frame
        components; ``cablecal.rotation.orientation_error_rad``).

    Returns:
      Dict with ``n`` and the keys of :data:`ROTATION_KEYS` (mrad): ``mae_rot_mrad`` the mean
      error angle, ``max_rot_mrad`` the largest, ``mae_rot_x_mrad``.. the mean |component|.

    Example:
      >>> rotation_metrics(np.array([[0.003, 0.0, -0.004]]))["mae_rot_mrad"]
      5.0
    """
    w = np.asarray(err_rotvec_rad, dtype=np.float64).reshape(-1, 3) * 1e3
    if w.shape[0] == 0:
        raise ValueError("rotation_metrics needs at least one error")
    angle = np.linalg.norm(w, axis=1)
    axis = np.abs(w).mean(axis=0)
    return {
        "n": int(w.shape[0]),
        "mae_rot_mrad": float(angle.mean()),
        "max_rot_mrad": float(angle.max()),
        "mae_rot_x_mrad": float(axis[0]),
        "mae_rot_y_mrad": float(axis[1]),
        "mae_rot_z_mrad": float(axis[2]),
    }
