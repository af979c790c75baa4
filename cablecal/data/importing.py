"""``cablecal import``: external files into cablecal datasets, with frame registration.

The workflow on top of :mod:`cablecal.data.textread` (reading delimited text or a workbook's
sheet, presets, units, the decimal mark) and :mod:`cablecal.data.registration` (tracker -> robot
transforms), in steps that :func:`read_external` and :func:`import_file` share: read (map
columns, convert units, join a paired file) -> frame (robot axes, payload) -> register (fit or
apply a transform) -> outliers (flag, and drop on request) -> report (repeated targets and
outliers by line, sidecar). The options are one :class:`ImportOptions`. Line numbers in reports
are 1-based lines of the source file (for paired files, of ``src``; for a workbook, its sheet's
row numbers).
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np

from cablecal.data.dataset import MEASURED_COLUMNS, TARGET_COLUMNS, Dataset, repeated_targets
from cablecal.data.dataset import make_meta as _make_meta
from cablecal.data.dataset import write_dataset as _write_dataset
from cablecal.data.importopts import ImportOptions
from cablecal.data.importpose import describe, read_poses, required_columns
from cablecal.data.orientation import rotate_rotvecs
from cablecal.data.registration import (
    Transform,
    apply_transform,
    load_transform,
    residuals_mm,
    save_transform,
    transform_to_dict,
)
from cablecal.data.registration import register as fit_transform
from cablecal.data.textread import (
    REQUIRED,
    TextTable,
    mad_outliers,
    paired_columns,
    read_text_table,
    same_stations,
)
from cablecal.errors import InputError
from cablecal.progress import ProgressFn

__all__ = ["ImportOptions", "read_external", "import_file"]

PHASES = ("read", "frame", "register", "outliers", "write")
"""The steps of :func:`import_file`, as reported to its ``progress`` callback."""


@dataclasses.dataclass(frozen=True)
class _Source:
    """What was read: the source table, the paired one, their columns joined (m)."""

    table: TextTable
    paired: TextTable | None
    columns: dict[str, np.ndarray]
    units: str


@dataclasses.dataclass(frozen=True)
class _Rows:
    """The rows in robot axes (measured still in the source frame) and their source lines."""

    data: Dataset
    lines: np.ndarray
    orientation: dict[str, Any] | None = None  # how the orientations were read (sidecar)


@dataclasses.dataclass(frozen=True)
class _Fit:
    """The transform used: ``mode`` "none", "rigid", "similarity" or "applied"."""

    T: Transform | None
    mode: str
    file: str | None = None  # the saved transform's path, when one was applied from a file

    def mapped(self, data: Dataset) -> np.ndarray:
        """``data``'s measured positions in the robot frame."""
        return data.measured_m if self.T is None else apply_transform(self.T, data.measured_m)

    def rotated(self, data: Dataset) -> np.ndarray | None:
        """``data``'s measured orientations in the robot frame: ``R_robot = R_reg R_tracker``."""
        w = data.measured_rot_rad
        return w if self.T is None or w is None else rotate_rotvecs(self.T.rotation, w)


def _tick(progress: ProgressFn | None, phase: str) -> None:
    if progress is not None:
        progress(PHASES.index(phase) + 1, len(PHASES), {"phase": phase})


