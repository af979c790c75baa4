"""Correction tables: a regular grid of targets with the command to send and its cable lengths.

Row order is x fastest, then y, then z: row ``i = ix + nx * (iy + ny * iz)``. Columns:
``target_x,target_y,target_z,command_x,command_y,command_z,cable_1..cable_n`` (m). A model
with orientation outputs adds ``correction_rx,correction_ry,correction_rz`` after the cables:
the predicted orientation error ``w`` at the target (rotation vector, rad, world frame); the
controller commands ``exp(-w) R_cmd`` (:mod:`cablecal.models.orientation`). Such a table is
table format 2; a position-only one stays format 1, byte for byte.
Between grid points the controller interpolates trilinearly (:func:`trilinear`; the C version
is in the README and in every exported C header), or, in a table whose metadata says
``"interpolation": "cubic"`` (``export --interpolation cubic``; absent: linear), by the
4-point cubics of :mod:`cablecal.deploy.cubic`; :func:`interpolate` and
:func:`interpolate_rotation` read it as the table says.

A 4-D table (payload-aware model) repeats that grid for each of its increasing payloads: rows
x fastest, then y, z, payload (row ``i + nx * ny * nz * ip``), columns
``target_x,target_y,target_z,payload_kg,command_x,...``; between grid payloads the command is
interpolated linearly (:func:`quadrilinear`, ``cablecal_command4`` in C).

Versions (:mod:`cablecal.formats`): the JSON table holds ``cablecal_version`` and
``format_version``, the C header ``CABLECAL_VERSION`` and ``CABLECAL_FORMAT_VERSION``; a CSV
table keeps its bare columns for the controller and gets them (with the grid, the CSV's
``sha256`` and the export's provenance) in the sidecar ``<table>.json`` (:func:`table_sidecar`:
``table.csv.json``). A newer format is refused on reading; a table without them is format 1.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_json, atomic_write_text, read_json, sha256_bytes
from cablecal.deploy.cheader import C_INTERP, C_INTERP4, c_header
from cablecal.deploy.cubic import INTERPOLATION_KEY, check_interpolation, quadricubic, tricubic
from cablecal.errors import InputError
from cablecal.formats import check_format_version, stamp
from cablecal.models.orientation import CORRECTION_COLUMNS

__all__ = [
    "POSITION_COLUMNS",
    "TABLE_FORMATS",
    "Table",
    "grid_targets",
    "trilinear",
    "quadrilinear",
    "interpolate",
    "interpolate_rotation",
    "table_to_text",
    "write_table",
    "table_sidecar",
    "read_table",
    "C_INTERP",
    "C_INTERP4",
]

TABLE_FORMATS = ("csv", "json", "c")
"""Correction-table file formats."""


POSITION_COLUMNS = ("target_x", "target_y", "target_z", "command_x", "command_y", "command_z")
"""The first six columns of every table (m); the cable lengths follow. A 4-D table has
``payload_kg`` after ``target_z``."""


@dataclasses.dataclass(frozen=True)
class Table:
    """A correction table on a regular grid.

    Attributes:
      lo_m: (3,) first grid point (m).
      hi_m: (3,) last grid point (m).
      shape: (nx, ny, nz) points per axis, each >= 2.
      target_m: (N, 3) grid targets, x fastest (m).
      command_m: (N, 3) command position to send for each target (m).
      cables_m: (N, n) cable lengths of each command (m).
      extrapolated: (N,) True where the model extrapolates beyond its training box (or,
        4-D, beyond its trained payloads).
      meta: grid metadata (units, model hash, created_at, ...).
      payloads_kg: (P,) increasing payloads of a 4-D table (kg), or None (3-D).
      region_boundary: (N,) True at the corners of cells that straddle a region boundary of
        the model's physics (:mod:`cablecal.models.regions`; interpolation there blends two
        regions' frames), or None (no regions).
      rotation_rad: (N, 3) the predicted orientation error at each target (rad; the
        ``correction_r*`` columns), or None (a position-only table).
    """

    lo_m: np.ndarray
    hi_m: np.ndarray
    shape: tuple[int, int, int]
    target_m: np.ndarray
    command_m: np.ndarray
    cables_m: np.ndarray
    extrapolated: np.ndarray
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    payloads_kg: np.ndarray | None = None
    region_boundary: np.ndarray | None = None
    rotation_rad: np.ndarray | None = None

    @property
    def columns(self) -> list[str]:
        n = self.cables_m.shape[1]
        pos = list(POSITION_COLUMNS)
        if self.payloads_kg is not None:
            pos.insert(3, "payload_kg")
        rot = [] if self.rotation_rad is None else list(CORRECTION_COLUMNS)
        return [*pos, *[f"cable_{i + 1}" for i in range(n)], *rot]

    @property
    def format_version(self) -> int:
        """2 with orientation columns, else 1 (what 0.2.0 wrote)."""
        return 1 if self.rotation_rad is None else 2

    @property
    def interpolation(self) -> str:
        """``linear`` or ``cubic``: how the table is read between grid points."""
        return str(self.meta.get(INTERPOLATION_KEY, "linear"))

    @property
    def payload_column(self) -> np.ndarray | None:
        """(N,) payload of every row of a 4-D table (kg), or None."""
        if self.payloads_kg is None:
            return None
        return np.repeat(np.asarray(self.payloads_kg, np.float64), math.prod(self.shape))

    @property
    def values(self) -> np.ndarray:
        """(N, 6 + n) the table's columns (7 + n with a payload axis; 3 more with the
        orientation)."""
        kg = self.payload_column
        parts = [self.target_m] + ([] if kg is None else [kg[:, None]])
        rot = [] if self.rotation_rad is None else [self.rotation_rad]
        return np.concatenate([*parts, self.command_m, self.cables_m, *rot], axis=1)


def grid_targets(lo_m: np.ndarray, hi_m: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """(nx*ny*nz, 3) grid points from ``lo_m`` to ``hi_m`` inclusive, x fastest."""
    axes = [np.linspace(lo_m[i], hi_m[i], shape[i]) for i in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def trilinear(
    lo_m: np.ndarray,
    hi_m: np.ndarray,
    shape: tuple[int, int, int],
    values: np.ndarray,
    points_m: np.ndarray,
) -> np.ndarray:
    """Trilinear interpolation of a table column block at points (clamped to the grid box).

    Args:
      lo_m, hi_m: (3,) grid corners (m).
      shape: (nx, ny, nz).
      values: (nx*ny*nz, C) table values, x fastest.
      points_m: (M, 3) query points (m).

    Returns:
      (M, C) interpolated values.
    """
    nx, ny, nz = shape
    v = np.asarray(values).reshape(nz, ny, nx, -1)
    p = np.asarray(points_m, dtype=np.float64)
    lo, hi = np.asarray(lo_m, dtype=np.float64), np.asarray(hi_m, dtype=np.float64)
    n = np.array([nx, ny, nz])
    u = np.clip((p - lo) / (hi - lo) * (n - 1), 0.0, n - 1)
    i0 = np.minimum(np.floor(u).astype(int), n - 2)
    f = u - i0
    out = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = (
                    (f[:, 0] if dx else 1 - f[:, 0])
                    * (f[:, 1] if dy else 1 - f[:, 1])
                    * (f[:, 2] if dz else 1 - f[:, 2])
                )
                out = out + w[:, None] * v[i0[:, 2] + dz, i0[:, 1] + dy, i0[:, 0] + dx]
    return out


def quadrilinear(
    lo_m: np.ndarray,
    hi_m: np.ndarray,
    shape: tuple[int, int, int],
    payloads_kg: np.ndarray,
    values: np.ndarray,
    points_m: np.ndarray,
    payload_kg: Any,
) -> np.ndarray:
    """Interpolation of a 4-D table: trilinear in x, y, z, linear in the payload (clamped).

    Args:
      lo_m, hi_m: (3,) grid corners (m).  shape: (nx, ny, nz).
      payloads_kg: (P,) increasing grid payloads (kg), P >= 2.
      values: (P*nx*ny*nz, C) table values, x fastest, payload slowest.
      points_m: (M, 3) query points (m).  payload_kg: one payload or (M,) (kg).

    Returns:
      (M, C) interpolated values. Example: at a grid payload it equals :func:`trilinear` of
      that payload's slice.
    """
    pk = np.asarray(payloads_kg, dtype=np.float64)
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(values).reshape(len(pk), math.prod(shape), -1)
    q = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (len(p),))
    j = np.clip(np.searchsorted(pk, q, side="right") - 1, 0, len(pk) - 2)
    t = np.clip((q - pk[j]) / (pk[j + 1] - pk[j]), 0.0, 1.0)[:, None]
    slices = np.stack([trilinear(lo_m, hi_m, shape, v[k], p) for k in range(len(pk))])
    m = np.arange(len(p))
    return (1.0 - t) * slices[j, m] + t * slices[j + 1, m]


def _read_at(t: Table, values: np.ndarray, points_m: np.ndarray, payload_kg: Any) -> np.ndarray:
    """Column block ``values`` of table ``t`` at points, read as the table says (linear or
    cubic; a 4-D table at payload(s) ``payload_kg``)."""
    cubic = t.interpolation == "cubic"
    if t.payloads_kg is None:
        return (tricubic if cubic else trilinear)(t.lo_m, t.hi_m, t.shape, values, points_m)
    if payload_kg is None:
        raise InputError("the table has a payload axis: give the payload (kg)", param="payload_kg")
    read4 = quadricubic if cubic else quadrilinear
    return read4(t.lo_m, t.hi_m, t.shape, t.payloads_kg, values, points_m, payload_kg)


def interpolate(t: Table, points_m: np.ndarray, payload_kg: Any = None) -> np.ndarray:
    """(M, 3) commands of table ``t`` at points (m) [and payload(s) kg for a 4-D table],
    trilinear (quadrilinear) or, where the table's ``interpolation`` is ``cubic``, by cubics
    (:mod:`cablecal.deploy.cubic`).

    Raises:
      InputError: a 4-D table without a payload (``param="payload_kg"``).
    """
    return _read_at(t, t.command_m, points_m, payload_kg)


def interpolate_rotation(t: Table, points_m: np.ndarray, payload_kg: Any = None) -> np.ndarray:
    """(M, 3) the orientation correction ``w`` (rad) of table ``t`` at points (m) [and
    payload(s) kg for a 4-D table], interpolated as the commands are.

    Raises:
      InputError: a table without orientation columns, a 4-D table
        without a payload (``param="payload_kg"``).
    """
    if t.rotation_rad is None:
        raise InputError(f"the table has no orientation columns ({','.join(CORRECTION_COLUMNS)})")
    return _read_at(t, t.rotation_rad, points_m, payload_kg)


def table_to_text(t: Table, fmt: str) -> str:
    """The table as ``csv``, ``json`` or ``c`` (header) text."""
    if fmt == "csv":
        lines = [",".join(t.columns)]
        lines += [",".join(f"{v:.10g}" for v in row) for row in t.values]
        return "\n".join(lines) + "\n"
    four = t.payloads_kg is not None
    if fmt == "json":
        doc = {
            **t.meta,
            **stamp("table", t.format_version),
            "lo_m": t.lo_m.tolist(),
            "hi_m": t.hi_m.tolist(),
            "shape": list(t.shape),
            "units": "m",
            "order": "x fastest, then y, then z" + (", then payload" if four else ""),
            "columns": t.columns,
            "rows": t.values.tolist(),
            "extrapolated": t.extrapolated.astype(int).tolist(),
        }
        if four:
            doc["payloads_kg"] = [float(v) for v in t.payloads_kg]
        if t.region_boundary is not None:
            doc["region_boundary"] = t.region_boundary.astype(int).tolist()
        return json.dumps(doc, indent=1) + "\n"
    if fmt == "c":
        return c_header(t)
    raise InputError(f"unknown table format {fmt!r} ({', '.join(TABLE_FORMATS)})")


def table_sidecar(path: str | Path) -> Path:
    """The sidecar of a CSV table ``table.csv`` is ``table.csv.json``."""
    return Path(str(path) + ".json")


def write_table(t: Table, path: str | Path, fmt: str) -> Path:
    """Write the table atomically in ``fmt`` (a CSV table, then its sidecar)."""
    text = table_to_text(t, fmt)
    out = atomic_write_text(path, text)
    if fmt == "csv":
        side = {
            "kind": "cablecal.table",
            **t.meta,
            **stamp("table", t.format_version),
            "table_file": Path(path).name,
            "sha256": sha256_bytes(text.encode()),
            "shape": list(t.shape),
            "columns": t.columns,
        }
        if t.payloads_kg is not None:
            side["payloads_kg"] = [float(v) for v in t.payloads_kg]
        atomic_write_json(table_sidecar(path), side)
    return out


def read_table(path: str | Path) -> Table:
    """Read a CSV or JSON table written by ``cablecal export`` (the grid is inferred for CSV).

    Raises:
      InputError: missing/unreadable file, wrong columns, not a regular x-fastest grid (or,
        4-D, payload slices that are not in increasing order over the same grid), a format
        newer than this cablecal reads (the JSON's or the CSV sidecar's ``format_version``),
        an ``interpolation`` it does not know (the JSON's or the sidecar's).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: table file not found")
    text = p.read_text(encoding="utf-8", errors="replace")
    try:
        if text.lstrip().startswith("{"):
            doc = json.loads(text)
            check_format_version(doc, "table", str(p))
            vals = np.asarray(doc["rows"], dtype=np.float64)
            meta = {k: doc[k] for k in doc if k not in ("rows", "extrapolated", "region_boundary")}
            names = list(doc.get("columns", []))
            four = "payload_kg" in names
        else:
            _check_sidecar(p)
            header = names = text.splitlines()[0].split(",")
            four = header[3:4] == ["payload_kg"]
            cols = header[:3] + header[4:7] if four else header[:6]
            if tuple(cols) != POSITION_COLUMNS:
                raise InputError(f"{p}:1: not a cablecal table (header {','.join(header[:7])})")
            vals = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
            meta = _sidecar_meta(p)
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not a readable cablecal table: {exc}") from None
    if vals.ndim != 2 or vals.shape[1] < 6 + four or not np.all(np.isfinite(vals)):
        raise InputError(f"{p}: table must have >= {6 + four} finite columns")
    has_rot = tuple(names[-3:]) == CORRECTION_COLUMNS
    rot = vals[:, -3:] if has_rot else None
    vals = vals[:, :-3] if has_rot else vals
    kg = vals[:, 3] if four else None
    vals = np.delete(vals, 3, axis=1) if four else vals
    payloads, per = _payload_axis(p, kg) if kg is not None else (None, len(vals))
    target = vals[:per, :3]
    axes = [np.unique(np.round(target[:, i], 9)) for i in range(3)]
    shape = tuple(len(a) for a in axes)
    if math.prod(shape) != per or min(shape) < 2:
        raise InputError(f"{p}: targets do not form a regular grid ({shape}, {per} rows)")
    lo = np.array([a[0] for a in axes])
    hi = np.array([a[-1] for a in axes])
    grid = np.tile(grid_targets(lo, hi, shape), (len(vals) // per, 1))
    if not np.allclose(grid, vals[:, :3], atol=1e-6):
        raise InputError(f"{p}: rows are not in x-fastest grid order")
    if INTERPOLATION_KEY in meta:
        check_interpolation(meta[INTERPOLATION_KEY], str(p))
    extra = np.zeros(len(vals), bool)
    cables = vals[:, 6:]
    return Table(lo, hi, shape, vals[:, :3], vals[:, 3:6], cables, extra, meta, payloads, None, rot)


def _check_sidecar(p: Path) -> None:
    """A CSV table's sidecar, when it has one, is of a format this cablecal reads."""
    side = table_sidecar(p)
    if side.is_file():
        doc = read_json(side, what="table sidecar")
        if not isinstance(doc, dict):
            raise InputError(f"{side}: not a table sidecar (a JSON object)")
        check_format_version(doc, "table", str(side))


def _payload_axis(p: Path, kg: np.ndarray) -> tuple[np.ndarray, int]:
    """(payloads, rows per payload) of a 4-D table's payload column."""
    payloads = np.unique(kg)
    per = len(kg) // len(payloads)
    if len(payloads) < 2 or per * len(payloads) != len(kg):
        raise InputError(f"{p}: the payload_kg column needs >= 2 payloads with equal rows each")
    if not np.array_equal(np.repeat(payloads, per), kg):
        raise InputError(f"{p}: rows are not grouped by increasing payload_kg")
    return payloads, per


def _sidecar_meta(path: Path) -> dict[str, Any]:
    """The keys of a CSV table's sidecar that change how it is read: the commanded
    orientation the table was written at (``command_rotvec_rad``) and ``interpolation``, where
    it records them, else {}."""
    side = table_sidecar(path)
    if not side.is_file():
        return {}
    doc = json.loads(side.read_text(encoding="utf-8"))
    keys = ("command_rotvec_rad", INTERPOLATION_KEY)
    return {k: doc[k] for k in keys if isinstance(doc, dict) and k in doc}
