"""The report's deployment sections: the exported table, the closed-loop check, and where the
model can be trusted.

The table's interpolation check is :func:`cablecal.deploy.export.interpolation_error` with
``export``'s own check points and seed, its extrapolated cells
:func:`cablecal.deploy.export.extrapolated` (the model's training box grown by 5 %), so the
numbers are those ``cablecal export --json`` printed for it. The closed-loop numbers are the
``verify`` JSON as it is. Trust is the ensemble's spread (the standard deviation of its
members' predictions, :meth:`cablecal.models.modeldir.Compensator.error_spread_m`) on a grid
over the workspace, with the cells beyond the training box hatched.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset
from cablecal.data.payloads import row_payloads
from cablecal.deploy.export import extrapolated, interpolation_error
from cablecal.deploy.table import Table
from cablecal.learn.payload import extrapolation_kg, trained_payloads
from cablecal.metrics import METRIC_KEYS
from cablecal.report import plots
from cablecal.report.accuracy import labels
from cablecal.report.provenance import workspace_box
from cablecal.report.sources import ModelInput, Sources, table_payload_kg

__all__ = [
    "CHECK_POINTS",
    "EXPORT_TOLERANCE_MM",
    "table_section",
    "verify_section",
    "trust_section",
    "training_rows",
    "far_from",
    "SPARSE_FACTOR",
    "PHYSICS_UNCERTAINTY",
]

CHECK_POINTS = 2000
"""Random off-grid points of the interpolation check (``export_table``'s default)."""
EXPORT_TOLERANCE_MM = 0.1
"""``export``'s default tolerance, used when the table does not record its own (CSV)."""
SPARSE_FACTOR = 3.0
"""A point farther than this many median row spacings from every training row is beyond the
training data (a hole in it), even inside the training box."""
PHYSICS_UNCERTAINTY = (
    "the identification records each parameter's standard error but not their covariance, "
    "so the physics' predicted uncertainty over the workspace is not shown"
)


def _table_extrapolated(m: ModelInput, table: Table) -> np.ndarray:
    """(N,) cells beyond the training box (or, 4-D, the trained payloads), as export flags."""
    outside = extrapolated(m.meta, table.target_m)
    kg = table.payload_column
    if kg is None:
        return outside
    trained = trained_payloads(m.meta) or []
    return outside | np.asarray([extrapolation_kg(trained, v) > 0 for v in kg])


def _layer_rows(table: Table, payload: int = 0) -> list[np.ndarray]:
    """Row indices of (up to) three z planes of the grid: bottom, middle, top."""
    nx, ny, nz = table.shape
    planes = sorted({0, nz // 2, nz - 1})
    base = payload * nx * ny * nz
    return [base + np.arange(nx * ny) + k * nx * ny for k in planes]


def _table_figure(table: Table, outside: np.ndarray) -> str:
    nx, ny, _ = table.shape
    corr = np.linalg.norm(table.command_m - table.target_m, axis=1) * 1e3
    layers = []
    for rows in _layer_rows(table):
        t = table.target_m[rows]
        layers.append(
            {
                "z_m": float(t[0, 2]),
                "x_m": t[:nx, 0],
                "y_m": t[::nx, 1],
                "value_mm": corr[rows].reshape(ny, nx),
                "outside": outside[rows].reshape(ny, nx),
            }
        )
    return plots.field_layers_figure(layers, label="|command - target| (mm)")


def table_section(sources: Sources) -> tuple[dict[str, Any] | None, dict[str, str]]:
    """The exported table: grid, box, interpolation error (mean, p99, max and where), the
    extrapolated cells and the largest correction.

    Args:
      sources: the inputs (the table's model, when given, is its ``model`` index).

    Returns:
      ``(section, figures)``: None without a table; ``figures["table"]`` maps the correction
      on the bottom, middle and top planes of the grid.
    """
    t = sources.table
    if t is None:
        return None, {}
    table = t.table
    meta = table.meta
    doc: dict[str, Any] = {
        "path": str(t.path),
        "format": "json" if meta else "csv",
        "grid": list(table.shape),
        "rows": len(table.target_m),
        "lo_m": table.lo_m.tolist(),
        "hi_m": table.hi_m.tolist(),
        "payloads_kg": None if table.payloads_kg is None else table.payloads_kg.tolist(),
        "match": t.match,
        "recorded": {
            k: meta[k] for k in ("interp_mean_mm", "interp_max_mm", "tolerance_mm") if k in meta
        },
        "max_correction_mm": float(
            np.linalg.norm(table.command_m - table.target_m, axis=1).max() * 1e3
        ),
    }
    if t.model is None:
        return doc, {}
    m = sources.models[t.model]
    doc["from_model"] = labels(sources)[t.model]
    kg = table_payload_kg(table, m, sources.test + sources.data)
    if table.payloads_kg is None and m.comp.payload_aware and kg is None:
        doc["note"] = "payload unknown: the interpolation was not checked"
        return doc, {}
    comp = m.comp if table.payloads_kg is not None else m.comp.at_payload(kg)
    tol = float(meta.get("tolerance_mm", EXPORT_TOLERANCE_MM))
    outside = _table_extrapolated(m, table)
    if table.rotation_rad is not None:  # its commands were solved with the orientation command
        doc["note"] = (
            "orientation columns: not re-checked (its commands were solved with the orientation "
            "command on the robot it was exported for); export's check where recorded"
        )
        if "interp_max_mm" in meta:
            doc["within_tolerance"] = float(meta["interp_max_mm"]) <= tol
        doc["extrapolated"], doc["extrapolated_share"] = int(outside.sum()), float(outside.mean())
        return doc, {"table": _table_figure(table, outside)}
    check = interpolation_error(comp, table, points=CHECK_POINTS, seed=0, tolerance_mm=tol)
    doc["interpolation"] = {**check, "tolerance_mm": tol, "points": CHECK_POINTS}
    doc["within_tolerance"] = check["max_mm"] <= tol
    doc["extrapolated"] = int(outside.sum())
    doc["extrapolated_share"] = float(outside.mean())
    return doc, {"table": _table_figure(table, outside)}


def verify_section(sources: Sources) -> dict[str, Any] | None:
    """The closed-loop check: reached error of uncompensated / linear / model / table commands.

    Args:
      sources: the inputs (the verify JSON, and the table to compare its path with).

    Returns:
      None without a verify JSON; else its n, payload, table path, unsettled worlds,
      ``table_vs_uncompensated``, warnings and one row of metrics (mm) per method.
    """
    v = sources.verify
    if v is None:
        return None
    r = v.result
    rows = [
        {"method": k, "n": r[k].get("n"), **{key: r[k][key] for key in METRIC_KEYS}}
        for k in ("uncompensated", "linear", "model", "table")
        if k in r
    ]
    warnings = list(r.get("warnings") or [])
    if sources.table is not None:
        name = str(r.get("table_path", "")).replace("\\", "/").rsplit("/", 1)[-1]
        if name != sources.table.path.name:
            warnings.append(
                f"{v.path.name} checked the table {r.get('table_path')}, not {sources.table.path}"
            )
    return {
        "path": str(v.path),
        "n": r.get("n"),
        "payload_kg": r.get("payload_kg"),
        "table_path": r.get("table_path"),
        "unsettled": r.get("unsettled"),
        "table_vs_uncompensated": r.get("table_vs_uncompensated"),
        "rows": rows,
        "warnings": warnings,
    }


def _grid_layers(box: tuple[list[float], list[float]], nx: int = 56, ny: int = 24):
    lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    xs, ys = np.linspace(lo[0], hi[0], nx), np.linspace(lo[1], hi[1], ny)
    zs = lo[2] + (hi[2] - lo[2]) * np.array([1 / 6, 1 / 2, 5 / 6])
    return xs, ys, zs


def _payload(m: ModelInput, sources: Sources) -> float | None:
    if not m.comp.payload_aware:
        return None
    for ds in sources.data + sources.test:
        kg = row_payloads(ds)
        if kg is not None:
            return float(np.median(kg))
    return None


def training_rows(m: ModelInput, data: list[Dataset]) -> tuple[np.ndarray | None, str]:
    """The measured positions (m) the model was trained on, as far as the data given tell.

    The calibration files whose SHA-256 ``model.json`` records (``data_sha256`` or
    ``training_files``), cut to its ``train_rows_index`` when it trained on a subset; else
    every calibration file given.

    Args:
      m: the model.  data: the calibration datasets given.

    Returns:
      ``((N, 3) positions or None without calibration files, where they come from)``.
    """
    wanted = [f.get("sha256") for f in m.meta.get("training_files") or []]
    wanted = wanted or [m.meta.get("data_sha256")]
    by_hash = {d.sha256: d for d in data}
    if wanted and all(h in by_hash for h in wanted):
        rows = np.concatenate([by_hash[h].measured_m for h in wanted])
        index = m.meta.get("train_rows_index")
        if index is not None:
            rows = rows[np.asarray(index, int)]
        return rows, f"the {len(rows)} rows the model was trained on"
    if not data:
        return None, "no calibration file given"
    rows = np.concatenate([d.measured_m for d in data])
    return rows, f"the {len(rows)} rows of the calibration files (not the model's own record)"


def far_from(points_m: np.ndarray, rows_m: np.ndarray) -> tuple[np.ndarray, float]:
    """Which points lie in a hole of the training data.

    Args:
      points_m: (M, 3) points (m).
      rows_m: (N, 3) training rows (m).

    Returns:
      ``((M,) True where farther than the radius from every row, the radius in m)``; the
      radius is :data:`SPARSE_FACTOR` times the rows' median nearest-neighbour spacing.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(rows_m)
    spacing = float(np.median(tree.query(rows_m, k=2)[0][:, 1])) if len(rows_m) > 1 else 0.0
    radius = SPARSE_FACTOR * spacing if spacing > 0 else np.inf
    return tree.query(points_m)[0] > radius, radius


def _spread_layers(m: ModelInput, box, kg, rows_m) -> tuple[list[dict[str, Any]], np.ndarray]:
    """Per z layer the spread (mm) on a grid and the cells beyond the training data; and
    (cells, 2) spread and beyond flags of every cell."""
    xs, ys, zs = _grid_layers(box)
    gx, gy = np.meshgrid(xs, ys)
    layers, cells = [], []
    for z in zs:
        pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
        spread = np.linalg.norm(np.asarray(m.comp.error_spread_m(pts, kg)), axis=1) * 1e3
        out = extrapolated(m.meta, pts)
        if rows_m is not None:
            out = out | far_from(pts, rows_m)[0]
        cells.append(np.stack([spread, out], axis=1))
        layers.append(
            {
                "z_m": float(z),
                "x_m": xs,
                "y_m": ys,
                "value_mm": spread.reshape(gx.shape),
                "outside": out.reshape(gx.shape),
            }
        )
    return layers, np.concatenate(cells)


def trust_section(sources: Sources) -> tuple[dict[str, Any] | None, dict[str, str]]:
    """The first model's ensemble spread over the workspace, beyond-training cells marked.

    A cell is beyond the training data when it lies outside the model's training box (grown
    by 5 %, as ``evaluate`` and ``export`` flag it) or farther than :data:`SPARSE_FACTOR`
    times the training rows' median spacing from every training row (a hole in the data).

    Args:
      sources: the inputs (needs a model directory).

    Returns:
      ``(section, figures)``; the section has the model, the box, the payload (payload-aware
      models: the data's), the mean and max spread (mm) inside and beyond the training data,
      the share of the box beyond it, the distance used, and notes (a single network has no
      spread; the physics' uncertainty).
    """
    if not sources.models:
        return None, {}
    m = sources.models[0]
    box = workspace_box(sources)
    doc: dict[str, Any] = {"model": labels(sources)[0], "box_m": box, "notes": []}
    if sources.robots or m.comp.prior is not None:
        doc["notes"].append(PHYSICS_UNCERTAINTY)
    kg = _payload(m, sources)
    if m.comp.ensemble < 2 or box is None or (m.comp.payload_aware and kg is None):
        doc["notes"].insert(0, "a single network (or no payload/box): no ensemble spread")
        return doc, {}
    rows_m, where = training_rows(m, sources.data)
    layers, cells = _spread_layers(m, box, kg, rows_m)
    inside_mm, beyond_mm = cells[cells[:, 1] == 0, 0], cells[cells[:, 1] == 1, 0]
    doc.update(
        payload_kg=kg,
        ensemble=m.comp.ensemble,
        training_rows=where,
        sparse_radius_m=None if rows_m is None else far_from(rows_m[:1], rows_m)[1],
        inside_mean_mm=float(inside_mm.mean()) if inside_mm.size else None,
        inside_max_mm=float(inside_mm.max()) if inside_mm.size else None,
        beyond_mean_mm=float(beyond_mm.mean()) if beyond_mm.size else None,
        beyond_max_mm=float(beyond_mm.max()) if beyond_mm.size else None,
        beyond_share=float(beyond_mm.size / len(cells)),
    )
    fig = plots.field_layers_figure(layers, label="ensemble spread (mm)", points_m=rows_m)
    return doc, {"spread": fig}
