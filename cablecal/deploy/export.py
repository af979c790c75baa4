"""``cablecal export``: build a correction table from a model and check its interpolation.

For each grid target t the command is ``t + e(t)`` (the model's inverse map) and the cable
lengths are the controller's IK of that command. Trilinear interpolation of the table is
compared with the model's own command at random off-grid points; without an explicit grid the
spacing is halved until the largest error is within ``tolerance_mm`` (or a row cap is hit).
A table that misses the tolerance is written with a loud warning and a suggested grid, or
refused with ``strict`` (the cable-robot error field has kinks where a cable goes slack near
the workspace edge, which no regular grid resolves cheaply). With ``interpolation="cubic"``
the table is read by the 4-point cubics of :mod:`cablecal.deploy.cubic` instead (recorded as
``"interpolation": "cubic"`` in its metadata): the check, the grid's growth and ``verify`` read
it so; the same grid's values, an error falling as the fourth power of the spacing.

On a platform that commands its orientation the table's ``correction_r*`` columns hold the
orientation command ``c`` solved on the nominal robot, or with ``command_robot="model"`` on the
model's identified physics (:mod:`cablecal.deploy.posecmd`; the table's metadata then says
``orientation_command_robot``).

A model of the commanded orientation (fitted on rows commanded at orientations of their own)
gives a table at one commanded orientation (``orientation_mrad``, by default the platform's
own): the robot's ``command_rotvec_rad`` is that orientation for the table's commands, IK and
orientation command, and the table's metadata records it (``command_rotvec_rad``), which
``verify`` reads.

A payload-aware model gives a 3-D table at one payload, or a 4-D table over increasing payloads
(the same grid per payload, :mod:`cablecal.deploy.table`); the 4-D check draws random payloads
between the grid payloads too, so it measures the payload interpolation as well.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from cablecal import __version__
from cablecal.atomic import sha256_file
from cablecal.data.dataset import created_at
from cablecal.deploy.cubic import INTERPOLATION_KEY, check_interpolation
from cablecal.deploy.gridcheck import (
    check_table_format,
    interpolation_error,
    refine,
    regions_of,
    rotation_check,
    suggest_grid,
)
from cablecal.deploy.payloadplan import payload_plan
from cablecal.deploy.posecmd import (
    check_command_robot,
    posed_lengths,
    table_at_orientation,
    table_commands,
)
from cablecal.deploy.table import TABLE_FORMATS, Table, grid_targets, write_table
from cablecal.errors import InputError
from cablecal.learn.payload import extrapolation_kg, trained_payloads
from cablecal.models.modeldir import load_compensator
from cablecal.models.regions import straddling_cells, straddling_points
from cablecal.progress import ProgressFn
from cablecal.sim.config import load_robot
from cablecal.sim.robot import Robot

__all__ = [
    "extrapolated",
    "build_table",
    "interpolation_error",
    "suggest_grid",
    "refine",
    "export_table",
    "model_hash",
]

DEFAULT_GRID = (13, 13, 7)
MAX_AUTO_ROWS = 100_000


def model_hash(model_dir: str | Path) -> str:
    """SHA-256 over the model directory's files (names and bytes), sorted."""
    import hashlib

    h = hashlib.sha256()
    for f in sorted(Path(model_dir).iterdir()):
        if f.is_file():
            h.update(f.name.encode())
            h.update(sha256_file(f).encode())
    return h.hexdigest()


EXTRAPOLATION_MARGIN = 0.05
"""Points further outside the training inputs' box than this fraction of its extent are flagged."""


def extrapolated(model_meta: dict[str, Any], points_m: np.ndarray) -> np.ndarray:
    """(N,) True where a point lies outside the model's training box (grown by 5 % per axis)."""
    lo, hi = model_meta.get("train_lo_m"), model_meta.get("train_hi_m")
    if lo is None or hi is None:
        return np.zeros(len(points_m), bool)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    margin = EXTRAPOLATION_MARGIN * (hi - lo)
    return np.any((points_m < lo - margin) | (points_m > hi + margin), axis=1)


