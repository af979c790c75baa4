"""Payload-aware models: the payload mass (kg) as a fourth network input.

A payload-aware model maps ``(x, y, z, payload_kg)`` (positions in m, robot frame) to the error
``command - reached`` (m), so one model serves every payload between those it was trained on
(``model.json["payloads_kg"]``); outside that range it extrapolates and says by how much.

Cross-validation of a fit on several payloads (:func:`payload_folds`): the usual row folds
(every payload in every fold, which checks the fit at the trained payloads) plus, with at least
:data:`MIN_PAYLOADS_FOR_CV` payloads, one fold per *interior* payload that holds out all its
rows, so what is validated is interpolation between payloads (holding out the lightest or the
heaviest would validate extrapolation). A candidate's score is the mean of the two (row folds
weighted by their rows, then payload folds by theirs), see :func:`fold_weights`. Four payloads
at least, because the network reads the payload through a 3-term curve
(:mod:`cablecal.models.mlp`): with 3 payloads a held-out one leaves 2 to pin down 3 terms, and
that fold then judges the prior, not the interpolation (measured: benchmarks/RESULTS.md).

The payload basis of a fit is the strategy's (:mod:`cablecal.learn.strategies`); its node
payloads are the trained ones, at most 3 (:func:`payload_nodes`: lightest, middle, heaviest),
so two payloads give a straight line between them (measured on the paper's robot, 17 kg from 5
and 33 kg: a 3-term curve left to the L2 prior leaned towards 33 kg and missed by 3.6 mm,
where the linear blend of the two models got 1.7 mm).

The iteration budget and the ensemble size of a payload-aware fit follow the rows *per
payload* (:func:`budget_rows`): it is several single-payload fits in one network, and gets
their budget and members (measured: 1,000 iterations, the budget of 6,000 rows, left the
trained payloads at 0.25 mm against 0.15 mm after 3,000).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.models.inputs import reads_payload
from cablecal.models.scaler import Scaler

__all__ = [
    "MIN_PAYLOADS_FOR_CV",
    "ROW_SHARE",
    "distinct_payloads",
    "input_scaler",
    "payload_folds",
    "budget_rows",
    "payload_nodes",
    "fold_weights",
    "trained_payloads",
    "extrapolation_kg",
    "payload_check",
]

MIN_PAYLOADS_FOR_CV = 4
"""Distinct payloads needed before interior payloads are held out as CV folds."""
ROW_SHARE = 0.5
"""Weight of the row folds in a CV score when payload folds are present (the rest: payloads)."""


def distinct_payloads(payload_kg: np.ndarray) -> list[float]:
    """Sorted distinct payloads (kg), to 1e-6 kg. Example: ``[5.0, 17.0, 33.0]``."""
    return [float(v) for v in np.unique(np.round(np.asarray(payload_kg, np.float64), 6))]


def input_scaler(x: np.ndarray) -> Any:
    """The input standardisation of a fit on inputs ``x`` (N, 3 or 4): positions to zero mean
    and unit std; the payload (4th column) divided by its mean, ``q = m / m_ref``, so that
    ``q > 0`` and ``q = 1`` at the mean training payload (``model.payload_basis`` reads it).

    Returns:
      A :class:`cablecal.models.scaler.Scaler`.
    """
    sc = Scaler.fit(x)
    if not reads_payload(x.shape[1]):  # positions [and the commanded orientation]
        return sc
    mean, std = sc.mean.copy(), sc.std.copy()
    mean[-1], std[-1] = 0.0, float(np.mean(x[:, -1]))
    return Scaler(mean, std)


def payload_folds(payload_kg: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """Validation masks holding out one interior payload each (module docstring).

    Args:
      payload_kg: (n,) payload of every CV row.

    Returns:
      ((g, n) boolean masks, the g held-out payloads in kg); g = 0 with fewer than
      :data:`MIN_PAYLOADS_FOR_CV` distinct payloads.
    """
    kg = np.round(np.asarray(payload_kg, np.float64), 6)
    vals = distinct_payloads(kg)
    if len(vals) < MIN_PAYLOADS_FOR_CV:
        return np.zeros((0, len(kg)), bool), []
    inner = vals[1:-1]
    return np.stack([kg == v for v in inner]), inner


def payload_nodes(payload_kg: np.ndarray) -> list[float]:
    """The node payloads (kg) of a fit: the distinct payloads, or the lightest, the middle and
    the heaviest of more than three. Example: ``[5, 11, 17, 33]`` gives ``[5, 17, 33]``."""
    vals = distinct_payloads(payload_kg)
    return vals if len(vals) <= 3 else [vals[0], vals[len(vals) // 2], vals[-1]]


def budget_rows(x: np.ndarray) -> int:
    """Rows that size the iteration budget and the ensemble: all rows, or the rows per payload
    (4 columns)."""
    if not reads_payload(x.shape[1]):
        return len(x)
    return max(1, len(x) // len(distinct_payloads(x[:, -1])))


def fold_weights(folds: np.ndarray, n_payload_folds: int) -> np.ndarray:
    """(k,) weights of the fold scores in a CV score (they sum to 1).

    The first ``k - n_payload_folds`` folds are row folds, weighted by their rows (the plain
    out-of-fold mean); payload folds, when present, share ``1 - ROW_SHARE`` the same way.
    """
    cnt = folds.sum(axis=1).astype(np.float64)
    k_rows = len(cnt) - int(n_payload_folds)
    w = np.zeros(len(cnt))
    w[:k_rows] = cnt[:k_rows] / cnt[:k_rows].sum()
    if n_payload_folds:
        w[:k_rows] *= ROW_SHARE
        w[k_rows:] = (1.0 - ROW_SHARE) * cnt[k_rows:] / cnt[k_rows:].sum()
    return w


def trained_payloads(meta: dict[str, Any]) -> list[float] | None:
    """The payloads (kg) a payload-aware model was trained on, or None for a payload-free one."""
    if not meta.get("payload_aware"):
        return None
    return [float(v) for v in meta.get("payloads_kg") or []]


def extrapolation_kg(trained: list[float], payload_kg: Any) -> float:
    """Largest distance (kg) of the payload(s) outside ``[min(trained), max(trained)]`` (0 inside).

    Example: ``extrapolation_kg([5, 17, 33], 40)`` is ``7.0``.
    """
    kg = np.atleast_1d(np.asarray(payload_kg, dtype=np.float64))
    if not trained or not len(kg):
        return 0.0
    lo, hi = min(trained), max(trained)
    return float(np.max(np.maximum(lo - kg, 0.0) + np.maximum(kg - hi, 0.0)))


def payload_check(meta: dict[str, Any], payload_kg: Any) -> tuple[dict[str, Any], list[str]]:
    """What a report says about the payload a model is used at, and the warnings.

    Args:
      meta: the model's ``model.json``.
      payload_kg: the payload(s) used (kg: one, or (N,) per row), or None.

    Returns:
      ({"payload_kg": one value, the distinct values or None, "payloads_kg": the trained
      payloads (None when payload-free), "payload_extrapolation_kg": distance outside their
      range (kg, 0 inside)}, warnings: one when that distance is > 0).
    """
    trained = trained_payloads(meta)
    used = None if payload_kg is None else distinct_payloads(np.atleast_1d(payload_kg))
    far = extrapolation_kg(trained or [], used) if used is not None else 0.0
    report = {
        "payload_kg": None if used is None else (used[0] if len(used) == 1 else used),
        "payloads_kg": trained,
        "payload_extrapolation_kg": far,
    }
    warnings = []
    if far > 0:
        shown = ", ".join(f"{v:g}" for v in used[:4])
        warnings.append(
            f"payload {shown} kg lies {far:g} kg outside the trained payloads "
            f"{min(trained):g}-{max(trained):g} kg (extrapolation)"
        )
    return report, warnings
