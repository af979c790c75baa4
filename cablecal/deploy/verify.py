"""``cablecal verify``: closed-loop check of an exported table in simulation.

Targets inside the table's box (and the workspace) are turned into commands by trilinear
interpolation of the table (by cubics where the table says ``"interpolation": "cubic"``), the
simulated robot (the same MJX simulator as ``simulate``, same config and payload) is driven
with them, and the *reached* error ``target - reached`` is reported
beside the uncompensated reach (command = target) and, with a model directory, the linear
baseline's and the model's own (non-interpolated) commands. Reached positions are the true
settled positions (no tracker noise): this is the accuracy the shop floor sees. A 4-D table
(payload axis) is interpolated at the simulated payload, which need not be a grid payload.

Targets (``targets``): ``box`` draws them uniformly in the box; ``reached`` draws commands
uniformly in the box and takes the points where the simulated robot came to rest for them (those
inside the box), the distribution of a simulated dataset's measured points, where ``evaluate``
scores a model (the model learned ``e(p)`` at such points: targets near the box's faces that the
robot never reached from a command inside the box are an extrapolation, on a platform that
lands up to 0.2 m from its command a large part of the box).

On a platform robot every method also reports the reached orientation's error
(:func:`cablecal.metrics.rotation_metrics`, mrad). Where the robot commands its orientation (a
platform of 6 or more cables whose IK uses the attachment points) and the table (the model)
has orientation corrections ``c``, each row is commanded at ``exp(-c) R_cmd``
(:func:`cablecal.sim.platform_reach.posed_reach`; the model's and the linear baseline's own
``c`` and position commands solved as the table's, :mod:`cablecal.deploy.posecmd`) and the
error is ``log(R_reached R_cmd^T)``; ``command_robot="model"`` solves the model's and the
linear baseline's ``c`` on the model's identified physics instead of the nominal robot
(:func:`cablecal.deploy.posecmd.command_physics`; the table's were solved by ``export``);
where it does not (an underactuated platform: the statics decide), the corrections are
predictions, and the error is the reached orientation against the predicted one,
``log(R_reached (exp(w) R_cmd)^T)`` (``orientation_reference``: ``commanded`` / ``predicted``).
A table written at one commanded orientation (a model of the commanded orientation, its
metadata's ``command_rotvec_rad``) is verified with the robot commanded at it (``R_cmd``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.deploy.posecmd import (
    TABLE_ORIENTATION_KEY,
    at_orientation,
    check_command_robot,
    command_physics,
    commands_orientation,
    model_pose_commands,
    solves_on_model,
    table_orientation,
)
from cablecal.deploy.table import interpolate, interpolate_rotation, read_table
from cablecal.errors import InputError, NumericalError
from cablecal.metrics import error_metrics, rotation_metrics
from cablecal.models.modeldir import load_compensator
from cablecal.models.orientation import CORRECTION_COLUMNS, compose_rotvecs, residual_rad
from cablecal.progress import ProgressFn
from cablecal.sim.config import load_robot
from cablecal.sim.platform_reach import posed_reach
from cablecal.sim.robot import Robot
from cablecal.sim.settle import reach

__all__ = ["TARGET_MODES", "closed_loop", "reached_targets", "verify_table"]

TARGET_MODES = ("box", "reached")
"""How ``verify`` draws its targets: uniform in the box, or where uniform commands came to rest."""

REACHED_DRAW = 1.25
"""Commands drawn per wanted target in ``reached`` mode (those resting outside the box drop)."""


def verify_table(
    table_path: str | Path,
    *,
    config: str | Path,
    payload_kg: float,
    model_dir: str | Path | None = None,
    samples: int = 500,
    seed: int = 0,
    progress: ProgressFn | None = None,
    targets: str = "box",
    command_robot: str = "nominal",
) -> dict[str, Any]:
    """Drive the simulated robot with a table's commands and measure where it lands.

    Args:
      table_path: CSV or JSON table from ``cablecal export``.
      config: robot config to simulate.
      payload_kg: payload of the simulated robot (kg).
      model_dir: optional model directory, to add its linear baseline and direct model rows.
      samples: random targets (>= 1).
      seed: seed of the targets and of the simulation.
      progress: ``progress(done, total, info)``.
      targets: ``box`` (uniform in the table's box and the workspace) or ``reached`` (where
        the robot rests for uniform commands there, :func:`reached_targets`).
      command_robot: the robot the model's orientation commands are solved on: ``nominal``
        or ``model`` (the model's identified physics; needs ``model_dir`` of a ``fit
        --physics`` model and a robot that commands its orientation).

    Returns:
      ``{"n", "payload_kg", "table_path", "uncompensated", "table", ["linear", "model"],
      "unsettled", "table_vs_uncompensated", "table_payloads_kg", "warnings"}``; each method
      (``uncompensated``, ``table``, ``linear``, ``model``) holds
      :func:`cablecal.metrics.error_metrics`; on a platform robot also
      :func:`cablecal.metrics.rotation_metrics`'s keys (mrad), with ``orientation_commanded``
      and ``orientation_reference`` (``commanded`` or ``predicted``). ``reached`` targets add
      ``targets`` and ``commands_drawn`` (the uniform commands whose rests gave the targets);
      ``command_robot="model"`` adds ``orientation_command_robot``, a cubic table
      ``table_interpolation``.
    """
    if samples < 1:
        raise InputError(f"must be >= 1, got {samples}", param="samples")
    if payload_kg <= 0:
        raise InputError(f"must be > 0 kg, got {payload_kg}", param="payload_kg")
    if targets not in TARGET_MODES:
        raise InputError(f"unknown {targets!r}; use one of {TARGET_MODES}", param="targets")
    check_command_robot(command_robot)
    table = read_table(table_path)
    robot = load_robot(config)
    at_rad = table.meta.get(TABLE_ORIENTATION_KEY)  # a table at one commanded orientation
    if at_rad is not None and robot.platform is not None:
        robot = at_orientation(robot, at_rad)
    comp = None
    if model_dir is not None:
        comp = load_compensator(model_dir).at_payload(payload_kg, at_rad)
    physics = command_physics(comp, robot, command_robot)
    if at_rad is not None and physics is not None:
        physics = dataclasses.replace(physics, robot=at_orientation(physics.robot, at_rad))
    lo = np.maximum(table.lo_m, np.asarray(robot.workspace_lo_m))
    hi = np.minimum(table.hi_m, np.asarray(robot.workspace_hi_m))
    if np.any(lo >= hi):
        raise InputError(f"{table_path}: the table's box does not overlap {config}'s workspace")
    rng = np.random.default_rng(seed)
    extra: dict[str, Any] = {}
    if targets == "box":
        points = rng.uniform(lo, hi, size=(samples, 3))
    else:
        points, drawn = reached_targets(robot, lo, hi, samples, payload_kg, rng=rng, seed=seed)
        extra = {"targets": targets, "commands_drawn": drawn}
    out = closed_loop(
        robot, table, comp, points, payload_kg, seed=seed, progress=progress, physics=physics
    )
    if physics is not None:
        extra["orientation_command_robot"] = command_robot
    if table.interpolation != "linear":
        extra["table_interpolation"] = table.interpolation
    out = {**out, "table_path": str(table_path), **extra}
    return {k: out[k] for k in _order(out)}


def _order(out: dict[str, Any]) -> list[str]:
    """The result's keys in the order of before (``targets`` keys last)."""
    head = ["n", "payload_kg", "table_path", "unsettled", "table_payloads_kg", "warnings"]
    return head + [k for k in out if k not in head]


