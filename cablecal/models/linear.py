"""The linear baseline: an affine least-squares error model, the honest comparison of every fit.

``e(p) = x @ A + b`` with ``x`` the position (m), the commanded orientation (rad) where the
rows vary it, and, for a payload-aware baseline, the payload (kg) last
(:mod:`cablecal.models.inputs`). It is an error model (:mod:`cablecal.models.protocol`):
``error_m``, ``to_dict`` / ``from_dict`` (``model.json["linear"]``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.models.inputs import INPUT_COUNTS, inputs_of
from cablecal.models.scaler import Scaler

__all__ = ["LinearBaseline", "fit_linear"]


@dataclasses.dataclass(frozen=True)
class LinearBaseline:
    """The affine least-squares inverse map ``e(p) = p @ A + b``.

    Attributes:
      A: (C, 3) matrix (m/m; m/rad for an orientation input, m/kg for a payload input),
        C = 3, 4, 6 or 7 inputs.
      b: (3,) offset (m).
    """

    A: np.ndarray
    b: np.ndarray

    KIND = "linear"

    @property
    def n_in(self) -> int:
        """Inputs: 3, 4, 6 or 7 (:mod:`cablecal.models.inputs`)."""
        return int(self.A.shape[0])

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) positions (m) [, payload kg: one or (N,)] [, commanded orientation rad], or
        (N, C) inputs -> (N, 3) predicted command - reached (m); ``station`` is not read."""
        return inputs_of(self.n_in, position_m, payload_kg, rot_rad) @ self.A + self.b

    def spread_m(self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None) -> None:
        """No spread: one deterministic fit."""
        return None

    def to_dict(self) -> dict[str, Any]:
        return {"A": self.A.tolist(), "b": self.b.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LinearBaseline:
        A = np.asarray(d["A"], dtype=np.float64)
        b = np.asarray(d["b"], dtype=np.float64)
        if A.ndim != 2 or A.shape[0] not in INPUT_COUNTS or A.shape[1] != 3 or b.shape != (3,):
            raise ValueError(f"linear baseline needs A (C, 3), C in {INPUT_COUNTS}, and b (3,)")
        return cls(A=A, b=b)


def fit_linear(x: np.ndarray, y: np.ndarray, *, ridge: float = 1e-8) -> LinearBaseline:
    """Affine least squares ``y ~ x @ A + b`` (tiny ridge on A so 1..3 rows still work).

    Args:
      x: (N, C) reached positions (m), then the payload (kg) for a payload-aware baseline.
      y: (N, 3) errors target - measured (m).
      ridge: penalty on A in standardised-input units (the offset is not penalised).

    Returns:
      The baseline. Example: ``fit_linear(p, e).error_m(p)`` reproduces ``e`` for affine e.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    sc = Scaler.fit(x)
    xn = sc.transform(x)
    phi = np.concatenate([xn, np.ones((len(x), 1))], axis=1)
    c = x.shape[1]
    reg = np.diag([ridge * max(len(x), 1)] * c + [0.0])
    coef = np.linalg.solve(phi.T @ phi + reg + 1e-12 * np.eye(c + 1), phi.T @ y)
    A = coef[:c] / sc.std[:, None]
    b = coef[c] - sc.mean @ A
    return LinearBaseline(A=A, b=b)
