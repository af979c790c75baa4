"""The physics as the orientation error model's prior: the identified platform's own orientation.

``cablecal fit DATA --physics ROBOT.toml`` on a platform dataset with measured orientations
puts the orientation error model, as the position model, on the physics: its orientation error
at a reached position ``p`` is

    w(p) = w_phys(p) + net(p),     w_phys(p) = log(R_F^T R(c(T p)) R_cmd^T)

with ``c(T p)`` the command the physics needs to reach ``p`` (the position prior's,
:class:`cablecal.models.prior.PhysicsPrior`), ``R(c)`` the orientation the identified platform
rests at for that command (:func:`cablecal.models.platform_physics.platform_orientation_for`),
``R_F`` the identified tracker -> robot rotation (where the data is in that frame) and
``R_cmd`` the nominal robot's commanded orientation, or each row's own (``rot_rad``: on a robot
that commands its orientation the command and the rest are solved at it, as the position
prior's, :func:`cablecal.models.prior.posed_rot_rad`). The network then learns what the physics
leaves of the orientation: on CoGiRo the physics already holds the nominal statics' tilt
(2-17 mrad) and the identified deviations' share of it.

The prior travels in the orientation entry of ``model.json`` (``physics``, with ``kind``
``"orientation"``), so ``evaluate``, ``export`` and ``verify`` see the sum through the
orientation :class:`cablecal.models.modeldir.Compensator`; a model.json without it loads as
before.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.data.orientation import matrix_to_rotvec, rotvec_to_matrix
from cablecal.errors import InputError
from cablecal.models.platform_physics import platform_orientation_for
from cablecal.models.prior import PhysicsPrior, posed_rot_rad

__all__ = ["KIND", "OrientationPrior", "is_orientation_prior"]

KIND = "orientation"
"""``model.json["orientation"]["physics"]["kind"]`` of this prior."""


def is_orientation_prior(d: Any) -> bool:
    """A model.json ``physics`` entry of an orientation prior (else a position prior's)."""
    return isinstance(d, dict) and d.get("kind") == KIND


@dataclasses.dataclass(frozen=True)
class OrientationPrior:
    """The physics' orientation error, an error model in rad (the orientation model's prior).

    Attributes:
      prior: the position prior it is read through (physics, frame, provenance).
    """

    prior: PhysicsPrior

    KIND = "physics_orientation"

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) positions (m), payload (kg: one, or (N,)) -> (N, 3) ``w_phys`` (rad);
        ``rot_rad``: (3,) or (N, 3) the rows' commanded orientations (rad; None: the
        platform's own).

        Raises:
          InputError: no payload (``param="payload_kg"``), or no finite orientation for a row.
        """
        physics = self.prior.physics
        n = len(np.reshape(position_m, (-1, 3)))
        posed = posed_rot_rad(physics.robot, rot_rad, n)
        fn = platform_orientation_for if posed is None else _posed_orientation
        _, rotvec = self.prior.in_robot_frame_chunks(fn, position_m, payload_kg, station, posed)
        if len(rotvec) == 0:
            return np.zeros((0, 3))
        rest = rotvec_to_matrix(rotvec)
        if self.prior.use_frame:  # the rest orientation in the data's frame
            rest = np.asarray(physics.frame_rotation).T @ rest
        own = np.asarray(physics.robot.platform.command_rotvec_rad, np.float64)
        cmd = rotvec_to_matrix(own if rot_rad is None else np.asarray(rot_rad, np.float64))
        w = matrix_to_rotvec(rest @ np.swapaxes(cmd, -1, -2))
        if not np.all(np.isfinite(w)):
            raise InputError(f"{self.prior.path}: the physics gives no finite orientation")
        return w

    def spread_m(self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None) -> None:
        """No spread: one identified model."""
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form for the orientation entry's ``physics`` (``kind`` "orientation")."""
        return {"kind": KIND, **self.prior.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OrientationPrior:
        """Inverse of :meth:`to_dict`."""
        return cls(PhysicsPrior.from_dict({k: v for k, v in d.items() if k != "kind"}))


def _posed_orientation(physics: Any, q: np.ndarray, kg: np.ndarray, rot: np.ndarray):
    """(n, 3) the rest orientations (rad) at the commands solved at each row's orientation."""
    return platform_orientation_for(physics, q, kg, rotvec_rad=rot)
