"""The orientation a controller commands for a predicted orientation error, through the
nominal robot's statics.

A predicted error ``w`` (``R_reached = exp(w) R_cmd``) is cancelled to first order by
commanding ``exp(-w) R_cmd``; but a platform on elastic cables does not turn by exactly what
it is commanded (on ``cogiro`` 97-100 % of it, about 0.1 mrad short of a 6 mrad correction),
and a turned command moves the tool point too. Both are properties of the robot's statics
that the error model (fitted on rows at ``R_cmd``) does not see, so the command is solved on
the nominal robot (the config without its ``[errors]``, the float64 oracle of
:func:`cablecal.sim.platform_reach.platform_oracle_reach`): the correction ``c`` for which
the nominal robot commanded at ``exp(-c) R_cmd`` comes to rest turned by ``exp(-w)`` from its
rest at ``R_cmd`` (a fixed-point iteration ``c += log(R(c) R_wanted^T)``), and the shift
``dp`` of its tool point that this command causes (the position command is moved by ``-dp``).
A table of a robot that commands its orientation stores ``c`` in its ``correction_r*``
columns.

The robot the command is solved on (``command_robot``): ``nominal`` (the default); ``model``,
the identified physics a ``fit --physics`` model carries (its orientation prior's, else its
position prior's :class:`cablecal.models.physics.Physics`); or a robot config TOML (an
``identify`` output: the physics of its sidecar, e.g. one identified from rows commanded at
several orientations, which ``fit`` does not take). On a physics the rest comes from its
forward map :func:`cablecal.models.platform_physics.reached_pose` at the controller's lengths
for each commanded orientation (float64: the identified anchors, winches, EA, attachment
points, centre of mass and tool point), in the robot frame (a table's and ``verify``'s). What
the true robot turns per commanded turn depends on its anchors, winches and attachment points
(a millimetre on a 0.3 m lever is 0.3 %), so an identified robot helps only where it is closer
to the true one than the nominal is there (benchmarks/RESULTS.md, "The orientation command on
an identified robot").
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import InputError
from cablecal.models.orientation import compose_rotvecs
from cablecal.models.physics import load_physics
from cablecal.models.platform_physics import PlatformNominal, reached_pose
from cablecal.sim.platform_reach import platform_oracle_reach
from cablecal.sim.robot import Randomization, Robot, command_lengths, commands_orientation

__all__ = [
    "COMMAND_ROBOTS",
    "check_command_robot",
    "command_physics",
    "commands_orientation",
    "nominal_robot",
    "orientation_commands",
    "physics_posed_reach",
    "table_orientation",
    "posed_lengths",
    "TABLE_ORIENTATION_KEY",
    "table_rot_rad",
    "at_orientation",
    "model_pose_commands",
    "solves_on_model",
    "table_commands",
    "table_payload_kg",
    "table_at_orientation",
]

TABLE_ORIENTATION_KEY = "command_rotvec_rad"
"""A table's metadata key (JSON, C header, CSV sidecar) of the commanded orientation it was
written at (rad): a table of a model of the commanded orientation (export's orientation
option); ``verify`` drives the robot at it. Absent from other tables."""

COMMAND_ROBOTS = ("nominal", "model")
"""The named robots the orientation command can be solved on (besides a robot config TOML)."""

BLOCK_ROWS = 256
"""Rows per call of the physics' posed forward map (the last block padded: one program)."""


def nominal_robot(robot: Robot) -> Robot:
    """The robot as its controller knows it: no ``[errors]``, no per-world spreads."""
    zero = lambda tree: jax.tree.map(np.zeros_like, tree)  # noqa: E731
    plat = robot.platform.replace(errors=zero(robot.platform.errors))
    return robot.replace(errors=zero(robot.errors), platform=plat, randomization=Randomization())


def check_command_robot(command_robot: str) -> None:
    """Refuse a name not in :data:`COMMAND_ROBOTS` that is no robot config file
    (``param="command_robot"``)."""
    if command_robot not in COMMAND_ROBOTS and not Path(command_robot).is_file():
        raise InputError(
            f"unknown {command_robot!r}; use {', '.join(COMMAND_ROBOTS)} or a robot config TOML "
            "(from identify)",
            param="command_robot",
        )


