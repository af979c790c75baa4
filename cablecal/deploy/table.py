"""Correction tables: a regular grid of targets with the command to send and its cable lengths.

Row order is x fastest, then y, then z: row ``i = ix + nx * (iy + ny * iz)``. Columns:
``target_x,target_y,target_z,command_x,command_y,command_z,cable_1..cable_n`` (m).
Between grid points the controller interpolates trilinearly (:func:`trilinear`; the C version
is in the README and in every exported C header).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_text
from cablecal.errors import InputError

__all__ = [
    "POSITION_COLUMNS",
    "TABLE_FORMATS",
    "Table",
    "grid_targets",
    "trilinear",
    "table_to_text",
    "write_table",
    "read_table",
    "C_INTERP",
]

TABLE_FORMATS = ("csv", "json", "c")
"""Correction-table file formats."""


POSITION_COLUMNS = ("target_x", "target_y", "target_z", "command_x", "command_y", "command_z")
"""The first six columns of every table (m); the cable lengths follow."""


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
      extrapolated: (N,) True where the model extrapolates beyond its training box.
      meta: grid metadata (units, model hash, created_at, ...).
    """

    lo_m: np.ndarray
    hi_m: np.ndarray
    shape: tuple[int, int, int]
    target_m: np.ndarray
    command_m: np.ndarray
    cables_m: np.ndarray
    extrapolated: np.ndarray
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def columns(self) -> list[str]:
        n = self.cables_m.shape[1]
        return [*POSITION_COLUMNS, *[f"cable_{i + 1}" for i in range(n)]]

    @property
    def values(self) -> np.ndarray:
        """(N, 6 + n) the table's columns."""
        return np.concatenate([self.target_m, self.command_m, self.cables_m], axis=1)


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


C_INTERP = r"""/* Trilinear interpolation of the command for target p[3] (m), clamped to the grid.
   Table rows: x fastest; columns target xyz, command xyz, cables. */
static void cablecal_command(const float p[3], float command[3]) {
    const int n[3] = {CABLECAL_NX, CABLECAL_NY, CABLECAL_NZ};
    int i0[3]; float f[3];
    for (int a = 0; a < 3; ++a) {
        float u = (p[a] - cablecal_lo_m[a]) / (cablecal_hi_m[a] - cablecal_lo_m[a]) * (n[a] - 1);
        if (u < 0.0f) u = 0.0f;
        if (u > (float)(n[a] - 1)) u = (float)(n[a] - 1);
        i0[a] = (int)u;
        if (i0[a] > n[a] - 2) i0[a] = n[a] - 2;
        f[a] = u - (float)i0[a];
    }
    for (int c = 0; c < 3; ++c) command[c] = 0.0f;
    for (int corner = 0; corner < 8; ++corner) {
        int dx = corner & 1, dy = (corner >> 1) & 1, dz = (corner >> 2) & 1;
        float w = (dx ? f[0] : 1 - f[0]) * (dy ? f[1] : 1 - f[1]) * (dz ? f[2] : 1 - f[2]);
        int row = (i0[0] + dx) + n[0] * ((i0[1] + dy) + n[1] * (i0[2] + dz));
        for (int c = 0; c < 3; ++c) command[c] += w * cablecal_table[row][3 + c];
    }
}
"""


def _c_float(v: float) -> str:
    text = f"{float(v):.9g}"
    if not any(ch in text for ch in ".eEn"):
        text += ".0"
    return text + "f"


