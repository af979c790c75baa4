"""Composition of error models: a prior plus a residual fitted on what the prior leaves.

``Sum(prior, residual).error_m(p) = prior.error_m(p) + residual.error_m(p)``: a network on the
identified physics (``fit --physics``), or on any other error model. The spread is the
residual's (the prior is one deterministic model) plus the prior's where it has one.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.models.protocol import ErrorModel

__all__ = ["Sum"]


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
        self, position_m: np.ndarray, payload_kg: Any = None, station: Any = None
    ) -> np.ndarray:
        """(N, 3) ``prior(p) + residual(p)`` (m), both at the rows' ``station``."""
        return self.prior.error_m(position_m, payload_kg, station) + self.residual.error_m(
            position_m, payload_kg, station
        )

    def spread_m(self, position_m: np.ndarray, payload_kg: Any = None) -> np.ndarray | None:
        """(N, 3) the spread of the parts combined in quadrature (m), or None if neither has one."""
        parts = [
            s
            for s in (m.spread_m(position_m, payload_kg) for m in (self.prior, self.residual))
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
