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
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from cablecal.models.orientation import compose_rotvecs
from cablecal.sim.platform_reach import platform_oracle_reach
from cablecal.sim.robot import Randomization, Robot, command_lengths

__all__ = [
    "commands_orientation",
    "nominal_robot",
    "orientation_commands",
    "table_orientation",
    "posed_lengths",
]


def commands_orientation(robot: Robot) -> bool:
    """The robot commands its platform's orientation: 6 or more cables, the controller's IK
    on the attachment points (an underactuated platform's orientation follows the statics)."""
    plat = robot.platform
    return plat is not None and plat.controller_attachments and robot.n_cables >= 6


def nominal_robot(robot: Robot) -> Robot:
    """The robot as its controller knows it: no ``[errors]``, no per-world spreads."""
    zero = lambda tree: jax.tree.map(np.zeros_like, tree)  # noqa: E731
    plat = robot.platform.replace(errors=zero(robot.platform.errors))
    return robot.replace(errors=zero(robot.errors), platform=plat, randomization=Randomization())


def orientation_commands(
    robot: Robot, command_m: np.ndarray, w_rad: np.ndarray, payload_kg: float, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """The orientation correction to command, and the tool point's shift it causes.

    Args:
      robot: a platform robot that commands its orientation.
      command_m: (N, 3) the position commands (m).
      w_rad: (N, 3) the predicted orientation errors there (rad).
      payload_kg: the payload (kg).
      iterations: fixed-point steps (each one float64 oracle solve of the N rows).

    Returns:
      ``(c (N, 3) rad, dp (N, 3) m)``: command ``exp(-c) R_cmd`` and the position ``- dp``.
    """
    nom = nominal_robot(robot)
    cmd = np.asarray(command_m, np.float64).reshape(-1, 3)
    w = np.asarray(w_rad, np.float64).reshape(-1, 3)
    w_cmd = np.broadcast_to(np.asarray(robot.platform.command_rotvec_rad, np.float64), w.shape)
    kw = {"randomize_worlds": False}
    tool0, rot0 = platform_oracle_reach(nom, cmd, payload_kg, **kw)
    wanted = compose_rotvecs(-w, rot0)  # exp(-w) R_rest
    c, tool = w.copy(), tool0
    for _ in range(iterations):
        posed = compose_rotvecs(-c, w_cmd)
        tool, rot = platform_oracle_reach(nom, cmd, payload_kg, rotvec_rad=posed, **kw)
        c = c + compose_rotvecs(rot, -wanted)
    return c, tool - tool0


def table_orientation(
    robot: Robot, command_m: np.ndarray, w_rad: np.ndarray, payload_kg: Any
) -> tuple[np.ndarray, np.ndarray]:
    """A table's orientation columns and position commands: ``(c, command - dp)`` of
    :func:`orientation_commands` per payload where the robot commands its orientation and the
    payload is known, else ``(w, command)`` (the predicted error as it is: an underactuated
    platform's orientation is an output, and its table only reports it).

    Args:
      robot, command_m, w_rad: as :func:`orientation_commands`.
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
        c[rows], dp = orientation_commands(robot, cmd[rows], w[rows], float(m))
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