def _read(src: str | os.PathLike[str], o: ImportOptions) -> _Source:
    """Read ``src`` (and the paired file) with the layout's defaults; all six coordinates."""
    lay = o.preset
    units = o.units or (lay.units if lay else "m")
    columns = None if o.columns is None else list(o.columns)
    header = o.header
    if lay:
        columns = columns or list(lay.columns)
        header = lay.header if header is None else header
    elif o.paired is not None and columns is None:
        columns = paired_columns(src, list(TARGET_COLUMNS), o.delimiter, o.sheet)
    how = {"delimiter": o.delimiter, "decimal": o.decimal, "sheet": o.sheet}
    tab = read_text_table(
        src,
        columns=columns,
        units=units,
        header=header,
        expect_header=lay.expect_header if lay and columns == list(lay.columns) else (),
        **how,
    )
    cols = dict(tab.columns)
    ptab = None
    if o.paired is not None:
        missing = [c for c in required_columns(cols, REQUIRED) if c not in cols]
        if not missing:
            raise InputError(
                f"{tab.src}: already has all six coordinates; no paired file is needed",
                param="paired",
            )
        ptab = read_text_table(
            o.paired,
            columns=paired_columns(o.paired, missing, o.delimiter, o.sheet),
            units=units,
            header=header,
            **how,
        )
        if len(ptab.lines) != len(tab.lines):
            raise InputError(
                f"paired files do not match row by row: {tab.src} has {len(tab.lines)} data "
                f"rows, {ptab.src} has {len(ptab.lines)}"
            )
        same_stations(tab, ptab)
        cols.update(ptab.columns)
    for c in required_columns(cols, REQUIRED):
        if c not in cols:
            raise InputError(
                f"{tab.src}: no column '{c}' (columns are {','.join(tab.column_map)}); "
                "map it in columns or give a paired file",
                param="columns",
            )
    return _Source(tab, ptab, cols, units)


def _frame(source: _Source, o: ImportOptions) -> _Rows:
    """Targets, measured, orientations, cables and payload per row, in robot axes (Unity
    converted)."""
    cols, src = source.columns, source.table.src
    pose = read_poses(
        src, cols, source.table.lines, quaternion_order=o.quaternion_order, config=o.config
    )
    target = np.stack([cols[c] for c in TARGET_COLUMNS], axis=1)
    measured = pose.measured_m if pose and pose.measured_m is not None else None
    if measured is None:
        measured = np.stack([cols[c] for c in MEASURED_COLUMNS], axis=1)
    lay = o.preset
    if pose and lay and lay.frame == "unity":
        raise InputError(f"{src}: pose columns are not read in the Unity frame", param="layout")
    if lay and lay.frame == "unity":  # Unity Y-up -> robot z-up: (x, y, z)_r = (z, -x, y)_u
        target = np.stack([target[:, 2], -target[:, 0], target[:, 1]], axis=1)
        measured = np.stack([measured[:, 2], -measured[:, 0], measured[:, 1]], axis=1)
    ncab = sum(1 for c in cols if c.startswith("cable_"))
    cables = np.stack([cols[f"cable_{i + 1}"] for i in range(ncab)], axis=1) if ncab else None
    payload = cols.get("payload_kg")
    if o.payload_kg is not None:
        if payload is not None:
            raise InputError(
                f"{source.table.src} already has a payload_kg column", param="payload_kg"
            )
        payload = np.full(len(target), float(o.payload_kg))
    station = cols.get("station")
    if o.station is not None:
        if station is not None:
            raise InputError(f"{source.table.src} already has a station column", param="station")
        station = np.full(len(target), str(o.station))
    data = Dataset(target, measured, payload, cables, station=station)
    if pose is not None:
        data = dataclasses.replace(
            data, measured_rot_rad=pose.measured_rot_rad, target_rot_rad=pose.target_rot_rad
        )
    return _Rows(data, source.table.lines, pose.provenance if pose else None)


def _register(data: Dataset, o: ImportOptions) -> _Fit:
    """Apply the saved transform, or fit one in the requested (or the layout's) mode."""
    if isinstance(o.transform, Transform):
        return _Fit(o.transform, "applied")
    if o.transform is not None:
        return _Fit(load_transform(o.transform), "applied", str(o.transform))
    lay = o.preset
    mode = o.register or (lay.register if lay else "none")
    if mode == "none":
        return _Fit(None, mode)
    return _Fit(fit_transform(data.target_m, data.measured_m, mode=mode), mode)


