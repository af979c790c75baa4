"""Cubic interpolation of a correction table: 4-point Lagrange cubics along each axis.

Along every axis the value at a point is the cubic through the 4 grid nodes around it (nodes
``i - 1 .. i + 2`` of the cell ``[i, i + 1]`` that holds it; at the first and last cell the
4 nodes nearest the grid's end, so the stencil never leaves the grid); in 3-D the tensor
product of the three (64 nodes), in 4-D also along the payload axis over its (not necessarily
evenly spaced) grid payloads. An axis of 3 nodes gets the quadratic through them, one of 2 the
straight line. Query points are clamped to the grid box (payloads to the grid payloads), as
the trilinear table's are.

Why Lagrange and not Catmull-Rom: the 4-point Lagrange cubic reproduces every cubic exactly
(every polynomial of degree <= 3 per axis), so its error on a smooth field falls as the
fourth power of the grid step, where trilinear's falls as the square and Catmull-Rom's (exact
up to quadratics) as the cube. It is continuous across cells but its slope jumps by
``O(h^3)`` at the nodes (Catmull-Rom is C1); a controller sees a command field continuous as
the trilinear one's.

The C versions (:mod:`cablecal.deploy.cheader`, ``cablecal_command_cubic`` and its
orientation / 4-D twins) compute the same weights in float.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from cablecal.errors import InputError

__all__ = [
    "INTERPOLATIONS",
    "INTERPOLATION_KEY",
    "check_interpolation",
    "lagrange_weights",
    "tricubic",
    "quadricubic",
]

INTERPOLATIONS = ("linear", "cubic")
"""How a table is read between its grid points: ``linear`` (trilinear / quadrilinear, every
table before; the default) or ``cubic`` (this module)."""


INTERPOLATION_KEY = "interpolation"
"""The table metadata key (JSON table, CSV sidecar, C header comment) of a table read by
cubics: ``"cubic"``; absent in a trilinear table (every table before)."""


def check_interpolation(value: Any, where: str | None = None) -> str:
    """``value`` if it is one of :data:`cablecal.deploy.cubic.INTERPOLATIONS`.

    Raises:
      InputError: any other value: of the argument ``interpolation`` (``where`` None), or
        of the ``interpolation`` key of the table file ``where``.
    """
    if value in INTERPOLATIONS:
        return str(value)
    known = ", ".join(INTERPOLATIONS)
    if where is None:
        raise InputError(f"unknown {value!r} (use {known})", param="interpolation")
    found = json.dumps(value)
    raise InputError(
        f'{where}: unknown "{INTERPOLATION_KEY}": {found} (this cablecal reads {known})'
    )


def lagrange_weights(nodes: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Lagrange weights of the up to 4 nodes around each query on one axis.

    Args:
      nodes: (n,) strictly increasing node coordinates, n >= 2.
      q: (M,) query coordinates, clamped to ``[nodes[0], nodes[-1]]``.

    Returns:
      ``(start, w)``: (M,) index of each stencil's first node and (M, k) the weights of nodes
      ``start .. start + k - 1`` (k = min(4, n)); they sum to 1 and reproduce every
      polynomial of degree < k exactly.
    """
    x = np.asarray(nodes, dtype=np.float64)
    n, k = len(x), min(4, len(x))
    u = np.clip(np.asarray(q, dtype=np.float64), x[0], x[-1])
    cell = np.clip(np.searchsorted(x, u, side="right") - 1, 0, n - 2)
    start = np.clip(cell - (k // 2 - 1), 0, n - k)
    xs = x[start[:, None] + np.arange(k)]  # (M, k) the stencil's nodes
    w = np.ones((len(u), k))
    for j in range(k):
        for m in range(k):
            if m != j:
                w[:, j] *= (u - xs[:, m]) / (xs[:, j] - xs[:, m])
    return start, w


def tricubic(
    lo_m: np.ndarray,
    hi_m: np.ndarray,
    shape: tuple[int, int, int],
    values: np.ndarray,
    points_m: np.ndarray,
) -> np.ndarray:
    """Cubic interpolation of a table column block at points (clamped to the grid box).

    Args:
      lo_m, hi_m: (3,) grid corners (m).
      shape: (nx, ny, nz).
      values: (nx*ny*nz, C) table values, x fastest.
      points_m: (M, 3) query points (m).

    Returns:
      (M, C) interpolated values; at grid points the table's values, and exact for a field
      that is a cubic polynomial along every axis (4 or more nodes per axis).
    """
    nx, ny, nz = shape
    v = np.asarray(values, dtype=np.float64).reshape(nz, ny, nx, -1)
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    lo, hi = np.asarray(lo_m, dtype=np.float64), np.asarray(hi_m, dtype=np.float64)
    n = np.array([nx, ny, nz])
    u = (p - lo) / (hi - lo) * (n - 1)  # index coordinates: node i at u = i
    axes = [lagrange_weights(np.arange(n[a], dtype=np.float64), u[:, a]) for a in range(3)]
    (sx, wx), (sy, wy), (sz, wz) = axes
    out = np.zeros((len(p), v.shape[-1]))
    for c in range(wz.shape[1]):
        for b in range(wy.shape[1]):
            wzy = wz[:, c] * wy[:, b]
            for a in range(wx.shape[1]):
                w = wzy * wx[:, a]
                out += w[:, None] * v[sz + c, sy + b, sx + a]
    return out


def quadricubic(
    lo_m: np.ndarray,
    hi_m: np.ndarray,
    shape: tuple[int, int, int],
    payloads_kg: np.ndarray,
    values: np.ndarray,
    points_m: np.ndarray,
    payload_kg: Any,
) -> np.ndarray:
    """Cubic interpolation of a 4-D table: :func:`tricubic` in x, y, z and the Lagrange cubic
    through the 4 grid payloads around the payload (clamped to the grid payloads).

    Args:
      lo_m, hi_m: (3,) grid corners (m).  shape: (nx, ny, nz).
      payloads_kg: (P,) increasing grid payloads (kg), P >= 2.
      values: (P*nx*ny*nz, C) table values, x fastest, payload slowest.
      points_m: (M, 3) query points (m).  payload_kg: one payload or (M,) (kg).

    Returns:
      (M, C) interpolated values; at a grid payload :func:`tricubic` of that payload's slice.
    """
    pk = np.asarray(payloads_kg, dtype=np.float64)
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(values).reshape(len(pk), math.prod(shape), -1)
    q = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (len(p),))
    start, w = lagrange_weights(pk, q)
    m = np.arange(len(p))
    slices = np.stack([tricubic(lo_m, hi_m, shape, v[k], p) for k in range(len(pk))])
    return sum(w[:, j, None] * slices[start + j, m] for j in range(w.shape[1]))
