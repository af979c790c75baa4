"""What a fit needs of a physics prior beyond its error map: the identification's own scores.

The prior itself is an error model (:class:`cablecal.models.prior.PhysicsPrior`); a physics
identified on the training rows leaves less on them than on new rows, so the fit reads the
identification's cross-validated view of those rows from the identify sidecar
(:mod:`cablecal.models.sidecar`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset
from cablecal.data.payloads import row_payloads
from cablecal.data.posed import row_rot_rad
from cablecal.errors import InputError
from cablecal.models.prior import PhysicsPrior, load_prior
from cablecal.models.sidecar import read_sidecar

__all__ = ["PriorOnRows", "prior_on_rows", "prior_cv_mae_mm", "held_out_residuals"]


@dataclasses.dataclass(frozen=True)
class PriorOnRows:
    """A physics prior and what it says on a fit's training rows.

    Attributes:
      prior: the physics prior.
      error_m: (n, 3) its error on the rows (m).
      cv_mm: the identification's own CV MAE when it was fitted on this data (mm), or None.
      validation_m: (n, 3) the residuals the residual candidates are validated on (m): a row's
        held-out residual where identify kept one, else what the physics leaves in-sample; or
        None when the physics was not identified on this data.
      held_out_rows: how many rows have a held-out residual.
    """

    prior: PhysicsPrior
    error_m: np.ndarray
    cv_mm: float | None
    validation_m: np.ndarray | None
    held_out_rows: int

    def run_fit_kwargs(self) -> dict[str, Any]:
        """The prior's arguments of :func:`cablecal.learn.plan.run_fit`."""
        return {
            "prior_m": self.error_m,
            "prior_cv_mm": self.cv_mm,
            "prior_val_m": self.validation_m,
        }


def prior_on_rows(
    physics: str, data: Dataset, rows: np.ndarray, kg: np.ndarray | None, e_m: np.ndarray
) -> PriorOnRows:
    """The physics prior of the robot config ``physics`` on the training rows of ``data``.

    Args:
      physics: a robot config (usually from ``cablecal identify``).
      data: the training data.  rows: the indices of the training rows.
      kg: (n,) the rows' payloads (kg), or None: read from the data.
      e_m: (n, 3) the rows' errors target - measured (m).

    Raises:
      InputError: the data gives no payload (``param="physics"``), or the physics gives no
        finite command for a row.
    """
    prior = load_prior(physics, data.meta.get("frame", "robot"))
    if kg is None:
        kg = row_payloads(data)
        if kg is None:
            raise InputError(
                f"{data.source or 'the data'}: no payload (no 'payload_kg' column or sidecar "
                "key), which the physics prior needs",
                param="physics",
            )
        kg = kg[rows]
    station = None if data.station is None else data.station[rows]
    rot = row_rot_rad(data, rows)  # each row at its commanded orientation, by its station
    prior_m = prior.error_m(data.measured_m[rows], kg, station, rot_rad=rot)
    held = held_out_residuals(
        prior, data.sha256 or None, data.target_m[rows], data.measured_m[rows]
    )
    cv_mm = prior_cv_mae_mm(prior, data.sha256 or None)
    if held is None:
        return PriorOnRows(prior, prior_m, cv_mm, None, 0)
    found = ~np.isnan(held[:, 0])
    val_m = np.where(found[:, None], held, e_m - prior_m)
    return PriorOnRows(prior, prior_m, cv_mm, val_m, int(found.sum()))


def prior_cv_mae_mm(prior: PhysicsPrior, data_sha256: str | None) -> float | None:
    """The identification's cross-validated physics MAE (mm) when it was fitted on this data.

    The physics fitted on the training rows themselves scores them in-sample; its own k-fold CV
    (``cablecal identify``) is the honest score of "physics only" then. None otherwise.
    """
    ident = prior.identify or {}
    if not data_sha256 or data_sha256 not in (ident.get("data_sha256") or []):
        return None
    cv = (ident.get("metrics") or {}).get("cv") or {}
    mae = (cv.get("physics") or {}).get("mae_mm")
    return None if mae is None else float(mae)


def held_out_residuals(
    prior: PhysicsPrior,
    data_sha256: str | None,
    target_m: np.ndarray,
    measured_m: np.ndarray,
    key_name: str = "residual_m",
) -> np.ndarray | None:
    """(N, 3) what the physics leaves on each row when the row was held out of its fit (m).

    A physics identified on the training rows leaves less on them than on new rows, so a network
    on its residual, scored on those rows, looks better than it is. ``cablecal identify`` keeps
    each row's residual from the CV fold that did not fit it (sidecar ``cv_residuals``); rows
    are matched by target and measured point as in the file. NaN rows: not found.

    Args:
      prior: the physics prior.  data_sha256: the training file's hash.
      target_m, measured_m: (N, 3) the training rows, as in the file (m).
      key_name: the table's column: ``residual_m`` (positions, m) or ``rotation_residual_rad``
        (orientations, rad: :mod:`cablecal.identify.orientation`).

    Returns:
      The residuals, or None when the physics was not identified on this file or kept none.
    """
    ident = prior.identify or {}
    if not data_sha256 or data_sha256 not in (ident.get("data_sha256") or []):
        return None
    table = (read_sidecar(prior.path) or {}).get("cv_residuals")
    if not table or key_name not in table:
        return None
    key = lambda t, m: tuple(np.round(np.concatenate([t, m]), 9))  # noqa: E731
    known = {
        key(t, m): r
        for t, m, r in zip(
            np.asarray(table["target_m"]),
            np.asarray(table["measured_m"]),
            np.asarray(table[key_name]),
            strict=True,
        )
    }
    out = np.full((len(target_m), 3), np.nan)
    for i, (t, m) in enumerate(zip(np.asarray(target_m), np.asarray(measured_m), strict=True)):
        r = known.get(key(t, m))
        if r is not None:
            out[i] = r
    return out