def build_table(
    comp: Any, robot: Robot, lo_m, hi_m, shape, meta=None, payloads_kg=None, physics=None
) -> Table:
    """Evaluate the compensator on a grid.

    Args:
      comp: a loaded compensator (``command_m``, ``meta``; payload-aware with ``payloads_kg``).
      robot: robot config (for the cable lengths of each command).
      lo_m, hi_m: (3,) grid corners (m).
      shape: (nx, ny, nz).
      meta: grid metadata to store.
      payloads_kg: (P,) increasing payloads of a 4-D table (kg), or None (3-D).
      physics: the physics the orientation command is solved on
        (:func:`cablecal.deploy.posecmd.command_physics`), or None: the nominal robot.

    Returns:
      The table.
    """
    lo, hi = np.asarray(lo_m, float), np.asarray(hi_m, float)
    targets, kg = grid_targets(lo, hi, shape), None
    if payloads_kg is None:
        extra = extrapolated(comp.meta, targets)
    else:
        payloads_kg = np.asarray(payloads_kg, float)
        kg = np.repeat(payloads_kg, len(targets))
        targets = np.tile(targets, (len(payloads_kg), 1))
        far = [extrapolation_kg(trained_payloads(comp.meta) or [], v) > 0 for v in kg]
        extra = extrapolated(comp.meta, targets) | np.asarray(far)
    command, rot = table_commands(comp, robot, targets, kg, physics)
    cables = posed_lengths(robot, command, rot)
    regions, boundary = regions_of(comp), None
    meta = dict(meta or {})
    if regions is not None:
        boundary, _ = straddling_points(regions, lo, hi, shape)
        boundary = np.tile(boundary, 1 if payloads_kg is None else len(payloads_kg))
        meta["regions"] = regions.to_dict()
    shape = tuple(shape)
    return Table(lo, hi, shape, targets, command, cables, extra, meta, payloads_kg, boundary, rot)


def _check_args(fmt: str, tolerance_mm: float, grid, interpolation: str, command_robot: str):
    """Refuse a bad format, tolerance, grid, interpolation or command robot (one line each)."""
    if fmt not in TABLE_FORMATS:
        raise InputError(f"unknown table format {fmt!r} ({', '.join(TABLE_FORMATS)})", param="fmt")
    if tolerance_mm <= 0:
        raise InputError(f"must be > 0 mm, got {tolerance_mm}", param="tolerance_mm")
    if grid is not None and (len(grid) != 3 or any(int(n) < 2 for n in grid)):
        raise InputError(f"needs at least 2 points on every axis, got {list(grid)}", param="grid")
    check_interpolation(interpolation)
    check_command_robot(command_robot)


def _box(robot: Robot, lo_m: list[float] | None, hi_m: list[float] | None):
    """(3,) lo and hi corners of the table (m): the workspace unless overridden."""
    lo = np.asarray(robot.workspace_lo_m if lo_m is None else lo_m, float)
    hi = np.asarray(robot.workspace_hi_m if hi_m is None else hi_m, float)
    if lo.shape != (3,):
        raise InputError(f"needs three numbers x,y,z (m), got {lo.tolist()}", param="lo_m")
    if hi.shape != (3,):
        raise InputError(f"needs three numbers x,y,z (m), got {hi.tolist()}", param="hi_m")
    if np.any(lo >= hi):
        raise InputError(
            f"{lo.tolist()} must be below the upper corner {hi.tolist()} on every axis",
            param="lo_m",
        )
    return lo, hi


@dataclasses.dataclass(frozen=True)
class _Refinement:
    """How the table's grid is chosen: ``grid`` as given, or (None) refined from
    ``DEFAULT_GRID`` until the interpolation error at ``check_points`` random points (``seed``)
    is within ``tolerance_mm`` or the next grid would exceed ``max_rows`` rows."""

    grid: tuple[int, ...] | None
    tolerance_mm: float
    check_points: int
    seed: int
    max_rows: int