def command_physics(comp: Any, robot: Robot, command_robot: str) -> Any:
    """The physics to solve the orientation command on: None for ``nominal``; for ``model`` the
    identified physics of a loaded compensator ``comp`` (a ``fit --physics`` model: its
    orientation prior's, else its position prior's); for a robot config TOML its physics
    (:func:`cablecal.models.physics.load_physics`: the identify sidecar's, else nominal +
    ``[errors]``).

    Raises:
      InputError: an unknown ``command_robot`` (``param="command_robot"``); ``model`` with no
        model, a model without a physics prior; a robot that does not command its orientation,
        or a physics of another robot (other cable count, no platform).
      ConfigError: an unreadable robot config.
    """
    check_command_robot(command_robot)
    if command_robot == "nominal":
        return None
    if not commands_orientation(robot):
        raise InputError(
            f"{command_robot}: the robot does not command its orientation (a platform of 6 or "
            "more cables whose IK uses the attachment points); nothing to solve",
            param="command_robot",
        )
    if command_robot != "model":
        return _same_robot(load_physics(command_robot)[0], robot, command_robot)
    if comp is None:
        raise InputError(
            "the orientation command on the model's physics needs the model directory",
            param="model",
        )
    comp = getattr(comp, "comp", comp)  # an AtPayload's model
    rot = comp.rotation
    prior = getattr(rot, "prior", None) if rot is not None else None
    prior = getattr(prior, "prior", None)  # the orientation prior's position prior
    prior = prior if prior is not None else getattr(comp, "prior", None)
    if prior is None:
        raise InputError(
            "model: the model carries no identified physics (not fitted on an identified robot)",
            param="command_robot",
        )
    return _same_robot(prior.physics, robot, f"model: the model's physics ({prior.path})")


def _same_robot(physics: Any, robot: Robot, what: str) -> Any:
    """``physics``, refused where it is not a platform of the robot's cable count."""
    if physics.robot.platform is None or physics.robot.n_cables != robot.n_cables:
        raise InputError(
            f"{what} is not a platform of {robot.n_cables} cables like the robot's",
            param="command_robot",
        )
    return physics


@jax.jit
def _posed_pose(robot, nom, dev, command_m, payload_kg, rotvec_rad):
    """(tool (B, 3), rotation vector (B, 3)) of a physics commanded at ``command_m`` and the
    orientations ``rotvec_rad`` (the controller's lengths there)."""
    lengths = command_lengths(robot, command_m, rotvec_rad=rotvec_rad)
    return reached_pose(nom, dev, command_m, lengths, payload_kg)


