"""Rows commanded at orientations of their own, and what an error model reads of them.

A dataset of a platform robot may command every row at its own orientation (its
``target_rx,_ry,_rz`` columns vary: ``cablecal simulate --rot-spread-mrad``, or a campaign over
a spread of orientations). ``identify`` takes such rows (the lengths, the rest and each row's
inversion at its commanded orientation), and so does ``evaluate`` of a robot config. ``fit``
on such rows fits an error model of the commanded orientation too (its inputs: position,
orientation, [payload]; :mod:`cablecal.models.inputs`); a model of positions only (fitted on
rows at one orientation) cannot see the orientation, so it refuses them
(:func:`refuse_varied_orientations`, :func:`rot_kwargs`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.data.orientation import TARGET_ROT_COLUMNS, matrix_to_rotvec, rotvec_to_matrix
from cablecal.errors import InputError

__all__ = [
    "orientation_spread_mrad",
    "refuse_varied_orientations",
    "row_rot_rad",
    "rot_kwargs",
    "varies_orientation",
]


def orientation_spread_mrad(data: Any) -> float:
    """The largest angle (mrad) between a row's commanded orientation and the first row's
    (0 without ``target_r*`` columns or where every row has the same)."""
    rot = getattr(data, "target_rot_rad", None)
    if rot is None or len(rot) == 0:
        return 0.0
    rot = np.asarray(rot, np.float64).reshape(-1, 3)
    if np.array_equal(rot, np.broadcast_to(rot[:1], rot.shape)):
        return 0.0
    rel = rotvec_to_matrix(rot) @ np.swapaxes(rotvec_to_matrix(rot[:1]), -1, -2)
    return float(np.linalg.norm(matrix_to_rotvec(rel), axis=1).max() * 1e3)


def varies_orientation(data: Any) -> bool:
    """The rows are commanded at orientations of their own (the ``target_r*`` columns vary)."""
    return orientation_spread_mrad(data) > 0


def row_rot_rad(data: Any, rows: Any = None) -> np.ndarray | None:
    """(n, 3) the rows' commanded orientations (rad; ``rows``: indices, None: all), or None
    without ``target_r*`` columns."""
    rot = getattr(data, "target_rot_rad", None)
    if rot is None:
        return None
    rot = np.asarray(rot, np.float64).reshape(-1, 3)
    return rot if rows is None else rot[rows]


def refuse_varied_orientations(data: Any, command: str) -> Any:
    """``data``, unless its rows are commanded at orientations of their own: refused for
    ``command`` (a model of positions only, which cannot see the orientation).

    Raises:
      InputError: the ``target_r*`` columns vary (the file and the spread named).
    """
    spread = orientation_spread_mrad(data)
    if spread > 0:
        raise InputError(
            f"{getattr(data, 'source', 'the data')}: its rows are commanded at orientations of "
            f"their own (columns '{','.join(TARGET_ROT_COLUMNS)}' up to {spread:.3g} mrad apart); "
            f"{command} reads positions only (fitted on rows at one orientation) and cannot see "
            "the commanded orientation: fit a model on such rows (cablecal fit), or use rows "
            "at one orientation"
        )
    return data


def rot_kwargs(model: Any, data: Any, command: str, rows: Any = None) -> dict[str, Any]:
    """``{"rot_rad": (n, 3)}``: the rows' commanded orientations for a model that reads them
    (``model.reads_orientation``; ``{}`` where the file has no ``target_r*`` columns: the
    model's default); ``{}`` for a model of positions only, which refuses rows at orientations
    of their own (:func:`refuse_varied_orientations`, ``command`` named).

    Raises:
      InputError: a model of positions only given rows at orientations of their own.
    """
    if not getattr(model, "reads_orientation", False):
        refuse_varied_orientations(data, command)
        return {}
    rot = row_rot_rad(data, rows)
    return {} if rot is None else {"rot_rad": rot}