def _c_header(t: Table) -> str:
    nx, ny, nz = t.shape
    vals = t.values
    buf = io.StringIO()
    buf.write("/* cablecal correction table. Units: metres, robot frame, z up.\n")
    for k in sorted(t.meta):
        buf.write(f" * {k}: {json.dumps(t.meta[k])}\n")
    buf.write(f" * columns: {','.join(t.columns)}\n * rows: x fastest, then y, then z */\n")
    buf.write("#ifndef CABLECAL_TABLE_H\n#define CABLECAL_TABLE_H\n")
    buf.write(f"#define CABLECAL_NX {nx}\n#define CABLECAL_NY {ny}\n#define CABLECAL_NZ {nz}\n")
    buf.write(f"#define CABLECAL_ROWS {len(vals)}\n#define CABLECAL_COLS {vals.shape[1]}\n")
    fl = lambda a: ", ".join(_c_float(v) for v in a)  # noqa: E731
    buf.write(f"static const float cablecal_lo_m[3] = {{{fl(t.lo_m)}}};\n")
    buf.write(f"static const float cablecal_hi_m[3] = {{{fl(t.hi_m)}}};\n")
    buf.write("static const float cablecal_table[CABLECAL_ROWS][CABLECAL_COLS] = {\n")
    for row in vals:
        buf.write(f"    {{{fl(row)}}},\n")
    buf.write("};\n")
    buf.write(C_INTERP)
    buf.write("#endif /* CABLECAL_TABLE_H */\n")
    return buf.getvalue()


def table_to_text(t: Table, fmt: str) -> str:
    """The table as ``csv``, ``json`` or ``c`` (header) text."""
    if fmt == "csv":
        lines = [",".join(t.columns)]
        lines += [",".join(f"{v:.10g}" for v in row) for row in t.values]
        return "\n".join(lines) + "\n"
    if fmt == "json":
        doc = {
            **t.meta,
            "lo_m": t.lo_m.tolist(),
            "hi_m": t.hi_m.tolist(),
            "shape": list(t.shape),
            "units": "m",
            "order": "x fastest, then y, then z",
            "columns": t.columns,
            "rows": t.values.tolist(),
            "extrapolated": t.extrapolated.astype(int).tolist(),
        }
        return json.dumps(doc, indent=1) + "\n"
    if fmt == "c":
        return _c_header(t)
    raise InputError(f"unknown table format {fmt!r} ({', '.join(TABLE_FORMATS)})")


def write_table(t: Table, path: str | Path, fmt: str) -> Path:
    """Write the table atomically in ``fmt``."""
    return atomic_write_text(path, table_to_text(t, fmt))


def read_table(path: str | Path) -> Table:
    """Read a CSV or JSON table written by ``cablecal export`` (the grid is inferred for CSV).

    Raises:
      InputError: missing/unreadable file, wrong columns, not a regular x-fastest grid.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: table file not found")
    text = p.read_text(encoding="utf-8", errors="replace")
    try:
        if text.lstrip().startswith("{"):
            doc = json.loads(text)
            vals = np.asarray(doc["rows"], dtype=np.float64)
            meta = {k: doc[k] for k in doc if k not in ("rows", "extrapolated")}
        else:
            header = text.splitlines()[0].split(",")
            if tuple(header[:6]) != POSITION_COLUMNS:
                raise InputError(f"{p}:1: not a cablecal table (header {','.join(header[:6])})")
            vals = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
            meta = {}
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not a readable cablecal table: {exc}") from None
    if vals.ndim != 2 or vals.shape[1] < 6 or not np.all(np.isfinite(vals)):
        raise InputError(f"{p}: table must have >= 6 finite columns")
    target = vals[:, :3]
    axes = [np.unique(np.round(target[:, i], 9)) for i in range(3)]
    shape = tuple(len(a) for a in axes)
    if math.prod(shape) != len(vals) or min(shape) < 2:
        raise InputError(f"{p}: targets do not form a regular grid ({shape}, {len(vals)} rows)")
    lo = np.array([a[0] for a in axes])
    hi = np.array([a[-1] for a in axes])
    if not np.allclose(grid_targets(lo, hi, shape), target, atol=1e-6):
        raise InputError(f"{p}: rows are not in x-fastest grid order")
    return Table(lo, hi, shape, target, vals[:, 3:6], vals[:, 6:], np.zeros(len(vals), bool), meta)