def _refine(comp, robot, box, meta, kg, how: _Refinement, progress, physics=None):
    """Build the table on ``how.grid``, or (None) halve the spacing from ``DEFAULT_GRID`` until
    the interpolation check passes or the next grid would exceed ``how.max_rows`` (all
    payloads' rows together for a 4-D table of payloads ``kg``); ``box``: (lo, hi) in m.

    Returns:
      (shape, table, check) of the last grid built.
    """
    lo, hi = box
    grid, tolerance_mm, max_rows = how.grid, how.tolerance_mm, how.max_rows
    shape = tuple(int(n) for n in (grid or DEFAULT_GRID))
    tries = 0
    while True:
        tries += 1
        if progress:
            progress(tries, tries, {"grid": "x".join(map(str, shape))})
        table = build_table(
            comp, robot, lo, hi, shape, {**meta, "shape": list(shape)}, kg, physics=physics
        )
        ref = None  # the model's command; with orientation columns the table's command solve
        if table.rotation_rad is not None:
            ref = lambda p, m: table_commands(comp, robot, p, m, physics)[0]  # noqa: E731
        check = interpolation_error(
            comp,
            table,
            points=how.check_points,
            seed=how.seed,
            tolerance_mm=tolerance_mm,
            command_fn=ref,
        )
        if check["max_mm"] <= tolerance_mm or grid is not None:
            return shape, table, check
        finer = refine(shape)
        if math.prod(finer) * (1 if kg is None else len(kg)) > max_rows:
            return shape, table, check
        shape = finer


def _tolerance_message(shape, check: dict[str, Any], tolerance_mm: float, order: int) -> str:
    better = suggest_grid(shape, check["max_mm"], tolerance_mm, order)
    where = f"{np.round(check['worst_m'], 2).tolist()} m"
    if "worst_payload_kg" in check:
        where += f" at {check['worst_payload_kg']:.1f} kg (closer payloads may help too)"
    return (
        f"interpolation error of grid {','.join(map(str, shape))}: max {check['max_mm']:.3f} "
        f"mm (mean {check['mean_mm']:.3f}, p99 {check['p99_mm']:.3f}; "
        f"{100 * check['above_tolerance']:.1f} % of check points) exceeds the tolerance of "
        f"{tolerance_mm} mm, worst near {where}; suggested grid {','.join(map(str, better))}"
    )


