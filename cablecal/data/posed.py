"""Rows commanded at orientations of their own, and the commands that cannot take them yet.

A dataset of a platform robot may command every row at its own orientation (its
``target_rx,_ry,_rz`` columns vary: ``cablecal simulate --rot-spread-mrad``, or a campaign over
a spread of orientations). ``identify`` takes such rows (the lengths, the rest and each row's
inversion at its commanded orientation), and so does ``evaluate`` of a robot config (the
physics alone). The error models of ``fit`` and ``curve`` read the position (and payload) only,
not the commanded orientation: trained or scored on such rows they would charge the model with
what the orientation changes, so those commands refuse them (:func:`refuse_varied_orientations`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.data.orientation import TARGET_ROT_COLUMNS, matrix_to_rotvec, rotvec_to_matrix
from cablecal.errors import InputError

__all__ = ["orientation_spread_mrad", "refuse_varied_orientations"]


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


def refuse_varied_orientations(data: Any, command: str) -> Any:
    """``data``, unless its rows are commanded at orientations of their own: refused for
    ``command`` (fit, curve, evaluate of a model directory).

    Raises:
      InputError: the ``target_r*`` columns vary (the file and the spread named).
    """
    spread = orientation_spread_mrad(data)
    if spread > 0:
        raise InputError(
            f"{getattr(data, 'source', 'the data')}: its rows are commanded at orientations of "
            f"their own (columns '{','.join(TARGET_ROT_COLUMNS)}' up to {spread:.3g} mrad apart); "
            f"{command}'s error model does not take the commanded orientation as an input yet: "
            "use rows at one orientation, or identify them (cablecal identify; evaluate of the "
            "identified robot config)"
        )
    return data
