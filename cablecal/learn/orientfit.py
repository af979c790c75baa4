"""The orientation error model of a fit: the same fit path on the rows' orientation errors.

Where a dataset carries the measured orientation (:mod:`cablecal.models.orientation`), ``fit``
trains a second error model of the same classes (linear baseline, network ensemble, kernel
blend), with the same strategies, CV and defaults by data size
(:func:`cablecal.learn.fit.train_model`), on the rows' orientation errors
``w = log(R_meas R_cmd^T)`` (rad) as its outputs and the measured position (and the payload
for a payload-aware fit) as its inputs: the rows are handed to the fit as a dataset whose
"target" is ``measured + w``. The CV scores it prints in "mm" are then mrad (the mean
|component| of the rotation vector); its model.json entry records the orientation metrics in
mrad (:func:`cablecal.metrics.rotation_metrics`). With ``--physics`` on a platform robot the
orientation model stands on the physics' own orientation
(:class:`cablecal.models.orientprior.OrientationPrior`), scored as the position model's prior:
the identification's CV orientation figure is "physics only" where it was identified on this
data, and the residual candidates are validated on each row's held-out orientation residual
(the identify sidecar's ``cv_residuals["rotation_residual_rad"]``). A warm start reads the
source's orientation model, or fits from scratch where the source has none.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset
from cablecal.data.payloads import row_payloads
from cablecal.data.posed import row_rot_rad
from cablecal.errors import InputError
from cablecal.learn.options import FitOptions
from cablecal.learn.prior import PriorOnRows, held_out_residuals
from cablecal.metrics import rotation_metrics
from cablecal.models.orientation import has_orientation, orientation_errors_rad, residual_rad
from cablecal.models.orientprior import OrientationPrior
from cablecal.models.physics import load_physics
from cablecal.models.prior import load_prior
from cablecal.models.sidecar import read_sidecar

__all__ = [
    "DIRECTION",
    "orientation_dataset",
    "orientation_options",
    "orientation_prior_on_rows",
    "orientation_meta",
]

DIRECTION = (
    "inverse: input reached position (m), output the orientation error log(R_meas R_cmd^T) "
    "(rotation vector, rad, world frame); the controller commands exp(-w) R_cmd"
)


def orientation_dataset(data: Dataset) -> Dataset | None:
    """``data`` with ``target = measured + w`` (its orientation errors, rad), or None for a
    position-only dataset.

    Raises:
      InputError: measured orientations without a commanded one
        (:func:`cablecal.models.orientation.commanded_rotvec_rad`).
    """
    if not has_orientation(data):
        return None
    w = orientation_errors_rad(data)
    return dataclasses.replace(data, target_m=data.measured_m + w, station=None)


def orientation_options(options: FitOptions, has_source: bool) -> FitOptions:
    """The options of the orientation fit: the fit's own (the physics prior only where its
    robot is a platform: :func:`orientation_prior_on_rows`), with the default warm-start
    choice where the source has no orientation model."""
    o = options
    if o.physics is not None and load_physics(o.physics)[0].robot.platform is None:
        o = dataclasses.replace(o, physics=None)
    return o if has_source else dataclasses.replace(o, transfer=FitOptions().transfer)


def orientation_prior_on_rows(
    physics: str, data: Dataset, rows: np.ndarray, kg: np.ndarray | None, e_rad: np.ndarray,
    *, original: Dataset,
) -> PriorOnRows:  # fmt: skip
    """The orientation prior of the robot config ``physics`` on the training rows (the
    counterpart of :func:`cablecal.learn.prior.prior_on_rows`, for ``train_model``).

    Args:
      physics: a platform robot config (usually from ``cablecal identify``).
      data: the orientation fit's dataset (:func:`orientation_dataset`).  rows: its training
        rows.  kg: (n,) their payloads, or None (the data's).  e_rad: (n, 3) their errors.
      original: the dataset as read (its targets match the identify sidecar's rows).

    Raises:
      InputError: no payload, or no finite orientation for a row.
    """
    base = load_prior(physics, data.meta.get("frame", "robot"))
    prior = OrientationPrior(base)
    if kg is None:
        kg = row_payloads(data)
        if kg is None:
            raise InputError(
                f"{data.source or 'the data'}: no payload, which the physics prior needs",
                param="physics",
            )
        kg = kg[rows]
    err = prior.error_m(data.measured_m[rows], kg, rot_rad=row_rot_rad(data, rows))
    sha = original.sha256 or None
    held = held_out_residuals(
        base, sha, original.target_m[rows], original.measured_m[rows], "rotation_residual_rad"
    )
    cv = None
    if held is not None:
        o = (read_sidecar(base.path) or {}).get("orientation") or {}
        phys = (o.get("cv") or {}).get("physics") or {}
        axes = [phys.get(f"mae_rot_{a}_mrad") for a in "xyz"]
        cv = None if None in axes else float(np.mean(axes))  # mean |component|, the CV's own
    if held is None:
        return PriorOnRows(prior, err, cv, None, 0)
    found = ~np.isnan(held[:, 0])
    val = np.where(found[:, None], held, e_rad - err)
    return PriorOnRows(prior, err, cv, val, int(found.sum()))


def orientation_meta(meta: dict[str, Any], w_rad: np.ndarray, preds: dict[str, Any]) -> dict:
    """model.json's ``orientation`` entry: the orientation fit's meta, in rad, with its
    metrics in mrad.

    Args:
      meta: the meta of the orientation fit (:class:`cablecal.learn.fit.Trained`).
      w_rad: (n, 3) the training rows' orientation errors (rad).
      preds: ``{"linear": (n, 3), "model": (n, 3)}`` predictions on those rows (rad).
    """
    val = meta["metrics"]["val"]
    metrics = {
        "train": {
            "raw": rotation_metrics(w_rad),
            **{k: rotation_metrics(residual_rad(w_rad, p)) for k, p in preds.items()},
        },
        "val": {
            "method": val["method"],
            "metric": "mean |rotation vector component| (mrad), the CV's own",
            "raw_mae_mrad": val["raw_mae_mm"],
            "linear_mae_mrad": val["linear_mae_mm"],
            "model_mae_mrad": val["model_mae_mm"],
        },
    }
    return {**meta, "units": "rad", "direction": DIRECTION, "metrics": metrics}