def _outliers(rows: _Rows, fit: _Fit, o: ImportOptions) -> tuple[_Rows, _Fit, list[int]]:
    """Flag outliers (source lines) after registration; drop them and refit if asked to."""
    idx = mad_outliers(rows.data.target_m - fit.mapped(rows.data), k=o.outlier_k)
    flagged = [int(rows.lines[i]) for i in idx]
    if not (o.drop_outliers and flagged):
        return rows, fit, flagged
    keep = np.ones(len(rows.lines), dtype=bool)
    keep[idx] = False
    rows = _Rows(rows.data.subset(keep), rows.lines[keep], rows.orientation)
    if fit.T is not None and fit.mode != "applied":  # refit on the inliers
        T = fit_transform(rows.data.target_m, rows.data.measured_m, mode=fit.mode)
        fit = dataclasses.replace(fit, T=T)
    return rows, fit, flagged


def _report(
    source: _Source, before: _Rows, rows: _Rows, fit: _Fit, flagged: list[int], o: ImportOptions
) -> dict[str, Any]:
    """The report of :func:`import_file` (without the paths written), ``before`` outliers."""
    groups = repeated_targets(rows.data.target_m, tol_m=1e-6)
    report: dict[str, Any] = {
        "source": source.table.src,
        "paired": source.paired.src if source.paired else None,
        "rows_in": len(before.lines),
        "rows_out": len(rows.lines),
        "units": source.units,
        "decimal": source.table.decimal,
        "sheet": source.table.sheet,
        "layout": o.layout or "generic",
        "register": fit.mode,
        "transform": transform_to_dict(fit.T) if fit.T is not None else None,
        "residual_mm": residuals_mm(rows.data.target_m, fit.mapped(rows.data)),
        "raw_error_mm": residuals_mm(before.data.target_m, before.data.measured_m),
        "repeated_targets": [[int(rows.lines[i]) for i in g] for g in groups],
        "outliers": flagged,
        "dropped": flagged if o.drop_outliers else [],
        "orientation": describe(rows.orientation, rotated=fit.T is not None),
    }
    report["warnings"] = _warnings(report, _frame_name(fit, o), o.outlier_k)
    return report


def _frame_name(fit: _Fit, o: ImportOptions) -> str:
    """The frame of the measured column written: "tracker" only when kept unregistered."""
    lay = o.preset
    return "tracker" if fit.T is None and lay and lay.frame == "tracker" else "robot"


def _warnings(report: dict[str, Any], frame: str, outlier_k: float) -> list[str]:
    src, repeated, flagged = report["source"], report["repeated_targets"], report["outliers"]
    warnings = []
    if frame == "tracker":
        warnings.append(f"{src}: register none: measured kept in the tracker frame")
    if repeated:
        shown = "; ".join(",".join(map(str, g)) for g in repeated[:5])
        more = f" and {len(repeated) - 5} more" if len(repeated) > 5 else ""
        warnings.append(
            f"{src}: {len(repeated)} repeated target(s), kept as repeat measurements "
            f"(lines {shown}{more})"
        )
    if flagged:
        verb = "dropped" if report["dropped"] else "kept; drop_outliers drops them"
        warnings.append(
            f"{src}: {len(flagged)} outlier(s) by the MAD rule (k={outlier_k:g}) at "
            f"lines {','.join(map(str, flagged[:20]))}"
            f"{'...' if len(flagged) > 20 else ''} ({verb})"
        )
    return warnings


def _sidecar(source: _Source, fit: _Fit, report: dict[str, Any], o: ImportOptions) -> dict:
    """The dataset's sidecar: provenance of the source (and paired) file, and the report."""
    tab, ptab, lay = source.table, source.paired, o.preset
    return _make_meta(
        frame=_frame_name(fit, o),
        source=tab.src,
        source_sha256=tab.sha256,
        paired=report["paired"],
        paired_sha256=ptab.sha256 if ptab else None,
        layout=report["layout"],
        source_units=source.units,
        source_frame=lay.frame if lay else ("tracker" if fit.T is not None else "robot"),
        delimiter=tab.delimiter,
        decimal=tab.decimal,
        **({"sheet": tab.sheet} if tab.sheet is not None else {}),
        header=tab.header,
        column_map=list(tab.column_map),
        paired_column_map=list(ptab.column_map) if ptab else None,
        register=fit.mode,
        transform=report["transform"],
        transform_file=fit.file,
        residual_mm=report["residual_mm"],
        raw_error_mm=report["raw_error_mm"],
        outlier_rule=f"|e| > median + {o.outlier_k:g} * 1.4826 * MAD (after registration)",
        repeated_targets=report["repeated_targets"],
        outliers=report["outliers"],
        dropped=report["dropped"],
        **({"payload_kg": float(o.payload_kg)} if o.payload_kg is not None else {}),
        **({"station": str(o.station)} if o.station is not None else {}),
        **({"orientation": report["orientation"]} if report["orientation"] else {}),
    )


