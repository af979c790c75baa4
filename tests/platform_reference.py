"""An independent platform statics for the tests: NumPy energy, SciPy minimisation.

Nothing of ``cablecal`` is used: the pose is parametrised by absolute ZYX Euler angles (the
oracle works in re-centred rotation vectors), the energy is written out in NumPy with straight
elastic tension-only cables, its gradient is the complex-step derivative (exact to rounding)
and SciPy's BFGS minimises it.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

G = 9.81


def euler_zyx(a: np.ndarray) -> np.ndarray:
    """R = Rz(a0) Ry(a1) Rx(a2); complex-safe."""
    cz, sz = np.cos(a[0]), np.sin(a[0])
    cy, sy = np.cos(a[1]), np.sin(a[1])
    cx, sx = np.cos(a[2]), np.sin(a[2])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]], dtype=a.dtype)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]], dtype=a.dtype)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]], dtype=a.dtype)
    return rz @ ry @ rx


def matrix_to_euler_zyx(rot: np.ndarray) -> np.ndarray:
    return np.array(
        [
            np.arctan2(rot[1, 0], rot[0, 0]),
            -np.arcsin(np.clip(rot[2, 0], -1, 1)),
            np.arctan2(rot[2, 1], rot[2, 2]),
        ]
    )


def energy(x, anchors, attach, rest, ea, com, mass):
    """E of the pose x = (r, euler) (complex-safe)."""
    r, rot = x[:3], euler_zyx(x[3:])
    p = r + attach @ rot.T
    d = p - anchors
    ell = np.sqrt(np.sum(d * d, axis=1))
    s = ell - rest
    s = np.where(s.real > 0, s, 0.0)
    return 0.5 * np.sum(ea / rest * s * s) + mass * G * (r + rot @ com)[2]


def gradient(x, *args):
    h = 1e-30
    g = np.empty(6)
    for i in range(6):
        xc = x.astype(complex)
        xc[i] += 1j * h
        g[i] = energy(xc, *args).imag / h
    return g


def rest_pose(r0, rot0, anchors, attach, rest, ea, com, mass):
    """The minimum of E near (r0, rot0): (r, R, gradient norm)."""
    args = (anchors, attach, rest, ea, com, mass)
    x0 = np.concatenate([r0, matrix_to_euler_zyx(rot0)])
    best = minimize(
        energy, x0, args=args, jac=gradient, method="BFGS", options={"gtol": 1e-9, "maxiter": 5000}
    )
    # polish with Newton on the complex-step gradient (finite-difference Hessian)
    x = best.x
    for _ in range(6):
        g = gradient(x, *args)
        hess = np.empty((6, 6))
        for i in range(6):
            e = np.zeros(6)
            e[i] = 1e-6
            hess[:, i] = (gradient(x + e, *args) - gradient(x - e, *args)) / 2e-6
        x = x - np.linalg.solve(0.5 * (hess + hess.T), g)
    return x[:3], euler_zyx(x[3:]), float(np.linalg.norm(gradient(x, *args)))
