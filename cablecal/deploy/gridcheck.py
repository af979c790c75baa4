"""The checks of an exported grid: its interpolation error against the model, the grid that
should meet a tolerance, the cells a region boundary of the model's physics crosses, and (a
model with orientation outputs) the table format it needs and its orientation columns'
interpolation error."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cablecal.deploy.posecmd import table_commands
from cablecal.deploy.table import Table, interpolate, interpolate_rotation
from cablecal.errors import InputError
from cablecal.models.orientation import CORRECTION_COLUMNS
from cablecal.models.regions import Regions, in_straddling_cell

__all__ = [
    "interpolation_error",
    "suggest_grid",
    "refine",
    "regions_of",
    "check_table_format",
    "rotation_check",
]


def regions_of(comp: Any) -> Regions | None:
    """The regions of a compensator's physics prior (None: no prior, no regions, or a prior
    whose frames the model's data did not use)."""
    prior = getattr(getattr(comp, "comp", comp), "prior", None)
    if prior is None or not prior.use_frame:
        return None
    return prior.physics.regions


def interpolation_error(
    comp: Any,
    table: Table,
    *,
    points: int = 2000,
    seed: int = 0,
    tolerance_mm: float = 0.1,
    command_fn: Any = None,
) -> dict[str, Any]:
    """|interpolated table - model command| at random off-grid points of the table's box
    (and, 4-D, at random payloads between the first and last grid payloads); points inside a
    cell that straddles a region boundary of the model's physics are left out (counted in
    ``region_boundary_points``).

    Args:
      comp: the compensator.
      table: the table.
      points: number of random check points.
      seed: their seed.
      tolerance_mm: for the fraction of points above it.
      command_fn: ``command_fn(points_m, payloads_kg or None)``, the command the table holds
        at points (a platform's, its orientation command solved with it), or None: the
        model's ``command_m``.

    Returns:
      ``mean_mm``, ``p99_mm``, ``max_mm``, ``above_tolerance`` (fraction) and ``worst_m``
      (the check point with the largest error; ``worst_payload_kg`` for a 4-D table).
    """
    rng = np.random.default_rng(seed)
    p = rng.uniform(table.lo_m, table.hi_m, size=(points, 3))
    regions = regions_of(comp)
    skip = np.zeros(points, bool)
    if regions is not None:  # the table cannot follow a region boundary inside a cell
        skip = in_straddling_cell(regions, table.lo_m, table.hi_m, table.shape, p)
        if skip.all():
            skip[:] = False
    kg = None
    if table.payloads_kg is not None:
        kg = rng.uniform(table.payloads_kg[0], table.payloads_kg[-1], size=points)
    interp = interpolate(table, p, kg)
    if command_fn is not None:
        model = command_fn(p, kg)
    else:
        model = comp.command_m(p) if kg is None else comp.command_m(p, kg)
    err = np.linalg.norm(interp - np.asarray(model), axis=1) * 1e3
    keep = np.flatnonzero(~skip)
    worst = keep[int(np.argmax(err[keep]))]
    out = {
        "mean_mm": float(err[keep].mean()),
        "p99_mm": float(np.percentile(err[keep], 99)),
        "max_mm": float(err[worst]),
        "above_tolerance": float(np.mean(err[keep] > tolerance_mm)),
        "worst_m": p[worst].tolist(),
        "region_boundary_points": int(skip.sum()),
    }
    if table.payloads_kg is not None:
        out["worst_payload_kg"] = float(kg[worst])
    return out


def suggest_grid(shape, max_mm: float, tolerance_mm: float, order: int = 2) -> tuple[int, int, int]:
    """Grid that should meet the tolerance: the interpolation error falls as the spacing to
    the power ``order`` (2: trilinear; 4: cubic, :mod:`cablecal.deploy.cubic`)."""
    factor = (max(max_mm, 1e-12) / tolerance_mm) ** (1.0 / order) * 1.15
    return tuple(max(n, int(math.ceil((n - 1) * factor)) + 1) for n in shape)


def refine(shape) -> tuple[int, int, int]:
    """Halve the grid spacing: n -> 2n - 1 points per axis (old points stay grid points)."""
    return tuple(2 * n - 1 for n in shape)


def check_table_format(model: Any, version: int | None, model_dir: Any) -> None:
    """Refuse a table format the model does not fit: format 1 (positions only) for a model
    with orientation outputs, format 2 for a position-only model, any other number."""
    if version is None:
        return
    if version not in (1, 2):
        raise InputError(f"must be 1 or 2, got {version}", param="table_format")
    cols = ",".join(CORRECTION_COLUMNS)
    if version == 1 and model.has_orientation:
        raise InputError(
            f"{model_dir} has orientation outputs (columns {cols}); table format 1 holds "
            "positions only: write format 2, or fit on positions only",
            param="table_format",
        )
    if version == 2 and not model.has_orientation:
        raise InputError(
            f"{model_dir} has no orientation outputs for the columns {cols} of table format 2 "
            "(fit on a dataset with measured_rx,measured_ry,measured_rz)",
            param="table_format",
        )


def rotation_check(
    comp: Any, table: Table, how: Any, kg: Any, robot: Any, physics: Any = None
) -> dict[str, float]:
    """The orientation columns' interpolation against the model's correction (solved as the
    table's, :func:`cablecal.deploy.posecmd.table_commands`) at ``how.check_points`` random
    points of the box (mrad), and the largest correction; {} without them. ``physics``: the
    robot the table's command was solved on (None: the nominal)."""
    if table.rotation_rad is None:
        return {}
    rng = np.random.default_rng([how.seed, 5])
    pts = rng.uniform(table.lo_m, table.hi_m, size=(how.check_points, 3))
    at = () if kg is None else (rng.uniform(kg[0], kg[-1], how.check_points),)
    _, want = table_commands(comp, robot, pts, at[0] if at else None, physics)
    err = interpolate_rotation(table, pts, *at) - want
    angle = np.linalg.norm(err, axis=1) * 1e3
    return {
        "interp_rot_mean_mrad": float(angle.mean()),
        "interp_rot_max_mrad": float(angle.max()),
        "max_correction_mrad": float(np.linalg.norm(table.rotation_rad, axis=1).max() * 1e3),
    }