def _convert(
    src: str | os.PathLike[str], o: ImportOptions, progress: ProgressFn | None
) -> tuple[Dataset, dict[str, Any], Transform | None]:
    """read -> frame -> register -> outliers -> report: the dataset, its report, the transform."""
    o.check()
    source = _read(src, o)
    _tick(progress, "read")
    before = _frame(source, o)
    _tick(progress, "frame")
    fit = _register(before.data, o)
    _tick(progress, "register")
    rows, fit, flagged = _outliers(before, fit, o)
    _tick(progress, "outliers")
    report = _report(source, before, rows, fit, flagged, o)
    meta = _sidecar(source, fit, report, o)
    tab = source.table
    data = dataclasses.replace(
        rows.data,
        measured_m=fit.mapped(rows.data),
        measured_rot_rad=fit.rotated(rows.data),
        meta=meta,
        source=tab.src,
        sha256=tab.sha256,
    )
    return data, report, fit.T


def read_external(src: str | os.PathLike[str], options: ImportOptions | None = None) -> Dataset:
    """Read an external file into an in-memory dataset (robot frame, metres).

    Args:
      src: the file (for paired files: the one holding the targets, by default).
      options: how to read it (None: the defaults, a generic file with a header);
        ``save_transform`` is not used here.

    Returns:
      The dataset; ``meta`` holds the provenance and the report (transform, residual_mm,
      repeated_targets, outliers, dropped as line numbers).

    Raises:
      InputError: any bad input, naming the file and line, or the option in ``param``.

    Example:
      >>> ds = read_external("real_33kg.csv", ImportOptions(layout="paper-real"))  # doctest: +SKIP
    """
    ds, _, _ = _convert(src, options or ImportOptions(), None)
    return ds


def import_file(
    src: str | os.PathLike[str],
    out: str | os.PathLike[str],
    options: ImportOptions | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Convert an external file into a cablecal dataset (CSV + sidecar, written atomically).

    Args:
      src: the external file.
      out: destination ``.csv`` (its sidecar ``.json`` is written beside it).
      options: how to read it (None: the defaults); ``save_transform`` also writes the
        transform used (fitted or applied) as JSON.
      progress: called after each of :data:`PHASES` as ``progress(done, total, {"phase": ..})``.

    Returns:
      The report: source, paired, rows_in, rows_out, units, decimal (the mark read), sheet
      (of a workbook, else None), layout, register, transform (dict or None), residual_mm and
      raw_error_mm (mean, max, rms, mae_axis), repeated_targets (groups of line numbers),
      outliers, dropped (line numbers), orientation (how the orientations were read, or
      None), warnings, out, sidecar, transform_out.

    Raises:
      InputError: any bad input, naming the file and line, or the option in ``param``;
        nothing is written then.
    """
    o = options or ImportOptions()
    dest = o.check_outputs(src, out)
    ds, report, T = _convert(src, o, progress)
    if o.save_transform is not None and T is None:
        raise InputError(
            "no transform to save; register rigid or similarity, or apply a transform",
            param="save_transform",
        )
    path = _write_dataset(dest, ds, ds.meta)
    report["out"] = str(path)
    report["sidecar"] = str(path.with_suffix(".json"))
    report["transform_out"] = None
    if o.save_transform is not None and T is not None:
        if report["register"] == "applied":
            prov = {"copied_from": ds.meta["transform_file"]}
        else:
            prov = {"fitted_on": report["source"], "fitted_on_sha256": ds.meta["source_sha256"]}
        report["transform_out"] = str(save_transform(o.save_transform, T, **prov))
    _tick(progress, "write")
    return report