def export_table(
    model_dir: str | Path,
    *,
    out: str | Path,
    config: str | Path = "default",
    grid: tuple[int, int, int] | None = None,
    lo_m: list[float] | None = None,
    hi_m: list[float] | None = None,
    fmt: str = "csv",
    tolerance_mm: float = 0.1,
    check_points: int = 2000,
    seed: int = 0,
    strict: bool = False,
    max_rows: int = MAX_AUTO_ROWS,
    progress: ProgressFn | None = None,
    payload_kg: float | None = None,
    payloads_kg: list[float] | None = None,
    table_format: int | None = None,
    command_robot: str = "nominal",
    orientation_mrad: list[float] | None = None,
    interpolation: str = "linear",
) -> dict[str, Any]:
    """Write a correction table for a model directory.

    Args:
      model_dir: directory written by ``cablecal fit``.
      out: table file (written atomically; with ``strict``, only if the interpolation check
        passes).
      config: robot config (workspace box, controller IK for the cable lengths).
      grid: (nx, ny, nz) points per axis (>= 2 each); None = start at 13x13x7 and halve
        the spacing until the interpolation error is within tolerance or the next grid would
        have more than ``max_rows`` rows.
      lo_m, hi_m: override the config's workspace box (may reach beyond it).
      fmt: ``csv``, ``json`` or ``c``.
      tolerance_mm: largest accepted interpolation error (mm) at the check points.
      check_points: random off-grid points of the interpolation check.
      seed: seed of those points.
      strict: refuse (write nothing) when the tolerance is not met; otherwise warn loudly
        with a suggested grid.
      max_rows: row cap of the automatic refinement (all rows of a 4-D table).
      progress: ``progress(done, total, info)``.
      payload_kg: the payload of a 3-D table of a payload-aware model (kg).
      payloads_kg: the increasing payloads of a 4-D table (payload-aware model, kg).
      table_format: the table format version to write: 1 (positions only), 2 (with the
        orientation columns ``correction_rx,ry,rz``), None: what the model needs (2 for a
        model with orientation outputs). A mismatch with the model is refused.
      command_robot: the robot the orientation command is solved on: ``nominal`` or
        ``model`` (the model's identified physics: a ``fit --physics`` model, a robot that
        commands its orientation; :func:`cablecal.deploy.posecmd.command_physics`).
      orientation_mrad: the commanded orientation (rx, ry, rz rotation vector, mrad) a model of
        the commanded orientation's table is written at (None: the model's default, the
        platform's own); recorded as ``command_rotvec_rad`` (rad) in the table's metadata.
      interpolation: how the table is read between grid points: ``linear`` (trilinear /
        quadrilinear) or ``cubic`` (:mod:`cablecal.deploy.cubic`; recorded as
        ``"interpolation": "cubic"`` in the table's metadata, absent for linear).

    Returns:
      Summary dict (path, grid, lo/hi, interpolation mean/max mm, extrapolated count,
      payload_kg / payloads_kg, payload_extrapolation_kg, table_format_version, warnings;
      with orientation columns ``interp_rot_mean_mrad`` / ``interp_rot_max_mrad`` (the
      interpolated correction against the model's at the check points) and
      ``max_correction_mrad``).

    Raises:
      InputError: bad grid/box/payloads/interpolation, or (``strict``) a table that misses
        the tolerance (with a suggested grid); nothing is written then.
    """
    _check_args(fmt, tolerance_mm, grid, interpolation, command_robot)
    model = load_compensator(model_dir)
    check_table_format(model, table_format, model_dir)
    comp, kg, preport, warnings = payload_plan(model, payload_kg, payloads_kg)
    at = table_at_orientation(model, comp, load_robot(config), kg, orientation_mrad, command_robot)
    comp, robot, physics, at_meta = at
    lo, hi = _box(robot, lo_m, hi_m)
    rhash = model.meta.get("robot_config_hash")
    if rhash and rhash != robot.config_hash:
        warnings.append(f"{config}: differs from the robot config the model was trained on")
    meta = {
        "cablecal_version": __version__,
        "units": "m",
        "frame": "robot",
        "model_dir": str(model_dir),
        "model_hash": model_hash(model_dir),
        "robot_config_hash": robot.config_hash,
        "created_at": created_at(),
        **at_meta,
    }
    if model.payload_aware:
        key = "payload_kg" if kg is None else "payloads_kg"
        meta[key] = preport[key]
    if physics is not None:
        meta["orientation_command_robot"] = command_robot
    if interpolation != "linear":  # a linear table's metadata as before
        meta[INTERPOLATION_KEY] = interpolation
    how = _Refinement(grid, tolerance_mm, check_points, seed, max_rows)
    shape, table, check = _refine(comp, robot, (lo, hi), meta, kg, how, progress, physics)
    within = check["max_mm"] <= tolerance_mm
    if not within:
        msg = _tolerance_message(shape, check, tolerance_mm, 4 if interpolation == "cubic" else 2)
        if strict:
            raise InputError(f"{model_dir}: {msg}")
        warnings.append("TOLERANCE NOT MET: " + msg)
    check_meta = {"interp_mean_mm": check["mean_mm"], "interp_max_mm": check["max_mm"]}
    table.meta.update(check_meta, tolerance_mm=tolerance_mm)
    n_extra = int(table.extrapolated.sum())
    if n_extra:
        warnings.append(
            f"{n_extra} of {len(table.target_m)} grid points lie outside the model's "
            f"training box{'' if kg is None else ' or payloads'} (extrapolated)"
        )
    n_cells = 0
    if table.region_boundary is not None:
        regions = regions_of(comp)
        n_cells = int(straddling_cells(regions, table.lo_m, table.hi_m, shape).sum())
        if n_cells:
            warnings.append(
                f"{n_cells} grid cells straddle a region boundary of the physics "
                f"({regions.equation()}): interpolation there blends two regions' corrections "
                "(their corners are flagged in the JSON table's region_boundary)"
            )
    rot = rotation_check(comp, table, how, kg, robot, physics=physics)
    table.meta.update(rot)  # empty without orientation columns
    path = write_table(table, out, fmt)
    return {
        **preport,
        **rot,
        **at_meta,
        "table_format_version": table.format_version,
        "path": str(path),
        "format": fmt,
        "grid": list(shape),
        "rows": len(table.target_m),
        "lo_m": lo.tolist(),
        "hi_m": hi.tolist(),
        "interp_mean_mm": check["mean_mm"],
        "interp_p99_mm": check["p99_mm"],
        "interp_max_mm": check["max_mm"],
        "tolerance_mm": tolerance_mm,
        "interpolation": interpolation,
        "within_tolerance": within,
        "extrapolated": n_extra,
        "region_boundary_cells": n_cells,
        "max_correction_mm": float(
            np.linalg.norm(table.command_m - table.target_m, axis=1).max() * 1e3
        ),
        "warnings": warnings,
    }