def physics_posed_reach(
    physics: Any, command_m: np.ndarray, payload_kg: float, rotvec_rad: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Where a platform physics' tool point rests, and its orientation (robot frame, float64),
    commanded at ``command_m`` (N, 3) and the orientations ``rotvec_rad`` (N, 3; None: the
    platform's own): the counterpart of
    :func:`cablecal.sim.platform_reach.platform_oracle_reach` on an identified robot."""
    cmd = np.asarray(command_m, np.float64).reshape(-1, 3)
    n = len(cmd)
    w_cmd = np.asarray(physics.robot.platform.command_rotvec_rad, np.float64)
    rv = np.broadcast_to(w_cmd, cmd.shape) if rotvec_rad is None else rotvec_rad
    rv = np.asarray(rv, np.float64).reshape(-1, 3)
    size = -(-n // BLOCK_ROWS) * BLOCK_ROWS
    pad = lambda v: np.concatenate([v, np.repeat(v[-1:], size - n, axis=0)])  # noqa: E731
    cmd_p, rv_p, kg_p = pad(cmd), pad(rv), np.full(size, float(payload_kg))
    with jax.enable_x64(True):
        robot, dev = physics.in_float64()
        nom = PlatformNominal.of(robot)
        parts = [
            _posed_pose(
                robot, nom, dev, *(jnp.asarray(v[i : i + BLOCK_ROWS]) for v in (cmd_p, kg_p, rv_p))
            )
            for i in range(0, size, BLOCK_ROWS)
        ]
    tool = np.concatenate([np.asarray(t, np.float64) for t, _ in parts])[:n]
    rot = np.concatenate([np.asarray(r, np.float64) for _, r in parts])[:n]
    return tool, rot


def orientation_commands(
    robot: Robot,
    command_m: np.ndarray,
    w_rad: np.ndarray,
    payload_kg: float,
    iterations: int = 3,
    physics: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The orientation correction to command, and the tool point's shift it causes.

    Args:
      robot: a platform robot that commands its orientation.
      command_m: (N, 3) the position commands (m).
      w_rad: (N, 3) the predicted orientation errors there (rad).
      payload_kg: the payload (kg).
      iterations: fixed-point steps (each one float64 solve of the N rows).
      physics: the identified physics to solve on (:func:`command_physics`), or None: the
        nominal robot (the float64 oracle).

    Returns:
      ``(c (N, 3) rad, dp (N, 3) m)``: command ``exp(-c) R_cmd`` and the position ``- dp``.
    """
    if physics is None:
        nom = nominal_robot(robot)

        def rest(cmd, rotvec=None):
            kw = {} if rotvec is None else {"rotvec_rad": rotvec}
            return platform_oracle_reach(nom, cmd, payload_kg, randomize_worlds=False, **kw)

    else:

        def rest(cmd, rotvec=None):
            return physics_posed_reach(physics, cmd, payload_kg, rotvec)

    cmd = np.asarray(command_m, np.float64).reshape(-1, 3)
    w = np.asarray(w_rad, np.float64).reshape(-1, 3)
    w_cmd = np.broadcast_to(np.asarray(robot.platform.command_rotvec_rad, np.float64), w.shape)
    tool0, rot0 = rest(cmd)
    wanted = compose_rotvecs(-w, rot0)  # exp(-w) R_rest
    c, tool = w.copy(), tool0
    for _ in range(iterations):
        tool, rot = rest(cmd, compose_rotvecs(-c, w_cmd))
        c = c + compose_rotvecs(rot, -wanted)
    return c, tool - tool0


def table_orientation(
    robot: Robot, command_m: np.ndarray, w_rad: np.ndarray, payload_kg: Any, physics: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """A table's orientation columns and position commands: ``(c, command - dp)`` of
    :func:`orientation_commands` per payload where the robot commands its orientation and the
    payload is known, else ``(w, command)`` (the predicted error as it is: an underactuated
    platform's orientation is an output, and its table only reports it).

    Args:
      robot, command_m, w_rad, physics: as :func:`orientation_commands`.
      payload_kg: one payload, (N,) per row, or None.
    """
    cmd = np.asarray(command_m, np.float64).reshape(-1, 3)
    w = np.asarray(w_rad, np.float64).reshape(-1, 3)
    if not commands_orientation(robot) or payload_kg is None:
        return w, cmd
    kg = np.broadcast_to(np.asarray(payload_kg, np.float64), (len(cmd),))
    c, moved = w.copy(), cmd.copy()
    for m in np.unique(kg):
        rows = kg == m
        c[rows], dp = orientation_commands(robot, cmd[rows], w[rows], float(m), physics=physics)
        moved[rows] = cmd[rows] - dp
    return c, moved


def posed_lengths(robot: Robot, command_m: np.ndarray, c_rad: np.ndarray | None) -> np.ndarray:
    """(N, n) the controller's cable lengths for the commands, at ``exp(-c) R_cmd`` where the
    robot commands its orientation and ``c`` is given, else :func:`command_lengths`'s."""
    if c_rad is None or not commands_orientation(robot):
        return np.asarray(command_lengths(robot, command_m), dtype=np.float64)
    w_cmd = np.asarray(robot.platform.command_rotvec_rad, np.float64)
    posed = compose_rotvecs(-np.asarray(c_rad, np.float64), w_cmd[None])
    return np.asarray(command_lengths(robot, command_m, rotvec_rad=posed), dtype=np.float64)


def table_rot_rad(model: Any, robot: Robot, orientation_mrad: Any) -> np.ndarray | None:
    """(3,) the commanded orientation (rad) a table of ``model`` is written at: for a model of
    the commanded orientation (``model.reads_orientation``), ``orientation_mrad`` (mrad) or the
    model's default (the platform's own); None for a model of positions only.

    Raises:
      InputError: ``orientation_mrad`` for a model of positions only, or not three finite
        numbers (``param="orientation_mrad"``); a model of the orientation and a robot config
        without a platform (``param="config"``).
    """
    if not getattr(model, "reads_orientation", False):
        if orientation_mrad is not None:
            raise InputError(
                "the model reads positions only (fitted on rows at one orientation): its table "
                "is at the platform's own orientation, and no other",
                param="orientation_mrad",
            )
        return None
    if robot.platform is None:
        raise InputError(
            "the model reads the commanded orientation, and the robot config has no [platform]",
            param="config",
        )
    if orientation_mrad is None:
        return np.asarray(model.default_rot_rad, np.float64)
    w = np.asarray(orientation_mrad, np.float64)
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise InputError(
            f"needs three numbers rx,ry,rz (mrad), got {list(np.ravel(w))}",
            param="orientation_mrad",
        )
    return w * 1e-3


def at_orientation(robot: Robot, rot_rad: Any) -> Robot:
    """``robot`` commanded at the orientation ``rot_rad`` (3,) (rad): its platform's
    ``command_rotvec_rad`` replaced, so its controller's IK, its rest and the orientation
    command of :func:`orientation_commands` all start from that orientation."""
    rot = np.asarray(rot_rad, np.float64).reshape(3)
    return robot.replace(platform=robot.platform.replace(command_rotvec_rad=rot))


def solves_on_model(comp: Any, robot: Robot) -> bool:
    """The orientation command is solved on the model itself: a model of the commanded
    orientation with orientation outputs (``comp``: a model at one payload and orientation),
    on a robot that commands its orientation."""
    return (
        bool(getattr(comp, "reads_orientation", False))
        and bool(getattr(comp, "has_orientation", False))
        and commands_orientation(robot)
    )


def model_pose_commands(
    comp: Any, target_m: np.ndarray, rot_rad: Any, *, linear: bool = False, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """``(c, command)`` of a model of the commanded orientation, solved on the model itself:
    it predicts the errors of rows commanded at any orientation of its training spread, so the
    orientation command ``exp(-c) R_cmd`` is the fixed point ``c = w(t, exp(-c) R_cmd)`` and
    the position command ``t + e(t, exp(-c) R_cmd)`` (no robot's statics needed).

    Args:
      comp: the model at one payload (:class:`cablecal.models.compensator.AtPayload`).
      target_m: (N, 3) targets (m).  rot_rad: (3,) the commanded orientation ``R_cmd`` (rad).
      linear: the linear baselines' commands instead of the model's.
      iterations: fixed-point steps.
    """
    model, kg = comp.comp, comp.payload_kg
    t = np.asarray(target_m, np.float64).reshape(-1, 3)
    w_cmd = np.broadcast_to(np.asarray(rot_rad, np.float64).reshape(1, 3), t.shape)
    rot = model.rotation
    err = (lambda r: model.linear_error_m(t, kg, rot_rad=r)) if linear else (
        lambda r: model.error_m(t, kg, rot_rad=r)
    )  # fmt: skip
    turn = (lambda r: rot.linear_error_m(t, kg, rot_rad=r)) if linear else (
        lambda r: rot.error_m(t, kg, rot_rad=r)
    )  # fmt: skip
    c = np.asarray(turn(w_cmd), np.float64)
    for _ in range(iterations):
        c = np.asarray(turn(compose_rotvecs(-c, w_cmd)), np.float64)
    return c, t + np.asarray(err(compose_rotvecs(-c, w_cmd)), np.float64)


def table_at_orientation(
    model: Any, comp: Any, robot: Robot, kg: Any, orientation_mrad: Any, command_robot: str
) -> tuple[Any, Robot, Any, dict[str, Any]]:
    """``(comp, robot, physics, meta)`` of ``export``: a model of the commanded orientation, the
    robot and the physics of ``command_robot`` (:func:`command_physics`) at the table's one
    commanded orientation (:func:`table_rot_rad`), and the table's metadata
    ``{"command_rotvec_rad": rad}``; for other models as given and ``{}``.

    Raises:
      InputError: a 4-D table of a model of the orientation, or :func:`table_rot_rad`'s and
        :func:`command_physics`'s refusals.
    """
    at_rad = table_rot_rad(model, robot, orientation_mrad)
    if at_rad is None:
        return comp, robot, command_physics(model, robot, command_robot), {}
    if kg is not None:
        raise InputError(
            "a 4-D table of a model of the commanded orientation is not written: give one "
            "payload (a 3-D table at one orientation)",
            param="payloads_kg",
        )
    comp = dataclasses.replace(comp, rot_rad=tuple(float(v) for v in at_rad))
    robot = at_orientation(robot, at_rad)
    physics = command_physics(model, robot, command_robot)
    if physics is not None:
        physics = dataclasses.replace(physics, robot=at_orientation(physics.robot, at_rad))
    return comp, robot, physics, {TABLE_ORIENTATION_KEY: [float(v) for v in at_rad]}


def table_commands(comp: Any, robot: Robot, targets: np.ndarray, kg=None, physics=None):
    """``(command (N, 3) m, orientation command (N, 3) rad or None)`` of a table at ``targets``
    (payloads ``kg`` (N,) of a 4-D table, or None): ``t + e(t)``, or with orientation outputs
    both solved together (:func:`table_orientation`, :func:`model_pose_commands`)."""
    if solves_on_model(comp, robot):  # a model of the commanded orientation: on itself
        rot, command = model_pose_commands(comp, targets, robot.platform.command_rotvec_rad)
        return command, rot
    at = () if kg is None else (kg,)
    command = np.asarray(comp.command_m(targets, *at), dtype=np.float64)
    if getattr(comp, "has_orientation", False):  # the orientation correction to command
        rot = np.asarray(comp.rotation_error_rad(targets, *at), dtype=np.float64)
        kg_at = kg if at else table_payload_kg(comp)
        rot, command = table_orientation(robot, command, rot, kg_at, physics=physics)
        return command, rot
    return command, None


def table_payload_kg(comp: Any) -> float | None:
    """The payload a 3-D table is built at: the given one, else the model's."""
    kg = getattr(comp, "payload_kg", None)
    return kg if kg is not None else comp.meta.get("payload_kg")
