"""The physics model being identified: where the true robot lands for a command, and back.

The controller commands cable lengths from the *nominal* robot's IK of the target
(:func:`cablecal.sim.robot.command_lengths`, or the lengths a dataset recorded). The true robot
(nominal + deviations, :mod:`cablecal.identify.params`) pays out ``(1 + scale) * length +
homing + curve * (length - reference)^2`` per winch (``reference``: the nominal length at the
workspace centre) and comes to rest where its elastic catenary cables (pulleys, sag; straight
when the weight is 0) balance the payload (:func:`cablecal.sim.catenary_oracle.equilibrium`).
The tracker reads the reflector (attachment point - offset) in its own frame; ``frame`` maps it
to the robot frame: ``p_robot = R(w) (R0 p_tracker + t0) + tau``.

:func:`reached` is the forward map (command -> reached, robot frame); :func:`commands_for` its
inverse by Newton's method (the command that reaches a point), which is how a physics model
compensates and how it is compared with learned compensators (``target - commands_for(...)``).
Pure JAX; the identification runs it in float64.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import ConfigError
from cablecal.models.frames import (
    map_by_station,
    rotation_matrix,
    stations_from_dict,
    stations_to_dict,
    to_robot_frame,
)
from cablecal.models.physics_values import (
    COMMAND_ROWS,
    RIG_GROUPS,
    WEIGHT_FLOOR_N_PER_M,
    Nominal,
    damped_newton,
    in_blocks,
    mount_compliance_m_per_n,
    paid_out_m,
    true_values,
    winch_reference_m,
)
from cablecal.models.platform_physics import (
    PlatformNominal,
    platform_commands_for,
    platform_deviations,
    reached_pose,
)
from cablecal.models.regions import Regions
from cablecal.models.sidecar import read_sidecar, sidecar_of
from cablecal.sim.catenary_oracle import equilibrium, equilibrium_rest_jacobian
from cablecal.sim.config import load_robot, robot_from_dict
from cablecal.sim.rig import effective_ea_n, rig_deviations
from cablecal.sim.robot import Robot, command_lengths

__all__ = [
    "rotation_matrix",
    "Nominal",
    "Physics",
    "WEIGHT_FLOOR_N_PER_M",
    "winch_reference_m",
    "paid_out_m",
    "true_values",
    "nominal_of",
    "reached",
    "to_robot_frame",
    "COMMAND_ROWS",
    "commands_for",
    "load_physics",
]


@dataclasses.dataclass(frozen=True)
class Physics:
    """A complete physics model: the controller's nominal robot, deviations, tracker frame.

    Attributes:
      robot: the nominal robot (its IK makes the commanded lengths).
      deviations: group -> deviation array (:mod:`cablecal.identify.params`), NumPy.
      frame_rotation: (3, 3) tracker -> robot rotation (identity for robot-frame data).
      frame_translation_m: (3,) tracker -> robot translation (m).
      stations: per measurement station ``{label: (rotation (3, 3), translation_m (3,),
        scale)}``, ``p_robot = scale * rotation @ p + translation_m``; None: one frame (the
        two above) for every row.
      default_station: the station whose frame rows without a station use (the one with the
        most rows; its rotation and translation are also ``frame_rotation`` and
        ``frame_translation_m``), or None.
      regions: the planes that give rows without a station label theirs (each region's frame
        is the station of its label, :class:`cablecal.models.regions.Regions`), or None.
    """

    robot: Robot
    deviations: dict[str, np.ndarray]
    frame_rotation: np.ndarray
    frame_translation_m: np.ndarray
    stations: dict[str, tuple[np.ndarray, np.ndarray, float]] | None = None
    default_station: str | None = None
    regions: Regions | None = None

    def robot_frame_m(self, position_m: np.ndarray, station: Any = None) -> np.ndarray:
        """(N, 3) data-frame positions in the robot frame (m), each by its station's frame.

        Args:
          position_m: (N, 3) positions (m).
          station: (N,) station labels, or None: each point's region's frame (with
            ``regions``), else the default frame (the default station's, with stations).

        Raises:
          InputError: a label the physics has no frame for.
        """
        p = np.asarray(position_m, np.float64).reshape(-1, 3)
        if self.stations is None:
            return p @ np.asarray(self.frame_rotation).T + self.frame_translation_m
        if station is None and self.regions is not None:
            station = self.regions.label_of(p)
        return map_by_station(p, station, self.stations, self.default_station)

    def in_float64(self) -> tuple[Robot, dict[str, jax.Array]]:
        """The robot and the deviations as float64 JAX arrays (call inside
        ``jax.enable_x64(True)``): the arguments of the float64 programs."""
        robot = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), self.robot)
        return robot, {k: jnp.asarray(v, jnp.float64) for k, v in self.deviations.items()}

    @classmethod
    def of_config(cls, robot: Robot) -> Physics:
        """The physics a robot config describes: nominal + its ``[errors]``, robot frame."""
        e, n, zero = robot.errors, robot.n_cables, np.float64(0.0)
        dev = {
            "anchor_m": np.asarray(e.anchor_offset_m, np.float64).reshape(n, 3),
            "winch_scale": np.asarray(e.winch_scale, np.float64),
            "winch_homing_m": np.asarray(e.winch_homing_m, np.float64),
            **{"winch_curve": np.zeros(n), "ea_rel": zero, "attach_offset_m": np.zeros(3)},
            **{"pulley_radius_m": zero, "weight_n_per_m": zero, "frame": np.zeros(6)},
        }
        if robot.platform is not None:  # the true platform's offsets
            dev |= platform_deviations(robot.platform)
        dev |= rig_deviations(robot)
        return cls(robot, dev, np.eye(3), np.zeros(3))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (nominal config, deviations, frame) for the sidecar."""
        cfg = {
            s: {k: v for k, v in t.items() if v is not None} if isinstance(t, dict) else t
            for s, t in self.robot.config.items()
        }
        out = {
            "nominal": cfg,
            "deviations": {k: np.asarray(v).tolist() for k, v in self.deviations.items()},
            "frame": {
                "rotation": np.asarray(self.frame_rotation).tolist(),
                "translation_m": np.asarray(self.frame_translation_m).tolist(),
            },
        }
        if self.stations is not None:
            out["stations"] = stations_to_dict(self.stations)
            out["default_station"] = self.default_station
        if self.regions is not None:
            out["regions"] = self.regions.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "sidecar") -> Physics:
        """Inverse of :meth:`to_dict`."""
        robot = robot_from_dict(d["nominal"], source=source)
        dev = {k: np.asarray(v, np.float64) for k, v in d["deviations"].items()}
        dev.setdefault("winch_curve", np.zeros(robot.n_cables))  # sidecars before the group
        fr = d["frame"]
        stations = stations_from_dict(d.get("stations"))  # None: one frame (older sidecars)
        rot, tr = np.asarray(fr["rotation"]), np.asarray(fr["translation_m"])
        regions = Regions.from_dict(d.get("regions"))
        return cls(robot, dev, rot, tr, stations, d.get("default_station"), regions)


