"""Composition of error models: a prior plus a residual fitted on what the prior leaves, and a
weighted blend of two models of the same errors.

``Sum(prior, residual).error_m(p) = prior.error_m(p) + residual.error_m(p)``: a network on the
identified physics (``fit --physics``), or on any other error model. The spread is the
residual's (the prior is one deterministic model) plus the prior's where it has one.

``Blend(base, other, w).error_m(p) = (1 - w) base.error_m(p) + w other.error_m(p)``: a few-row
fit's network with a kernel field (:mod:`cablecal.learn.blend`); the spread is the base's,
scaled by ``1 - w``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.models.protocol import ErrorModel

__all__ = ["Blend", "Sum"]


@dataclasses.dataclass(frozen=True)
class Sum:
    """``prior + residual``, both error models (m).

    Attributes:
      prior: the model underneath (e.g. :class:`cablecal.models.prior.PhysicsPrior`).
      residual: the model of what the prior leaves (e.g. a
        :class:`cablecal.models.ensemble.Network`).
    """

    prior: ErrorModel
    residual: ErrorModel

    KIND = "sum"

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) ``prior(p) + residual(p)`` (m), both at the rows' ``station`` and commanded
        orientation ``rot_rad``."""
        return self.prior.error_m(
            position_m, payload_kg, station, rot_rad=rot_rad
        ) + self.residual.error_m(position_m, payload_kg, station, rot_rad=rot_rad)

    def spread_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray | None:
        """(N, 3) the spread of the parts combined in quadrature (m), or None if neither has one."""
        parts = [
            s
            for s in (
                m.spread_m(position_m, payload_kg, rot_rad) for m in (self.prior, self.residual)
            )
            if s is not None
        ]
        if not parts:
            return None
        return np.sqrt(sum(np.square(s) for s in parts))

    def to_dict(self) -> dict[str, Any]:
        """``{"kind": "sum", "prior": {...}, "residual": {...}}`` (each part's own form)."""
        return {
            "kind": self.KIND,
            "prior": {"kind": self.prior.KIND, **self.prior.to_dict()},
            "residual": {"kind": self.residual.KIND, **self.residual.to_dict()},
        }


@dataclasses.dataclass(frozen=True)
class Blend:
    """``(1 - weight) base + weight other``, both error models of the same errors (m).

    Attributes:
      base: the main model (a :class:`cablecal.models.ensemble.Network`).
      other: the model blended in (a :class:`cablecal.models.kernel.KernelField`).
      weight: the other's share, in [0, 1].
    """

    base: ErrorModel
    other: ErrorModel
    weight: float

    KIND = "blend"

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) the weighted mean of the two models' errors (m)."""
        a = self.base.error_m(position_m, payload_kg, station, rot_rad=rot_rad)
        b = self.other.error_m(position_m, payload_kg, station, rot_rad=rot_rad)
        return a + self.weight * (b - a)

    def spread_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray | None:
        """(N, 3) the base's spread times its share (m), or None."""
        s = self.base.spread_m(position_m, payload_kg, rot_rad)
        return None if s is None else (1.0 - self.weight) * s

    def to_dict(self) -> dict[str, Any]:
        """``{"kind": "blend", "weight": w, "base": {...}, "other": {...}}``."""
        return {
            "kind": self.KIND,
            "weight": self.weight,
            "base": {"kind": self.base.KIND, **self.base.to_dict()},
            "other": {"kind": self.other.KIND, **self.other.to_dict()},
        }
