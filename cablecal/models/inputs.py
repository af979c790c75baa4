"""What an error model reads: positions (m), the commanded orientation (rad) where the rows
vary it, and the payload (kg) for a payload-aware one.

The inputs of a model with ``n_in`` inputs, in this column order:

- 3: the position ``x, y, z`` (m);
- 4: the position and the payload (kg);
- 6: the position and the commanded orientation ``rx, ry, rz`` (rotation vector, rad, the
  dataset's ``target_rx,_ry,_rz``): a platform robot commanded at orientations of its own;
- 7: the position, the commanded orientation and the payload.

The payload is always the last column (a payload basis reads it there), the orientation follows
the position. A model of positions only keeps today's 3 or 4 inputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.errors import InputError

__all__ = [
    "INPUT_COUNTS",
    "model_inputs",
    "inputs_of",
    "reads_orientation",
    "reads_payload",
    "input_names",
]

INPUT_COUNTS = (3, 4, 6, 7)
"""The input counts an error model may have (module docstring)."""


def reads_payload(n_in: int) -> bool:
    """A model of ``n_in`` inputs reads the payload (its last column)."""
    return int(n_in) in (4, 7)


def reads_orientation(n_in: int) -> bool:
    """A model of ``n_in`` inputs reads the commanded orientation (columns 3..5)."""
    return int(n_in) in (6, 7)


def input_names(n_in: int) -> list[str]:
    """The columns of a model's inputs, e.g. ``["x_m", "y_m", "z_m", "rx_rad", ...]``."""
    names = ["x_m", "y_m", "z_m"]
    names += ["rx_rad", "ry_rad", "rz_rad"] if reads_orientation(n_in) else []
    return names + (["payload_kg"] if reads_payload(n_in) else [])


def _payload_column(payload_kg: Any, n: int) -> np.ndarray:
    kg = np.asarray(payload_kg, dtype=np.float64)
    kg = np.full(n, float(kg)) if kg.ndim == 0 else kg.reshape(-1)
    if len(kg) != n:
        raise InputError(f"{len(kg)} payloads for {n} positions", param="payload_kg")
    if not np.all(np.isfinite(kg)) or np.any(kg <= 0):
        raise InputError(f"must be > 0 kg, got {float(kg.min()):g}", param="payload_kg")
    return kg[:, None]


def _rot_columns(rot_rad: Any, n: int) -> np.ndarray:
    w = np.asarray(rot_rad, dtype=np.float64)
    if w.shape == (3,):
        w = np.broadcast_to(w, (n, 3))
    elif w.size == 3 * n:
        w = w.reshape(n, 3)
    if w.shape != (n, 3) or not np.all(np.isfinite(w)):
        raise InputError(
            f"need one finite rotation vector (rad) or {n}, got shape {np.shape(rot_rad)}",
            param="rot_rad",
        )
    return np.asarray(w, np.float64)


def model_inputs(position_m: np.ndarray, payload_kg: Any, rot_rad: Any = None) -> np.ndarray:
    """(N, 4) inputs of a payload-aware model: positions (m) and the payload (kg); (N, 7) with
    the commanded orientations ``rot_rad`` (rad) between them.

    Args:
      position_m: (N, 3) positions (m).
      payload_kg: one payload for every row, or (N,) one per row.
      rot_rad: None, or one rotation vector (3,) or (N, 3) per row (rad).

    Raises:
      InputError: a payload count that does not match the rows, or a payload <= 0.
    """
    p = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    rot = [] if rot_rad is None else [_rot_columns(rot_rad, len(p))]
    return np.concatenate([p, *rot, _payload_column(payload_kg, len(p))], axis=1)


def inputs_of(
    n_in: int, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
) -> np.ndarray:
    """(N, n_in) inputs of a model with ``n_in`` inputs (module docstring).

    Args:
      n_in: 3, 4, 6 or 7.
      position_m: (N, 3) positions (m), or (N, n_in) inputs already (then ``payload_kg`` and
        ``rot_rad`` are None).
      payload_kg: one payload or (N,) per row (kg), needed by a payload-aware model when the
        positions have 3 columns; ignored by a payload-free one.
      rot_rad: one (3,) or (N, 3) commanded orientations (rad), needed by a model that reads
        the orientation; ignored by one that does not.

    Raises:
      InputError: a payload-aware model without a payload (``param="payload_kg"``), a model
        of the orientation without one (``param="rot_rad"``), or a bad payload.
    """
    p = np.asarray(position_m, dtype=np.float64)
    if p.ndim == 2 and p.shape[1] == n_in and n_in != 3 and payload_kg is None and rot_rad is None:
        return p
    p = p.reshape(-1, 3)
    cols = [p]
    if reads_orientation(n_in):
        if rot_rad is None:
            raise InputError(
                "the model reads the commanded orientation: give it (rotation vector, rad)",
                param="rot_rad",
            )
        cols.append(_rot_columns(rot_rad, len(p)))
    if reads_payload(n_in):
        if payload_kg is None:
            raise InputError(
                "the model is payload-aware: give the payload (kg)", param="payload_kg"
            )
        cols.append(_payload_column(payload_kg, len(p)))
    return p if len(cols) == 1 else np.concatenate(cols, axis=1)