def nominal_of(robot: Robot) -> Nominal | PlatformNominal:
    """The nominal values of a robot config: a point mass's, or a platform robot's."""
    return Nominal.of(robot) if robot.platform is None else PlatformNominal.of(robot)


def reached(
    nom: Nominal,
    dev: dict[str, jax.Array],
    target_m: jax.Array,
    lengths_m: jax.Array,
    payload_kg: jax.Array,
    *,
    iterations: int = 8,
) -> jax.Array:
    """(N, 3) where the true robot's tracked point comes to rest (robot frame, m).

    Args:
      nom: nominal values.
      dev: deviations by group (physical units).
      target_m: (N, 3) commanded targets (m): the payload starts there.
      lengths_m: (N, n) commanded cable lengths (m).
      payload_kg: (N,) payloads (kg).
      iterations: catenary Newton iterations per row.
    """
    if isinstance(nom, PlatformNominal):  # a platform robot: its tool point
        return reached_pose(nom, dev, target_m, lengths_m, payload_kg, iterations)[0]
    tv = true_values(nom, dev)
    rest = paid_out_m(tv, nom.winch_reference_m, lengths_m)
    start = target_m + jnp.asarray(nom.attach_offset_m)

    def one(x0: jax.Array, L: jax.Array, m: jax.Array) -> jax.Array:
        return equilibrium(
            x0,
            tv["anchors_m"],
            L,
            _cable_ea(tv, L, x0),
            tv["weight_n_per_m"],
            m,
            tv["pulley_radius_m"],
            iterations=iterations,
        )

    return jax.vmap(one)(start, rest, payload_kg) - tv["attach_offset_m"]


def _cable_ea(tv: dict[str, jax.Array], rest_m: jax.Array, point_m: jax.Array) -> jax.Array:
    """() or (n,) the cables' EA (N); with mount compliance the EA of each cable and its mount
    in series (:func:`cablecal.sim.rig.effective_ea_n`; a 3 x 3 compliance along the cable
    from the commanded attachment point ``point_m``, :func:`mount_compliance_m_per_n`)."""
    if "compliance_m_per_n" not in tv and "compliance_3x3" not in tv:
        return tv["ea_n"]
    c = mount_compliance_m_per_n(tv, point_m)
    if "compliance_3x3" in tv:  # it may stiffen a cable, to at most 10 x its own stiffness
        low = -0.9 * rest_m / tv["ea_n"]
        c = c + jax.lax.stop_gradient(jnp.maximum(c, low) - c)
    return effective_ea_n(rest_m, tv["ea_n"], c)