def reached_targets(
    robot: Robot,
    lo_m: np.ndarray,
    hi_m: np.ndarray,
    samples: int,
    payload_kg: float,
    *,
    rng: np.random.Generator,
    seed: int,
) -> tuple[np.ndarray, int]:
    """Targets distributed as a simulated dataset's measured points: ``REACHED_DRAW * samples``
    commands uniform in the box, the noise-free rests of the settled ones, the first
    ``samples`` of those inside the box.

    Returns:
      ``(targets (M, 3) m with M <= samples, commands drawn)``.
    """
    drawn = int(np.ceil(REACHED_DRAW * samples))
    commands = rng.uniform(lo_m, hi_m, size=(drawn, 3))
    res = reach(robot, commands, float(payload_kg), seed=seed, noise=False, randomize_worlds=False)
    rest = np.asarray(res.measured_m, np.float64)
    inside = np.asarray(res.settled, bool) & np.all((rest >= lo_m) & (rest <= hi_m), axis=1)
    points = rest[inside][:samples]
    if not len(points):
        raise NumericalError("no command came to rest inside the table's box")
    return points, drawn


def closed_loop(
    robot: Robot,
    table: Any,
    comp: Any,
    targets: np.ndarray,
    payload_kg: float,
    *,
    seed: int = 0,
    progress: ProgressFn | None = None,
    physics: Any = None,
) -> dict[str, Any]:
    """Every method's commands for ``targets`` (M, 3) sent to the simulated robot (noise
    free, the config's true robot), and the reached errors: :func:`verify_table`'s result
    without ``table_path``. ``comp``: a loaded compensator at ``payload_kg`` or None;
    ``physics``: the physics the model's orientation commands are solved on (None: the nominal
    robot, :func:`cablecal.deploy.posecmd.orientation_commands`)."""
    samples = len(targets)
    four = table.payloads_kg is not None
    commands = {
        "uncompensated": targets,
        "table": interpolate(table, targets, payload_kg if four else None),
    }
    warnings = []
    if four and not table.payloads_kg[0] <= payload_kg <= table.payloads_kg[-1]:
        warnings.append(
            f"payload {payload_kg:g} kg lies outside the table's payloads "
            f"{table.payloads_kg[0]:g}-{table.payloads_kg[-1]:g} kg (clamped)"
        )
    if comp is not None:
        commands["linear"] = np.asarray(comp.linear_command_m(targets))
        commands["model"] = np.asarray(comp.command_m(targets))
    names = list(commands)
    corr = _corrections(robot, table, comp, targets, payload_kg if four else None, names)
    posed = corr is not None and commands_orientation(robot)
    on_model = solves_on_model(comp, robot)  # a model of the commanded orientation
    for k in ("linear", "model") if posed and comp is not None else ():  # as the table's
        if on_model:
            w_cmd = robot.platform.command_rotvec_rad
            corr[k], commands[k] = model_pose_commands(comp, targets, w_cmd, linear=k == "linear")
            continue
        corr[k], commands[k] = table_orientation(
            robot, commands[k], corr[k], payload_kg, physics=physics
        )
    stacked = np.concatenate([commands[k] for k in names], axis=0)
    if posed:  # each row commanded at exp(-w) R_cmd
        w_cmd = np.asarray(robot.platform.command_rotvec_rad, np.float64)
        rotvec = np.concatenate([compose_rotvecs(-corr[k], w_cmd[None]) for k in names])
        tool, w_reached, ok_rows = posed_reach(
            robot,
            stacked,
            rotvec,
            float(payload_kg),
            seed=seed,
            noise=False,
            randomize_worlds=False,
        )
    else:
        result = reach(
            robot,
            stacked,
            float(payload_kg),
            seed=seed,
            noise=False,
            progress=progress,
            randomize_worlds=False,
        )
        tool, w_reached, ok_rows = result.measured_m, result.rotation_rad, result.settled
    reached = np.asarray(tool).reshape(len(names), samples, 3)
    settled = np.asarray(ok_rows).reshape(len(names), samples)
    ok = settled.all(axis=0)
    if not ok.any():
        raise NumericalError("no simulated world settled; check the config's [sim] settings")
    out: dict[str, Any] = {
        "n": int(ok.sum()),
        "payload_kg": float(payload_kg),
        "unsettled": int((~ok).sum()),
        "table_payloads_kg": None if not four else [float(v) for v in table.payloads_kg],
        "warnings": warnings,
    }
    for i, name in enumerate(names):
        out[name] = error_metrics((targets - reached[i])[ok])
    out["table_vs_uncompensated"] = out["table"]["mae_mm"] / out["uncompensated"]["mae_mm"]
    if robot.platform is not None and w_reached is not None:
        w_all = np.asarray(w_reached, np.float64).reshape(len(names), samples, 3)
        _orientation_figures(out, robot, names, w_all, corr, posed, ok)
    return out


