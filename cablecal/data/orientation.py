"""Orientations in datasets: the rotation-vector columns and their NumPy float64 rotations.

A dataset may carry the platform's orientation as rotation vectors (rad, robot frame,
world-frame components, ``R = exp(w)``): ``measured_rx,measured_ry,measured_rz`` (measured) and
``target_rx,target_ry,target_rz`` (commanded; absent = the robot's own commanded orientation).
Each triple comes whole or not at all, and ``|w| <= pi``.

The rotations here are the float64 NumPy twins of :mod:`cablecal.rotation` (which is JAX, in
float32 unless a caller turns float64 on): a file is read and written in float64 without
starting JAX. Quaternions are read in the order the caller names, never guessed.
"""

from __future__ import annotations

import math

import numpy as np

from cablecal.errors import InputError

__all__ = [
    "MEASURED_ROT_COLUMNS",
    "TARGET_ROT_COLUMNS",
    "QUATERNION_ORDERS",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "quaternion_to_matrix",
    "rotate_rotvecs",
    "check_rotvecs",
]

MEASURED_ROT_COLUMNS = ("measured_rx", "measured_ry", "measured_rz")
TARGET_ROT_COLUMNS = ("target_rx", "target_ry", "target_rz")
QUATERNION_ORDERS = ("wxyz", "xyzw")
"""As :data:`cablecal.rotation.QUATERNION_ORDERS`: scalar first or last."""
PI_TOL = 1e-9
"""A written rotation vector of angle pi may read back this much (rad) above it."""


def _hat(w: np.ndarray) -> np.ndarray:
    z = np.zeros_like(w[..., 0])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """(..., 3, 3) Rodrigues' rotation matrices of rotation vectors ``w`` (..., 3) (rad)."""
    w = np.asarray(w, dtype=np.float64)
    t2 = np.sum(w * w, axis=-1)
    small = t2 < 1e-8
    t = np.sqrt(np.where(small, 1.0, t2))
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / np.where(small, 1.0, t2))
    k = _hat(w)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _quaternion_wxyz(m: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w >= 0) of rotation matrices, by Shepperd's method."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    a, b, c = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    d, e, f = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    diag = [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22]
    cands = np.stack(  # row k is 4 q_k q
        [
            np.stack([diag[0], a, b, c], -1),
            np.stack([a, diag[1], d, e], -1),
            np.stack([b, d, diag[2], f], -1),
            np.stack([c, e, f, diag[3]], -1),
        ],
        -2,
    )
    k = np.argmax(np.stack(diag, -1), axis=-1)
    row = np.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = row / np.linalg.norm(row, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def matrix_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (rad, angle in [0, pi]) of rotation matrices (..., 3, 3)."""
    q = _quaternion_wxyz(np.asarray(rot, dtype=np.float64))
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    scale = np.where(s < 1e-12, 2.0 / np.maximum(q[..., 0], 1e-30), angle / np.maximum(s, 1e-30))
    return v * scale[..., None]


def quaternion_to_matrix(q: np.ndarray, *, order: str) -> np.ndarray:
    """(..., 3, 3) rotation matrices of quaternions (..., 4) in ``order``, normalised first."""
    if order not in QUATERNION_ORDERS:
        raise InputError(f"unknown {order!r}; choose wxyz or xyzw", param="quaternion_order")
    q = np.asarray(q, dtype=np.float64)
    if order == "xyzw":
        q = np.concatenate([q[..., 3:], q[..., :3]], axis=-1)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rotate_rotvecs(rotation: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(N, 3) the rotation vectors of ``rotation @ exp(w)``: orientations ``w`` (N, 3) seen from
    a frame turned by ``rotation`` (3, 3) (a registration's ``R_robot = R_reg R_tracker``)."""
    return matrix_to_rotvec(np.asarray(rotation, dtype=np.float64) @ rotvec_to_matrix(w))


def check_rotvecs(src: str, columns: tuple[str, ...], w: np.ndarray, lines=None) -> None:
    """Refuse non-finite rotation vectors and any whose angle is beyond pi (not radians).

    Args:
      src: the file named in the message.
      columns: the triple's column names.
      w: (N, 3) rotation vectors (rad).
      lines: (N,) 1-based source lines, or None (the row's index is named).

    Raises:
      InputError: naming the file, the line and the columns.
    """
    w = np.asarray(w, dtype=np.float64).reshape(-1, 3)
    angle = np.linalg.norm(w, axis=1)
    bad = np.flatnonzero(~np.isfinite(angle) | (angle > math.pi + PI_TOL))
    if len(bad):
        i = int(bad[0])
        where = f"{src}:{lines[i]}" if lines is not None else f"{src}: row {i + 1}"
        raise InputError(
            f"{where}: columns '{','.join(columns)}': |w| = {angle[i]:g} is no rotation vector "
            f"in rad (its angle must be finite and at most pi; degrees?)"
        )