def _reached_with_jacobian(robot, nom, dev, c, mm, iterations: int = 8):
    """One row of :func:`reached` for the command ``c`` (3,) with the nominal IK's lengths,
    and its (3, 3) derivative in ``c`` (the implicit one of the rest point, chained with the
    IK's and the winches'; with the rig groups, forward mode through the solver's own
    implicit derivative)."""
    if any(g in dev for g in RIG_GROUPS):
        one = lambda cc: reached(nom, dev, cc[None], command_lengths(robot, cc[None]), mm[None])[0]  # noqa: E731
        jac, x = jax.jacfwd(lambda cc: (one(cc),) * 2, has_aux=True)(c)
        return x, jac
    tv = true_values(nom, dev)
    lengths = lambda cc: command_lengths(robot, cc[None])[0]  # noqa: E731
    dl_dc, length = jax.jacfwd(lambda cc: (lengths(cc),) * 2, has_aux=True)(c)
    # d rest / d length: the scale and the curve's slope
    slope = 1.0 + tv["winch_scale"] + 2.0 * tv["winch_curve"] * (length - nom.winch_reference_m)
    x, dx_drest = equilibrium_rest_jacobian(
        c + jnp.asarray(nom.attach_offset_m),
        tv["anchors_m"],
        paid_out_m(tv, nom.winch_reference_m, length),
        tv["ea_n"],
        tv["weight_n_per_m"],
        mm,
        tv["pulley_radius_m"],
        iterations=iterations,
    )
    return x - tv["attach_offset_m"], dx_drest @ (slope[:, None] * dl_dc)


@partial(jax.jit, static_argnames=("iterations",))
def _invert(robot, dev, p, m, iterations):
    nom = Nominal.of(robot)

    def one(pp: jax.Array, mm: jax.Array) -> jax.Array:
        return damped_newton(
            pp, lambda c: _reached_with_jacobian(robot, nom, dev, c, mm), iterations
        )

    return jax.vmap(one)(p, m)


@functools.cache
def _inverter(iterations: int) -> Callable[..., jax.Array]:
    """``f(robot, dev, p, m)``: :func:`_invert` with ``iterations`` bound, one function object
    per count (with the compile cache off, ``jax.jit`` of the same function reuses its compiled
    program; a new function every call would compile again)."""
    return lambda r, d, pp, mm: _invert(r, d, pp, mm, iterations)


def commands_for(
    physics: Physics, reached_m: np.ndarray, payload_kg: np.ndarray, *, iterations: int = 8
) -> np.ndarray:
    """(N, 3) commands that make the physics model reach ``reached_m`` (robot frame, m).

    Newton on ``reached(c) = p`` from ``c = p`` with the forward map's exact Jacobian (steps of
    at most 5 cm; the map is close to the identity, but not in the soft corners where a cable
    goes slack), at most ``iterations`` steps, fewer once every row's step is below
    :data:`cablecal.models.physics_values.NEWTON_TOL_M`. Runs in float64, :data:`COMMAND_ROWS`
    rows per call.
    """
    if physics.robot.platform is not None:  # the tool point's command
        return platform_commands_for(physics, reached_m, payload_kg, iterations=iterations)
    with jax.enable_x64(True):
        robot, dev = physics.in_float64()
        return in_blocks(
            f"commands_for/{iterations}",
            _inverter(iterations),
            (robot, dev),
            np.asarray(reached_m, np.float64),
            np.asarray(payload_kg, np.float64),
        )


def load_physics(path: str | Path) -> tuple[Physics, str | None]:
    """The physics of a robot config file: from its ``identify`` sidecar when there is one.

    Args:
      path: a robot config TOML (or built-in name). ``<path>.json`` written by ``cablecal
        identify`` beside it gives the complete identified model.

    Returns:
      ``(physics, data_frame)``: the model, and the frame ("robot"/"tracker") of the data it was
      identified on (None without a sidecar: nominal + ``[errors]``, robot frame).

    Raises:
      ConfigError: the config or its sidecar is unreadable.
    """
    robot = load_robot(path)
    meta = read_sidecar(path)
    if meta is None:
        return Physics.of_config(robot), None
    try:
        return Physics.from_dict(meta["physics"], source=str(sidecar_of(path))), meta.get(
            "data_frame"
        )
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{sidecar_of(path)}: not an identify sidecar: {exc}") from None
