"""Rotations of a platform: rotation vectors, matrices, quaternions, orientation errors.

Conventions (``docs/DESIGN.md``, "Platform robots"): a rotation vector ``w`` (rad) is the axis
times the angle; ``exp(w)`` is Rodrigues' matrix; a pose ``(r, R)`` maps a platform point ``b``
to ``r + R b``. The orientation error of a measured orientation against a commanded one is
``R_err = R_meas R_cmd^T`` (world frame), reported as ``log(R_err)`` (a rotation vector, its
world-frame components) and its angle. Quaternions are read and written in an order the caller
names (``"wxyz"`` or ``"xyzw"``), never guessed.

Every function is pure JAX (jit-able, vmappable over leading axes) and smooth at the identity:
the small-angle branches are Taylor series, so ``jax.hessian`` of an energy through
:func:`exp_rotvec` is exact at ``w = 0`` (the platform oracle's Newton step takes it there).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "QUATERNION_ORDERS",
    "hat",
    "exp_rotvec",
    "log_rotation",
    "left_jacobian",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "orientation_error_rad",
]

QUATERNION_ORDERS = ("wxyz", "xyzw")
"""The quaternion component orders a file may name (scalar first or last)."""

_SMALL = 1e-6
"""Below this squared angle (rad^2) the Taylor branches are used (their error is ~theta^4)."""


def hat(w: jax.Array) -> jax.Array:
    """(..., 3, 3) the cross-product matrix of ``w`` (..., 3): ``hat(w) @ v == cross(w, v)``."""
    w = jnp.asarray(w)
    z = jnp.zeros_like(w[..., 0])
    rows = [
        jnp.stack([z, -w[..., 2], w[..., 1]], -1),
        jnp.stack([w[..., 2], z, -w[..., 0]], -1),
        jnp.stack([-w[..., 1], w[..., 0], z], -1),
    ]
    return jnp.stack(rows, -2)


def _coefficients(w: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``sin t / t``, ``(1 - cos t) / t^2``, ``(t - sin t) / t^3`` of ``t = |w|``, smooth at 0."""
    t2 = jnp.sum(w * w, axis=-1)
    small = t2 < _SMALL
    safe = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(safe)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / safe)
    c = jnp.where(small, 1.0 / 6.0 - t2 / 120.0, (t - jnp.sin(t)) / (safe * t))
    return a, b, c


def exp_rotvec(w: jax.Array) -> jax.Array:
    """(..., 3, 3) the rotation matrix of rotation vectors ``w`` (..., 3) (rad), Rodrigues.

    Example:
      >>> R = exp_rotvec(jnp.array([0.0, 0.0, jnp.pi / 2]))
      >>> [round(float(v), 6) for v in R @ jnp.array([1.0, 0.0, 0.0])]
      [0.0, 1.0, 0.0]
    """
    w = jnp.asarray(w)
    a, b, _ = _coefficients(w)
    k = hat(w)
    eye = jnp.eye(3, dtype=w.dtype)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def left_jacobian(w: jax.Array) -> jax.Array:
    """(..., 3, 3) SO(3)'s left Jacobian at ``w``: ``exp(w + d) = exp(J d) exp(w)`` to first order.

    The gradient of a function of ``exp(w) R0`` in ``w`` is ``J^T`` times its gradient in a
    world-frame rotation of the pose (the torque, with a minus sign).
    """
    w = jnp.asarray(w)
    _, b, c = _coefficients(w)
    k = hat(w)
    eye = jnp.eye(3, dtype=w.dtype)
    return eye + b[..., None, None] * k + c[..., None, None] * (k @ k)


def log_rotation(rot: jax.Array) -> jax.Array:
    """(..., 3) the rotation vector (rad) of rotation matrices ``rot`` (..., 3, 3).

    Exact for angles up to just below pi (the quaternion route: no loss of precision near 0).
    """
    q = matrix_to_quaternion(rot, order="wxyz")
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)  # the short way round
    v = q[..., 1:]
    s = jnp.linalg.norm(v, axis=-1)
    angle = 2.0 * jnp.arctan2(s, q[..., 0])
    scale = jnp.where(s < 1e-12, 2.0 / jnp.maximum(q[..., 0], 1e-30), angle / jnp.maximum(s, 1e-30))
    return v * scale[..., None]


def quaternion_to_matrix(q: jax.Array, *, order: str) -> jax.Array:
    """(..., 3, 3) rotation matrices of quaternions ``q`` (..., 4), normalised first.

    Args:
      q: quaternions.
      order: ``"wxyz"`` (scalar first) or ``"xyzw"`` (scalar last).
    """
    if order not in QUATERNION_ORDERS:
        raise ValueError(f"quaternion order must be one of {QUATERNION_ORDERS}, got {order!r}")
    q = jnp.asarray(q)
    if order == "xyzw":
        q = jnp.concatenate([q[..., 3:], q[..., :3]], axis=-1)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ]
    return jnp.stack(rows, -2)


def matrix_to_quaternion(rot: jax.Array, *, order: str) -> jax.Array:
    """(..., 4) unit quaternions of rotation matrices (..., 3, 3), scalar part >= 0.

    Shepperd's method: the largest of the four squared components is computed first, so no
    branch divides by a small number.
    """
    if order not in QUATERNION_ORDERS:
        raise ValueError(f"quaternion order must be one of {QUATERNION_ORDERS}, got {order!r}")
    m = jnp.asarray(rot)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    cands = jnp.stack(
        [
            jnp.stack(
                [
                    1 + m00 + m11 + m22,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            jnp.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m00 - m11 - m22,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            jnp.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m00 + m11 - m22,
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            jnp.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        -2,
    )  # (..., 4, 4): row k is 4 q_k q
    diag = jnp.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )
    k = jnp.argmax(diag, axis=-1)
    row = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = row / jnp.linalg.norm(row, axis=-1, keepdims=True)
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)
    return q if order == "wxyz" else jnp.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def orientation_error_rad(rot_measured: jax.Array, rot_commanded: jax.Array) -> jax.Array:
    """(..., 3) ``log(R_meas R_cmd^T)``: the orientation error's world-frame rotation vector (rad).

    Its norm is the error angle; ``mae_rot_mrad`` is the mean angle in mrad.
    """
    r_err = rot_measured @ jnp.swapaxes(rot_commanded, -1, -2)
    return log_rotation(r_err)
