"""``cablecal import``: external files into cablecal datasets, with frame registration.

The workflow on top of :mod:`cablecal.data.textread` (reading delimited text, presets, units) and
:mod:`cablecal.data.registration` (tracker -> robot transforms): map columns, convert units and
frames, register, report repeated targets and outliers by line, write the dataset + sidecar.
Line numbers in reports are 1-based lines of the source file (for paired files, of ``src``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.data.dataset import MEASURED_COLUMNS, TARGET_COLUMNS, Dataset, repeated_targets
from cablecal.data.dataset import make_meta as _make_meta
from cablecal.data.dataset import write_dataset as _write_dataset
from cablecal.data.registration import (
    Transform,
    apply_transform,
    load_transform,
    residuals_mm,
    save_transform,
    transform_to_dict,
)
from cablecal.data.registration import register as fit_transform
from cablecal.data.textread import LAYOUTS, OUTLIER_K, REQUIRED, mad_outliers, read_text_table
from cablecal.errors import InputError

__all__ = ["read_external", "import_file"]


def _lines(idx: np.ndarray | list[int], lines: np.ndarray) -> list[int]:
    return [int(lines[i]) for i in idx]


def _load(
    src: str | os.PathLike[str],
    *,
    layout: str | None = None,
    columns: list[str] | None = None,
    units: str | None = None,
    header: bool | None = None,
    delimiter: str | None = None,
    paired: str | os.PathLike[str] | None = None,
    register: str | None = None,
    transform: Transform | str | os.PathLike[str] | None = None,
    payload_kg: float | None = None,
    drop_outliers: bool = False,
    outlier_k: float = OUTLIER_K,
) -> tuple[Dataset, dict[str, Any], Transform | None]:
    if layout is not None and layout not in LAYOUTS:
        raise InputError(f"--layout: unknown {layout!r}; choose one of {', '.join(LAYOUTS)}")
    lay = LAYOUTS[layout] if layout else None
    if lay and paired is not None:
        raise InputError(f"--paired cannot be combined with --layout {layout}")
    units = units or (lay.units if lay else "m")
    if lay:
        columns = list(columns or lay.columns)
        header = lay.header if header is None else header
    elif paired is not None and columns is None:
        columns = list(TARGET_COLUMNS)
    tab = read_text_table(
        src,
        columns=columns,
        units=units,
        header=header,
        delimiter=delimiter,
        expect_header=lay.expect_header if lay and columns == list(lay.columns) else (),
    )
    cols = dict(tab.columns)
    ptab = None
    if paired is not None:
        missing = [c for c in REQUIRED if c not in cols]
        if not missing:
            raise InputError(f"{tab.src}: already has all six coordinates; --paired is not needed")
        ptab = read_text_table(
            paired, columns=missing, units=units, header=header, delimiter=delimiter
        )
        if len(ptab.lines) != len(tab.lines):
            raise InputError(
                f"paired files do not match row by row: {tab.src} has {len(tab.lines)} data "
                f"rows, {ptab.src} has {len(ptab.lines)}"
            )
        cols.update(ptab.columns)
    for c in REQUIRED:
        if c not in cols:
            raise InputError(
                f"{tab.src}: no column '{c}' (columns are {','.join(tab.column_map)}); "
                "map it with --columns or use --paired"
            )
    target = np.stack([cols[c] for c in TARGET_COLUMNS], axis=1)
    measured = np.stack([cols[c] for c in MEASURED_COLUMNS], axis=1)
    if lay and lay.frame == "unity":  # Unity Y-up -> robot z-up: (x, y, z)_r = (z, -x, y)_u
        target = np.stack([target[:, 2], -target[:, 0], target[:, 1]], axis=1)
        measured = np.stack([measured[:, 2], -measured[:, 0], measured[:, 1]], axis=1)
    ncab = sum(1 for c in cols if c.startswith("cable_"))
    cables = np.stack([cols[f"cable_{i + 1}"] for i in range(ncab)], axis=1) if ncab else None
    payload = cols.get("payload_kg")
    if payload_kg is not None:
        if payload is not None:
            raise InputError(f"--payload-kg: {tab.src} already has a payload_kg column")
        if not (math.isfinite(payload_kg) and payload_kg > 0):
            raise InputError(f"--payload-kg: must be > 0, got {payload_kg:g}")
        payload = np.full(len(target), float(payload_kg))
    lines = tab.lines
    rows_in = len(lines)
    raw = residuals_mm(target, measured)

    applied = transform is not None
    if applied:
        if register not in (None, "none"):
            raise InputError("--transform applies a saved transform; drop --register")
        T = transform if isinstance(transform, Transform) else load_transform(transform)
        mode = "applied"
    else:
        mode = register or (lay.register if lay else "none")
        T = fit_transform(target, measured, mode=mode) if mode != "none" else None
    frame = "tracker" if T is None and lay and lay.frame == "tracker" else "robot"
    mapped = apply_transform(T, measured) if T is not None else measured
    outliers = mad_outliers(target - mapped, k=outlier_k)
    outlier_lines = _lines(outliers, lines)
    dropped: list[int] = []
    if drop_outliers and len(outliers):
        keep = np.ones(len(target), dtype=bool)
        keep[outliers] = False
        dropped = outlier_lines
        target, measured, lines = target[keep], measured[keep], lines[keep]
        cables = None if cables is None else cables[keep]
        payload = None if payload is None else payload[keep]
        if T is not None and not applied:  # refit on the inliers
            T = fit_transform(target, measured, mode=mode)
        mapped = apply_transform(T, measured) if T is not None else measured
    residual = residuals_mm(target, mapped)
    repeated = [_lines(g, lines) for g in repeated_targets(target, tol_m=1e-6)]

    warnings = []
    if frame == "tracker":
        warnings.append(f"{tab.src}: --register none: measured kept in the tracker frame")
    if repeated:
        shown = "; ".join(",".join(map(str, g)) for g in repeated[:5])
        more = f" and {len(repeated) - 5} more" if len(repeated) > 5 else ""
        warnings.append(
            f"{tab.src}: {len(repeated)} repeated target(s), kept as repeat measurements "
            f"(lines {shown}{more})"
        )
    if outlier_lines:
        verb = "dropped" if dropped else "kept; --drop-outliers drops them"
        warnings.append(
            f"{tab.src}: {len(outlier_lines)} outlier(s) by the MAD rule (k={outlier_k:g}) at "
            f"lines {','.join(map(str, outlier_lines[:20]))}"
            f"{'...' if len(outlier_lines) > 20 else ''} ({verb})"
        )
    tdict = transform_to_dict(T) if T is not None else None
    report: dict[str, Any] = {
        "source": tab.src,
        "paired": ptab.src if ptab else None,
        "rows_in": rows_in,
        "rows_out": len(target),
        "units": units,
        "layout": layout or "generic",
        "register": mode,
        "transform": tdict,
        "residual_mm": residual,
        "raw_error_mm": raw,
        "repeated_targets": repeated,
        "outliers": outlier_lines,
        "dropped": dropped,
        "warnings": warnings,
    }
    meta = _make_meta(
        frame=frame,
        source=tab.src,
        source_sha256=tab.sha256,
        paired=ptab.src if ptab else None,
        paired_sha256=ptab.sha256 if ptab else None,
        layout=layout or "generic",
        source_units=units,
        source_frame=lay.frame if lay else ("tracker" if T is not None else "robot"),
        delimiter=tab.delimiter,
        header=tab.header,
        column_map=list(tab.column_map),
        paired_column_map=list(ptab.column_map) if ptab else None,
        register=mode,
        transform=tdict,
        transform_file=None if not applied or isinstance(transform, Transform) else str(transform),
        residual_mm=residual,
        raw_error_mm=raw,
        outlier_rule=f"|e| > median + {outlier_k:g} * 1.4826 * MAD (after registration)",
        repeated_targets=repeated,
        outliers=outlier_lines,
        dropped=dropped,
        **({"payload_kg": float(payload_kg)} if payload_kg is not None else {}),
    )
    ds = Dataset(target, mapped, payload, cables, meta, tab.src, tab.sha256)
    return ds, report, T


def read_external(
    src: str | os.PathLike[str],
    *,
    layout: str | None = None,
    columns: list[str] | None = None,
    units: str | None = None,
    header: bool | None = None,
    delimiter: str | None = None,
    paired: str | os.PathLike[str] | None = None,
    register: str | None = None,
    transform: Transform | str | os.PathLike[str] | None = None,
    payload_kg: float | None = None,
    drop_outliers: bool = False,
    outlier_k: float = OUTLIER_K,
) -> Dataset:
    """Read an external file into an in-memory dataset (robot frame, metres).

    Args:
      src: the file (for paired files: the one holding the targets, by default).
      layout: "paper-real", "paper-sim" or None (generic: ``columns``/header decide).
      columns: dataset name per source column ("skip"/"" to ignore); default: layout or header.
      units: "m" or "mm"; default: the layout's, else "m".
      header: first row is a header (None: auto-detect; layouts fix it).
      delimiter: ",", ";", "tab", "space"; None: auto-detect.
      paired: a second file, row by row, holding the coordinates ``src`` lacks (measured,
        when ``src`` holds targets).
      register: "none", "rigid" or "similarity" (tracker -> robot fit on this file's pairs);
        default: "rigid" for paper-real, else "none".
      transform: a saved transform (path or :class:`Transform`) to apply instead of fitting.
      payload_kg: payload of every row (kg), stored as a column.
      drop_outliers: drop rows flagged by :func:`mad_outliers` (the fit is redone without them).
      outlier_k: MAD threshold.

    Returns:
      The dataset; ``meta`` holds the provenance and the report (transform, residual_mm,
      repeated_targets, outliers, dropped as line numbers).

    Example:
      >>> ds = read_external("real_33kg.csv", layout="paper-real")  # doctest: +SKIP
    """
    ds, _, _ = _load(
        src,
        layout=layout,
        columns=columns,
        units=units,
        header=header,
        delimiter=delimiter,
        paired=paired,
        register=register,
        transform=transform,
        payload_kg=payload_kg,
        drop_outliers=drop_outliers,
        outlier_k=outlier_k,
    )
    return ds


def import_file(
    src: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    save_transform_to: str | os.PathLike[str] | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Convert an external file into a cablecal dataset (CSV + sidecar, written atomically).

    Args:
      src: the external file.
      out: destination ``.csv`` (its sidecar ``.json`` is written beside it).
      save_transform_to: also write the transform used (fitted or applied) as JSON.
      **options: the keyword arguments of :func:`read_external`.

    Returns:
      The report: source, paired, rows_in, rows_out, units, layout, register, transform (dict
      or None), residual_mm and raw_error_mm (mean, max, rms, mae_axis), repeated_targets
      (groups of line numbers), outliers, dropped (line numbers), warnings, out, sidecar,
      transform_out.

    Raises:
      InputError: any bad input (named); nothing is written then.
    """
    dest = Path(out)
    if dest.suffix.lower() != ".csv":
        raise InputError(f"--out: {dest} must end in .csv (the sidecar is the .json beside it)")
    written = (dest.resolve(), dest.with_suffix(".json").resolve())
    for other in (src, options.get("paired"), options.get("transform")):
        if isinstance(other, str | os.PathLike) and Path(other).resolve() in written:
            raise InputError(f"--out: {dest} (or its sidecar) would overwrite the input {other}")
    if save_transform_to is not None and Path(save_transform_to).resolve() in written:
        raise InputError(f"--save-transform: {save_transform_to} clashes with --out {dest}")
    ds, report, T = _load(src, **options)
    if save_transform_to is not None and T is None:
        raise InputError("--save-transform: no transform to save; pass --register rigid|similarity")
    path = _write_dataset(dest, ds, ds.meta)
    report["out"] = str(path)
    report["sidecar"] = str(path.with_suffix(".json"))
    report["transform_out"] = None
    if save_transform_to is not None and T is not None:
        if report["register"] == "applied":
            prov = {"copied_from": ds.meta["transform_file"]}
        else:
            prov = {"fitted_on": report["source"], "fitted_on_sha256": ds.meta["source_sha256"]}
        report["transform_out"] = str(save_transform(save_transform_to, T, **prov))
    return report
