"""Per-column standardisation of network inputs and outputs (m; kg for a payload column)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["Scaler"]


@dataclasses.dataclass(frozen=True)
class Scaler:
    """Per-column standardisation ``(v - mean) / std``.

    Attributes:
      mean: (C,) column means (m; kg for a payload column).
      std: (C,) column standard deviations, floored so they are never 0.
    """

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, v: np.ndarray, *, floor: float | np.ndarray = 1e-6) -> Scaler:
        """Fit on rows ``v`` (N, C), N >= 1 (std floored at ``floor``, one value or (C,);
        1.0 when N = 1)."""
        v = np.asarray(v, dtype=np.float64)
        std = v.std(axis=0) if len(v) > 1 else np.ones(v.shape[1])
        return cls(mean=v.mean(axis=0), std=np.maximum(std, floor))

    def transform(self, v: np.ndarray) -> np.ndarray:
        return (np.asarray(v) - self.mean) / self.std

    def inverse(self, vn: np.ndarray) -> np.ndarray:
        return np.asarray(vn) * self.std + self.mean

    def to_dict(self) -> dict[str, list[float]]:
        return {"mean": [float(v) for v in self.mean], "std": [float(v) for v in self.std]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scaler:
        mean = np.asarray(d["mean"], dtype=np.float64)
        std = np.asarray(d["std"], dtype=np.float64)
        if mean.ndim != 1 or mean.shape != std.shape or not len(mean) or not np.all(std > 0):
            raise ValueError("scaler needs as many means as positive stds (one per column)")
        return cls(mean=mean, std=std)