def _corrections(robot, table, comp, targets, kg, names) -> dict[str, np.ndarray] | None:
    """(N, 3) orientation correction (rad) of every method at the targets, or None where the
    table has no orientation columns (or the robot is a point mass)."""
    if robot.platform is None or table.rotation_rad is None:
        return None
    out = {
        "uncompensated": np.zeros_like(targets),
        "table": interpolate_rotation(table, targets, kg),
    }
    if "model" in names:
        if not comp.has_orientation:
            raise InputError(
                f"the table has orientation columns ({','.join(CORRECTION_COLUMNS)}), the model "
                "none: give the model the table was exported from"
            )
        out["linear"] = np.asarray(comp.comp.rotation.linear_error_m(targets, comp.payload_kg))
        out["model"] = np.asarray(comp.rotation_error_rad(targets))
    return out


def _orientation_figures(out, robot, names, w_reached, corr, posed, ok) -> None:
    """Each method's reached orientation error (mrad) beside its position figures."""
    w_cmd = np.broadcast_to(np.asarray(robot.platform.command_rotvec_rad, np.float64), (1, 3))
    out["orientation_commanded"] = bool(posed)
    out["orientation_reference"] = "commanded" if posed or corr is None else "predicted"
    for i, name in enumerate(names):
        err = compose_rotvecs(w_reached[i][ok], -w_cmd)  # log(R_reached R_cmd^T)
        if corr is not None and not posed:  # against the predicted orientation
            err = residual_rad(err, corr[name][ok])
        out[name].update({k: v for k, v in rotation_metrics(err).items() if k != "n"})
