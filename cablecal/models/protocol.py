"""What an error model is: one protocol for the linear baseline, the physics, the network, sums.

An error model maps positions (and, on a platform robot commanded at orientations of its own,
each row's commanded orientation: ``rot_rad``) to the error ``command - reached`` (m, robot
frame): the
correction a controller adds to a target ``t`` is ``e(t)``, so it commands ``t + e(t)``. In the
spirit of optax's ``GradientTransformation``, the protocol is a few plain functions, and the
implementations are small frozen dataclasses:

- :class:`cablecal.models.linear.LinearBaseline`: an affine least-squares field;
- :class:`cablecal.models.prior.PhysicsPrior`: the identified robot physics, ``c(T p) - p``;
- :class:`cablecal.models.ensemble.Network`: an ensemble of MLPs;
- :class:`cablecal.models.compose.Sum`: a prior plus a residual model fitted on what the prior
  leaves (physics + network, baseline + network, ...).

``learn`` and ``identify`` produce error models; ``deploy`` (evaluate, export, verify) and the
report consume only this protocol.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["ErrorModel", "command_m"]


@runtime_checkable
class ErrorModel(Protocol):
    """The error field ``e(p) = command - reached`` (m).

    Attributes:
      KIND: the model's name in a model directory ("linear", "physics", "network", "sum").
    """

    KIND: str

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) positions (m) [, payload kg: one or (N,)] -> (N, 3) error (m).

        A model that needs the payload (a payload-aware network, the physics) raises
        ``InputError(param="payload_kg")`` without one; one that does not ignores it.
        ``station``: (N,) the rows' measurement stations, read by a model whose frames depend
        on them (the physics prior); None: the default frame; the others ignore it.
        ``rot_rad``: (3,) or (N, 3) the rows' commanded orientations (rotation vectors, rad),
        read by a model whose inputs include it (:mod:`cablecal.models.inputs`: it raises
        ``InputError(param="rot_rad")`` without one) and by the physics prior (each row's
        command solved at its orientation; None: the platform's own); the others ignore it.
        """
        ...

    def spread_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray | None:
        """(N, 3) the model's own spread (m: an ensemble's standard deviation), or None."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """The model's JSON form (what a model directory stores of it)."""
        ...


def command_m(model: ErrorModel, target_m: np.ndarray, payload_kg: Any = None) -> np.ndarray:
    """(N, 3) targets (m) -> (N, 3) commands ``t + e(t)`` (m) of any error model.

    Example: ``command_m(LinearBaseline(np.zeros((3, 3)), b), t)`` is ``t + b``.
    """
    t = np.asarray(target_m, dtype=np.float64).reshape(-1, 3)
    return t + model.error_m(t, payload_kg)
