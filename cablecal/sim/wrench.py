"""Wrench feasibility of a fully-constrained platform: the structure matrix and the tension margin.

At a pose ``(r, R)`` cable i pulls the platform with ``t_i u_i`` at ``r + R b_i`` (``u_i`` the
unit vector from the attachment point towards the anchor, or the pulley exit); the structure
matrix has the columns ``[u_i ; (R b_i) x u_i]`` (``../shared/notes/platforms.md``) and the
cables hold the platform where ``A t = f``, ``f = [0, 0, M g ; -(R c) x (0, 0, -M g)]`` the
wrench that balances gravity acting at the centre of mass ``r + R c``.

A pose is *wrench-feasible* when some tensions ``t_min <= t <= t_max`` (per cable) solve it.
:func:`tension_margin` answers with a number: the largest ``delta`` (N) such that tensions
``t_min + delta <= t <= t_max - delta`` exist, the optimum of a small linear programme in the
null space of ``A``: ``t = t_p + N lam`` (``t_p`` the least-norm solution, ``N`` the
``m - 6`` null-space directions), maximise ``delta`` over ``(lam, delta)`` subject to the
``2 m`` box rows. The optimum sits at a vertex of that polyhedron (it holds no line), so every
vertex, the solution of ``m - 5`` box rows held as equalities, is enumerated and the best one
kept: exact, vectorised over poses in NumPy float64, ``C(2m, m - 5)`` candidates (560 for
8 cables, 3,060 for 9; refused above :data:`MAX_REDUNDANCY`). A pose is feasible where the
margin is >= 0; a singular structure matrix (rank < 6) gives ``-inf``.
"""

from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

__all__ = [
    "GRAVITY_M_PER_S2",
    "MAX_REDUNDANCY",
    "structure_matrix",
    "gravity_wrench",
    "tension_margin",
    "grid_poses",
]

GRAVITY_M_PER_S2 = 9.81
MAX_REDUNDANCY = 3
"""At most ``m - 6`` redundant cables (9 cables): the vertex enumeration grows as C(2m, m-5)."""
SINGULAR_REL = 1e-9
"""A structure matrix whose smallest singular value is below this times its largest is
singular: the pose is refused (``-inf`` margin)."""


def structure_matrix(starts_m: np.ndarray, points_m: np.ndarray, arms_m: np.ndarray) -> np.ndarray:
    """(..., 6, m) structure matrices ``[u_i ; (R b_i) x u_i]``.

    Args:
      starts_m: (..., m, 3) where each cable leaves the frame (anchor or pulley exit, m).
      points_m: (..., m, 3) the attachment points' world positions ``r + R b_i`` (m).
      arms_m: (..., m, 3) their arms ``R b_i`` about the platform origin (m).
    """
    d = np.asarray(starts_m) - np.asarray(points_m)
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.swapaxes(np.concatenate([u, np.cross(arms_m, u)], axis=-1), -1, -2)


def gravity_wrench(mass_kg: np.ndarray, com_arm_m: np.ndarray) -> np.ndarray:
    """(..., 6) the wrench the cables must apply: ``[0, 0, M g ; (R c) x (0, 0, M g)]``.

    Args:
      mass_kg: (...,) total mass, platform + payload (kg).
      com_arm_m: (..., 3) ``R c``, the centre of mass about the platform origin (m).
    """
    m = np.asarray(mass_kg, dtype=np.float64)
    lift = np.zeros((*m.shape, 3))
    lift[..., 2] = m * GRAVITY_M_PER_S2
    return np.concatenate([lift, np.cross(com_arm_m, lift)], axis=-1)


@lru_cache(maxsize=8)
def _subsets(rows: int, size: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(rows), size)), dtype=np.int64)


def _vertex_margin(g: np.ndarray, h: np.ndarray, tol: float) -> np.ndarray:
    """(P,) max delta over the vertices of ``{x: g x <= h}`` (x's last entry is delta)."""
    p, rows, dim = g.shape
    tol = np.reshape(tol, (p, 1, 1))
    best = np.full(p, -np.inf)
    subsets = _subsets(rows, dim)
    for part in np.array_split(subsets, max(1, len(subsets) * p // 200_000)):
        gs = g[:, part]  # (P, S, dim, dim)
        hs = h[:, part]
        det = np.linalg.det(gs)
        ok = np.abs(det) > 1e-12
        safe = np.where(ok[..., None, None], gs, np.eye(dim))
        x = np.linalg.solve(safe, hs[..., None])[..., 0]  # (P, S, dim)
        slack = h[:, None, :] - np.einsum("prd,psd->psr", g, x)
        feasible = ok & np.all(slack >= -tol, axis=-1)
        cand = np.where(feasible, x[..., -1], -np.inf)
        best = np.maximum(best, cand.max(axis=1))
    return best


def tension_margin(
    a: np.ndarray, f: np.ndarray, t_min: np.ndarray, t_max: np.ndarray
) -> np.ndarray:
    """(P,) the largest ``delta`` (N) with tensions in ``[t_min + delta, t_max - delta]`` that
    solve ``A t = f``; >= 0 where the pose is wrench-feasible, ``-inf`` where ``A`` is singular.

    Args:
      a: (P, 6, m) structure matrices (:func:`structure_matrix`), m >= 6.
      f: (P, 6) wrenches the cables must apply (:func:`gravity_wrench`).
      t_min, t_max: (m,) tension limits per cable (N).

    Raises:
      ValueError: fewer than 6 cables, or more than ``6 + MAX_REDUNDANCY``.
    """
    a = np.asarray(a, dtype=np.float64)
    f = np.asarray(f, dtype=np.float64)
    p, _, m = a.shape
    if not 6 <= m <= 6 + MAX_REDUNDANCY:
        raise ValueError(f"tension_margin needs 6 to {6 + MAX_REDUNDANCY} cables, got {m}")
    u, s, vt = np.linalg.svd(a)  # a = u[:, :, :6] diag(s) vt[:, :6]
    singular = s[:, -1] <= SINGULAR_REL * s[:, 0]
    s_safe = np.where(singular[:, None], 1.0, s)
    t_p = np.einsum("pkm,pk->pm", vt[:, :6], np.einsum("pik,pi->pk", u, f) / s_safe)
    null = np.swapaxes(vt[:, 6:], -1, -2)  # (P, m, m - 6)
    lo = np.broadcast_to(np.asarray(t_min, np.float64), (p, m))
    hi = np.broadcast_to(np.asarray(t_max, np.float64), (p, m))
    one = np.ones((p, m, 1))
    g = np.concatenate([np.concatenate([-null, one], -1), np.concatenate([null, one], -1)], 1)
    h = np.concatenate([t_p - lo, hi - t_p], axis=1)
    tol = 1e-9 * (1.0 + np.max(np.abs(hi), axis=1, keepdims=True))
    margin = _vertex_margin(g, h, tol)
    return np.where(singular, -np.inf, margin)


def grid_poses(lo_m: np.ndarray, hi_m: np.ndarray, per_axis: int) -> np.ndarray:
    """(per_axis**3, 3) a grid of the box ``lo..hi`` with its corners (``per_axis >= 2``)."""
    axes = [np.linspace(lo_m[k], hi_m[k], per_axis) for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
