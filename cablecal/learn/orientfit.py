"""The orientation error model of a fit: the same fit path on the rows' orientation errors.

Where a dataset carries the measured orientation (:mod:`cablecal.models.orientation`), ``fit``
trains a second error model of the same classes (linear baseline, network ensemble, kernel
blend), with the same strategies, CV and defaults by data size
(:func:`cablecal.learn.fit.train_model`), on the rows' orientation errors
``w = log(R_meas R_cmd^T)`` (rad) as its outputs and the measured position (and the payload
for a payload-aware fit) as its inputs: the rows are handed to the fit as a dataset whose
"target" is ``measured + w``. The CV scores it prints in "mm" are then mrad (the mean
|component| of the rotation vector); its model.json entry records the orientation metrics in
mrad (:func:`cablecal.metrics.rotation_metrics`). No physics prior: the identified physics
predicts positions. A warm start reads the source's orientation model, or fits from scratch
where the source has none.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset
from cablecal.learn.options import FitOptions
from cablecal.metrics import rotation_metrics
from cablecal.models.orientation import has_orientation, orientation_errors_rad, residual_rad

__all__ = ["DIRECTION", "orientation_dataset", "orientation_options", "orientation_meta"]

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
    """The options of the orientation fit: the fit's own, without the physics prior, and
    with the default warm-start choice where the source has no orientation model."""
    o = dataclasses.replace(options, physics=None)
    return o if has_source else dataclasses.replace(o, transfer=FitOptions().transfer)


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
