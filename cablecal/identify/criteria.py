"""The greedy pose planner's criteria: what one more candidate row is worth.

Each candidate ``i`` would update the covariance ``C`` of identify's scaled unknowns by
``C - U^T S^-1 U`` (``U = J_i C``, ``S = I + J_i C J_i^T``; :func:`cablecal.identify.design.
greedy_pick`). Its gain by criterion:

- ``d`` (D-optimal): the rise of ``log det A``, ``log det S``;
- ``a-anchors`` (A-optimal on the anchors): the fall of the anchor coordinates' summed
  variance (m^2), ``tr(S^-1 U W U^T)``;
- ``worst-anchor``: the fall of ``sum_a (T_a / T_max)^q``, ``T_a`` each anchor's variance
  trace (its 3-D spread squared), ``q`` = :data:`WORST_POWER`: close to the largest spread's
  own fall, so the rows go to the worst-determined anchor first, while still trading one
  anchor against another (the largest error over the anchors is what the 0.5 mm target is
  about, not their sum).
"""

from __future__ import annotations

import numpy as np

from cablecal.errors import InputError

__all__ = ["CRITERIA", "WORST_POWER", "row_gain"]

CRITERIA = ("d", "a-anchors", "worst-anchor")
WORST_POWER = 8
"""The power ``q`` of the ``worst-anchor`` criterion's ``sum_a T_a^q``."""


def row_gain(
    criterion: str, s: np.ndarray, g: np.ndarray, var: np.ndarray, weight: np.ndarray
) -> np.ndarray:
    """(M,) each candidate's gain by ``criterion``: ``s`` (M, k, k) its ``S``, ``g`` (M, k, P) its
    ``U``, ``var`` (P,) the scaled variances ``diag C`` now, ``weight`` (P,) the anchor
    coordinates' scales squared (m^2; 0 elsewhere).

    Raises:
      InputError: ``worst-anchor`` without the anchors free (``criterion``).
    """
    if criterion == "d":
        return np.linalg.slogdet(s)[1]
    if criterion == "a-anchors":
        h = (g * weight) @ np.swapaxes(g, 1, 2)
        return np.trace(np.linalg.solve(s, h), axis1=1, axis2=2)
    at = np.flatnonzero(weight > 0)
    if not len(at) or len(at) % 3:
        raise InputError("worst-anchor needs the anchors free", param="criterion")
    u = g[:, :, at]
    fall = np.sum(np.linalg.solve(s, u) * u, axis=1) * weight[at]  # diag of U^T S^-1 U (m^2)
    t = (var[at] * weight[at]).reshape(-1, 3).sum(axis=1)  # (n,) each anchor's trace (m^2)
    top = float(t.max())
    if not top > 0:
        return np.zeros(len(s))
    dt = fall.reshape(len(s), -1, 3).sum(axis=2) / top
    t = t / top
    return np.sum(t**WORST_POWER - np.maximum(t - dt, 0.0) ** WORST_POWER, axis=1)
