"""What an error model reads: positions (m), and the payload (kg) for a payload-aware one."""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.errors import InputError

__all__ = ["model_inputs", "inputs_of"]


def model_inputs(position_m: np.ndarray, payload_kg: Any) -> np.ndarray:
    """(N, 4) inputs of a payload-aware model: positions (m) and the payload (kg).

    Args:
      position_m: (N, 3) positions (m).
      payload_kg: one payload for every row, or (N,) one per row.

    Raises:
      InputError: a payload count that does not match the rows, or a payload <= 0.
    """
    p = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    kg = np.asarray(payload_kg, dtype=np.float64)
    kg = np.full(len(p), float(kg)) if kg.ndim == 0 else kg.reshape(-1)
    if len(kg) != len(p):
        raise InputError(f"{len(kg)} payloads for {len(p)} positions", param="payload_kg")
    if not np.all(np.isfinite(kg)) or np.any(kg <= 0):
        raise InputError(f"must be > 0 kg, got {float(kg.min()):g}", param="payload_kg")
    return np.concatenate([p, kg[:, None]], axis=1)


def inputs_of(n_in: int, position_m: np.ndarray, payload_kg: Any = None) -> np.ndarray:
    """(N, n_in) inputs of a model with ``n_in`` inputs (3: positions; 4: with the payload).

    Args:
      n_in: 3 or 4.
      position_m: (N, 3) positions (m), or (N, n_in) inputs already (then ``payload_kg`` is None).
      payload_kg: one payload or (N,) per row (kg), needed when ``n_in`` is 4 and the positions
        have 3 columns; ignored by a 3-input model.

    Raises:
      InputError: a 4-input model without a payload (``param="payload_kg"``), or a bad payload.
    """
    p = np.asarray(position_m, dtype=np.float64)
    if p.ndim == 2 and p.shape[1] == n_in and (n_in == 3 or payload_kg is None):
        return p
    p = p.reshape(-1, 3)
    if n_in == 3:
        return p
    if payload_kg is None:
        raise InputError("the model is payload-aware: give the payload (kg)", param="payload_kg")
    return model_inputs(p, payload_kg)
