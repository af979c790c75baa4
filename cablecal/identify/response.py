"""What the identified physics explains of the payload's effect: the measured response between
payloads at matching targets against the physics' own.

Rows of two payloads at the same target (the same command) differ only by what the payload
does to the robot. In the compensators' terms the measured response from payload ``a`` to
``b`` is the change of the error ``e = target - measured``: ``de = m_a - m_b`` (each measured
point in the robot frame, by its row's station frame). The physics predicts the change of its
correction ``c(m) - m``; what it leaves of the response is the change of its residual
``r = e - (c(m) - m)``: ``dr = r_b - r_a``. So the physics explains ``1 - MAE(dr) / MAE(de)``
of the response (per-axis MAE, the metrics' convention), and the mean shift ``|mean(de)|``
down to ``|mean(dr)|``. With each row's held-out residual (the CV fold that did not fit it)
the same figure is reported out of sample.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.models.prior import PhysicsPrior

__all__ = ["matched_pairs", "payload_response", "response_of"]

TARGET_DECIMALS = 6
"""Targets match to 1 um."""
MIN_MATCHED = 3
"""Pairs of payloads with fewer matching targets are not reported."""


def matched_pairs(target_m: np.ndarray, payload_kg: np.ndarray, a: float, b: float) -> np.ndarray:
    """(K, 2) row indices ``(i, j)``: row ``i`` of payload ``a`` and row ``j`` of payload
    ``b`` at the same target (to 1 um; a repeated target: its first row of each payload)."""
    kg = np.round(np.asarray(payload_kg, np.float64), 6)
    keys = [tuple(t) for t in np.round(np.asarray(target_m, np.float64), TARGET_DECIMALS)]
    first: dict[tuple, int] = {}
    for i in np.flatnonzero(kg == round(a, 6)):
        first.setdefault(keys[i], int(i))
    out, seen = [], set()
    for j in np.flatnonzero(kg == round(b, 6)):
        k = keys[j]
        if k in first and k not in seen:
            seen.add(k)
            out.append((first[k], int(j)))
    return np.asarray(out, np.int64).reshape(-1, 2)


def _distinct(payload_kg: np.ndarray) -> list[float]:
    return [float(v) for v in np.unique(np.round(np.asarray(payload_kg, np.float64), 6))]


def _pair_figures(de: np.ndarray, dr: np.ndarray) -> dict[str, float]:
    resp, left = float(np.mean(np.abs(de))), float(np.mean(np.abs(dr)))
    return {
        "response_mae_mm": resp * 1e3,
        "left_mae_mm": left * 1e3,
        "explained_share": 1.0 - left / resp if resp > 0 else 0.0,
        "mean_shift_mm": float(np.linalg.norm(de.mean(axis=0))) * 1e3,
        "mean_shift_left_mm": float(np.linalg.norm(dr.mean(axis=0))) * 1e3,
    }


def payload_response(
    target_m: np.ndarray,
    measured_robot_m: np.ndarray,
    residual_m: np.ndarray,
    payload_kg: np.ndarray,
    held_out_m: np.ndarray | None = None,
) -> list[dict[str, Any]] | None:
    """Per pair of consecutive payloads (lightest first) with at least :data:`MIN_MATCHED`
    matching targets: the measured response and what the physics leaves of it (module
    docstring), mm; None for rows of one payload or no matching targets.

    Args:
      target_m: (N, 3) targets (m).  measured_robot_m: (N, 3) measured points, robot frame (m).
      residual_m: (N, 3) the physics' residual ``target - c(measured)`` (m).
      payload_kg: (N,) payloads (kg).
      held_out_m: (N, 3) each row's held-out residual (CV), or None.

    Returns:
      ``[{"from_kg", "to_kg", "matched_targets", "response_mae_mm", "left_mae_mm",
      "explained_share", "mean_shift_mm", "mean_shift_left_mm"}, ...]`` (with the held-out
      residuals also ``cv_left_mae_mm``, ``cv_explained_share``).
    """
    kgs = _distinct(payload_kg)
    out = []
    for a, b in zip(kgs[:-1], kgs[1:], strict=True):
        ij = matched_pairs(target_m, payload_kg, a, b)
        if len(ij) < MIN_MATCHED:
            continue
        i, j = ij[:, 0], ij[:, 1]
        de = measured_robot_m[i] - measured_robot_m[j]
        row = {"from_kg": a, "to_kg": b, "matched_targets": len(ij)}
        row |= _pair_figures(de, residual_m[j] - residual_m[i])
        if held_out_m is not None:
            cv = _pair_figures(de, held_out_m[j] - held_out_m[i])
            row["cv_left_mae_mm"] = cv["left_mae_mm"]
            row["cv_explained_share"] = cv["explained_share"]
        out.append(row)
    return out or None


def response_of(physics: Any, rows: Any, held_out: dict[str, Any] | None) -> list | None:
    """:func:`payload_response` of an identification: its physics (frames, station by
    station) on its rows (:class:`cablecal.identify.rows.Rows`), with the held-out residuals
    of its CV where kept (the sidecar's ``cv_residuals``); None for rows of one payload."""
    if len(_distinct(rows.payload_kg)) < 2:
        return None
    prior = PhysicsPrior.identified(physics)
    meas = prior.robot_frame_m(rows.measured_m, rows.station)
    corr = prior.error_m(rows.measured_m, rows.payload_kg, rows.station)
    resid = rows.target_m - rows.measured_m - corr
    held = None if not held_out else np.asarray(held_out["residual_m"], np.float64)
    return payload_response(rows.target_m, meas, resid, rows.payload_kg, held)
