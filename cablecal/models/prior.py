"""The physics prior: the identified robot's own correction as an error model.

``cablecal fit DATA --physics ROBOT.toml`` (a robot config, usually from ``cablecal identify``)
makes the model's correction the physics' correction plus a network trained on what the physics
leaves::

    e(p) = e_phys(p) + net(p),     e_phys(p) = c(T p) - p

where ``c(q)`` is the command the physics needs to make the tracked point reach ``q``
(:func:`cablecal.models.physics.commands_for`, Newton through the catenary oracle) and ``T`` the
identified tracker -> robot transform, applied when the data is in the frame the robot was
identified on (as :func:`cablecal.deploy.evaluate.evaluate_robot` does). The physics needs the
payload of every row: a payload-aware model's input, else the model's one payload. On a
platform robot that commands its orientation, rows at orientations of their own (``rot_rad``)
have their command solved at that orientation: the controller's lengths at it and the rest
started from it, as ``identify`` does (:func:`posed_rot_rad`); other rows, and every other
robot, keep the program of before.

The prior travels inside ``model.json`` (``physics``: its physics model, path and hash), so a
model directory stays self-contained; ``export`` and ``verify`` see the sum through
:class:`cablecal.models.modeldir.Compensator` (the prior plus the network,
:class:`cablecal.models.compose.Sum`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import sha256_bytes
from cablecal.errors import InputError
from cablecal.models.physics import Physics, commands_for, load_physics
from cablecal.models.platform_physics import platform_commands_for
from cablecal.models.sidecar import read_sidecar
from cablecal.sim.robot import commands_orientation

__all__ = ["CHUNK", "PhysicsPrior", "load_prior", "posed_rot_rad"]

CHUNK = 256
"""Rows go through the physics' Newton solve in chunks of this many (the last one padded), so it
compiles once for every call: training rows, CV rows, export grids, verify samples."""


@dataclasses.dataclass(frozen=True)
class PhysicsPrior:
    """The physics a model adds under its network.

    Attributes:
      physics: the physics model (:class:`cablecal.models.physics.Physics`).
      use_frame: map positions by the identified tracker -> robot transform first.
      path: the robot config it was read from.  toml_sha256: that file's hash (None for a
        built-in name).
      identify: the identify sidecar's summary (data hashes, CV metrics) or None.
    """

    physics: Physics
    use_frame: bool
    path: str
    toml_sha256: str | None
    identify: dict[str, Any] | None

    KIND = "physics"

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) positions (m), payload (kg: one, or (N,)) -> (N, 3) ``c(T p) - p`` (m);
        ``station``: (N,) the rows' stations for :meth:`robot_frame_m` (None: default frame);
        ``rot_rad``: (3,) or (N, 3) the rows' commanded orientations (rad; None: the
        platform's own), read where the robot commands its orientation (:func:`posed_rot_rad`).

        Raises:
          InputError: no payload (``param="payload_kg"``), or no finite command for a row.
        """
        posed = posed_rot_rad(self.physics.robot, rot_rad, len(np.reshape(position_m, (-1, 3))))
        fn = commands_for if posed is None else _posed_commands
        p, cmd = self.in_robot_frame_chunks(fn, position_m, payload_kg, station, posed)
        if not np.all(np.isfinite(cmd)):
            raise InputError(f"{self.path}: the physics gives no finite command for some rows")
        return cmd - p

    def in_robot_frame_chunks(
        self,
        fn: Any,
        position_m: np.ndarray,
        payload_kg: Any,
        station: Any = None,
        posed_rad: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(p, fn(physics, T p, kg))``: the (N, 3) positions (m) and ``fn``'s (N, 3) rows at
        them in the robot frame, in chunks of :data:`CHUNK` rows (the last padded with its last
        row), so every call runs one compiled program; with ``posed_rad`` (N, 3) (the rows'
        commanded orientations, rad) ``fn(physics, T p, kg, posed)``.

        Raises:
          InputError: no payload (``param="payload_kg"``).
        """
        if payload_kg is None:
            raise InputError("the physics prior needs the payload (kg)", param="payload_kg")
        p = np.asarray(position_m, np.float64).reshape(-1, 3)
        n = len(p)
        if n == 0:
            return p, np.zeros((0, 3))
        kg = np.broadcast_to(np.asarray(payload_kg, np.float64), (n,))
        q = self.robot_frame_m(p, station)
        size = -(-n // CHUNK) * CHUNK
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], size - n, axis=0)])  # noqa: E731
        qp, kp = pad(q), pad(kg)
        extra = () if posed_rad is None else (pad(np.asarray(posed_rad, np.float64)),)
        parts = [
            fn(
                self.physics,
                qp[i : i + CHUNK],
                kp[i : i + CHUNK],
                *(a[i : i + CHUNK] for a in extra),
            )
            for i in range(0, size, CHUNK)
        ]
        return p, np.concatenate(parts)[:n]

    @classmethod
    def identified(cls, physics: Physics) -> PhysicsPrior:
        """The prior of a physics just identified on data in its own frame (no file yet)."""
        return cls(physics=physics, use_frame=True, path="", toml_sha256=None, identify=None)

    def robot_frame_m(self, position_m: np.ndarray, station: Any = None) -> np.ndarray:
        """(N, 3) positions of the data's frame in the robot frame (m): ``T p`` when the data is
        in the frame the robot was identified on, else ``p``. ``T`` is the frame of each row's
        station (``station``: (N,) labels) when the physics has one per station, else (and for
        ``station`` None) the one identified frame
        (:meth:`cablecal.models.physics.Physics.robot_frame_m`)."""
        p = np.asarray(position_m, np.float64).reshape(-1, 3)
        if not self.use_frame:
            return p
        return self.physics.robot_frame_m(p, station)

    def spread_m(self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None) -> None:
        """No spread: one identified model (its standard errors are in the sidecar)."""
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form for ``model.json["physics"]``."""
        return {
            "path": self.path,
            "toml_sha256": self.toml_sha256,
            "use_frame": self.use_frame,
            "model": self.physics.to_dict(),
            "identify": self.identify,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PhysicsPrior:
        """Inverse of :meth:`to_dict`."""
        return cls(
            physics=Physics.from_dict(d["model"], source="model.json physics"),
            use_frame=bool(d["use_frame"]),
            path=str(d["path"]),
            toml_sha256=d.get("toml_sha256"),
            identify=d.get("identify"),
        )


def posed_rot_rad(robot: Any, rot_rad: Any, n: int) -> np.ndarray | None:
    """(n, 3) the rows' commanded orientations where they change what the controller commands:
    a robot that commands its orientation (:func:`cablecal.sim.robot.commands_orientation`)
    and some row not at the platform's own ``command_rotvec_rad`` (the test of ``identify``'s
    rows); else None (the program of before)."""
    if rot_rad is None or not commands_orientation(robot):
        return None
    rot = np.broadcast_to(np.asarray(rot_rad, np.float64).reshape(-1, 3), (n, 3))
    own = np.asarray(robot.platform.command_rotvec_rad, np.float64).reshape(1, 3)
    return None if np.array_equal(rot, np.broadcast_to(own, rot.shape)) else np.array(rot)


def _posed_commands(physics: Physics, q: np.ndarray, kg: np.ndarray, rot: np.ndarray):
    """(n, 3) the platform's tool-point commands at each row's commanded orientation."""
    return platform_commands_for(physics, q, kg, rotvec_rad=rot)


def load_prior(path: str | Path, data_frame: str) -> PhysicsPrior:
    """The physics prior of a robot config for data measured in ``data_frame``.

    Args:
      path: a robot config TOML (``<path>.json`` from ``cablecal identify`` beside it gives
        the complete identified model), or a built-in robot name.
      data_frame: the training data's frame ("robot" or "tracker").

    Raises:
      InputError: a model directory instead of a robot config (``param="physics"``), or data
        in the tracker frame for a robot with no identified tracker frame.
      ConfigError: an unreadable config or sidecar.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(
            f"{p} is a directory (a model?); the physics prior is a robot config TOML, e.g. "
            "from 'cablecal identify'",
            param="physics",
        )
    physics, fitted_frame = load_physics(path)
    if data_frame == "tracker" and fitted_frame != "tracker":
        raise InputError(
            f"the data is in the tracker frame, but {path} has no identified tracker frame; "
            "import the data into the robot frame"
        )
    meta = read_sidecar(path)
    summary = None
    if meta is not None:
        summary = {
            "data_sha256": [f.get("sha256") for f in meta.get("data", [])],
            "metrics": meta.get("metrics"),
        }
    return PhysicsPrior(
        physics=physics,
        use_frame=fitted_frame is not None and fitted_frame == data_frame,
        path=str(path),
        toml_sha256=sha256_bytes(p.read_bytes()) if p.is_file() else None,
        identify=summary,
    )
