"""Import of external measurement files (laser tracker exports, other CSVs, the paper's data).

Reads delimited text (comma, semicolon, tab or whitespace; auto-detected), maps its columns onto
the dataset columns, converts units (mm -> m) and frames (Unity Y-up -> robot z-up; tracker ->
robot by a fitted or saved transform, see :mod:`cablecal.registration`), and reports what it
found: repeated targets and outliers by line number. Nothing is silently changed: NaN or
non-numeric cells and values in the wrong units are refused with ``file:line``.

Presets (``layout``):

- ``paper-real``: no header, mm, ``measured_x,y,z, target_x,y,z``, measured in the tracker frame;
  registered ``rigid`` by default (a laser tracker is metric, so a fitted scale would be robot
  error taken away; pass ``register="similarity"`` to fit one anyway).
- ``paper-sim``: header ``c1,c2,c3,c4,x,y,z,tx,ty,tz``, metres, Unity Y-up frame, achieved then
  target; converted with ``(x, y, z)_robot = (z, -x, y)``; ``c1..c4`` kept as ``cable_1..4``.

Line numbers in reports are 1-based lines of the source file (for paired files, of ``src``).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import sha256_bytes
from .dataset import MAX_ABS_M, MEASURED_COLUMNS, TARGET_COLUMNS, Dataset, repeated_targets
from .dataset import make_meta as _make_meta
from .dataset import write_dataset as _write_dataset
from .errors import InputError
from .registration import (
    Transform,
    apply_transform,
    load_transform,
    residuals_mm,
    save_transform,
    transform_to_dict,
)
from .registration import register as fit_transform

__all__ = [
    "LAYOUTS",
    "Layout",
    "Table",
    "read_table",
    "read_external",
    "import_file",
    "mad_outliers",
    "DELIMITERS",
]

REQUIRED = (*MEASURED_COLUMNS, *TARGET_COLUMNS)
SKIP = ("skip", "")
DELIMITERS = {"comma": ",", "semicolon": ";", "tab": "\t", "space": " "}
MIN_MM_MAX_M = 0.02
"""With --units mm, a file whose largest |coordinate| is below this (m) is taken for metres."""
OUTLIER_K = 5.0


@dataclasses.dataclass(frozen=True)
class Layout:
    """A preset: column map, units, header, default registration and frame conversion."""

    columns: tuple[str, ...]
    units: str
    header: bool
    register: str
    frame: str  # "tracker", "robot" or "unity"
    expect_header: tuple[str, ...] = ()


LAYOUTS = {
    "paper-real": Layout((*MEASURED_COLUMNS, *TARGET_COLUMNS), "mm", False, "rigid", "tracker"),
    "paper-sim": Layout(
        ("cable_1", "cable_2", "cable_3", "cable_4", *MEASURED_COLUMNS, *TARGET_COLUMNS),
        "m",
        True,
        "none",
        "unity",
        ("c1", "c2", "c3", "c4", "x", "y", "z", "tx", "ty", "tz"),
    ),
}


@dataclasses.dataclass(frozen=True)
class Table:
    """Numeric columns of one external file, converted to metres.

    Attributes:
      src: the file path as given.
      sha256: hash of its bytes.
      columns: {dataset column: (N,) values (m; payload_kg in kg)}.
      lines: (N,) 1-based source line of each data row.
      delimiter: the delimiter name used ("comma", "semicolon", "tab", "space").
      header: whether the first row was a header.
      column_map: the name given to each source column ("skip" for ignored ones).
    """

    src: str
    sha256: str
    columns: dict[str, np.ndarray]
    lines: np.ndarray
    delimiter: str
    header: bool
    column_map: tuple[str, ...]


def _is_float(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _delimiter(first: str, given: str | None) -> str:
    if given is not None:
        name = {",": "comma", ";": "semicolon", "\t": "tab", " ": "space", "\\t": "tab"}.get(
            given, given
        )
        if name not in DELIMITERS:
            raise InputError(
                f"--delimiter: unknown {given!r}; use one of , ; tab space (or comma, semicolon)"
            )
        return name
    for name in ("tab", "semicolon", "comma"):
        if DELIMITERS[name] in first:
            return name
    return "space"


def _split(line: str, delim: str) -> list[str]:
    if delim == "space":
        return line.split()
    return [c.strip() for c in line.split(DELIMITERS[delim])]


def _check_columns(names: list[str], flag: str) -> None:
    known = [*REQUIRED, "payload_kg"]
    seen: set[str] = set()
    for n in names:
        if n in SKIP:
            continue
        if n not in known and not re.fullmatch(r"cable_[1-9][0-9]*", n):
            hint = difflib.get_close_matches(n, known, n=1)
            extra = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise InputError(
                f"{flag}: unknown column '{n}'{extra}; use {', '.join(known)}, cable_N or skip"
            )
        if n in seen:
            raise InputError(f"{flag}: column '{n}' given twice")
        seen.add(n)
    cables = sorted(int(n[6:]) for n in seen if n.startswith("cable_"))
    if cables != list(range(1, len(cables) + 1)):
        raise InputError(f"{flag}: cable columns must be cable_1..cable_n without gaps")


def read_table(
    src: str | os.PathLike[str],
    *,
    columns: list[str] | None = None,
    units: str = "m",
    header: bool | None = None,
    delimiter: str | None = None,
    expect_header: tuple[str, ...] = (),
) -> Table:
    """Read one delimited text file into metres (blank lines and ``#`` comments skipped).

    Args:
      src: the file.
      columns: dataset name of each source column, in order ("skip" or "" to ignore one).
        Default: the header's own names (unknown names ignored).
      units: "m" or "mm" (coordinates and cable lengths; payload_kg is always kg).
      header: whether the first row is a header; None: a header iff no cell of the first
        row is a number.
      delimiter: ",", ";", "tab", "space" (or names comma/semicolon); None: auto-detect.
      expect_header: refuse a header other than this one (presets).

    Returns:
      The table.

    Raises:
      InputError: naming file (and line, column): missing file, directory, empty, binary,
        unknown column, ragged row, non-numeric cell, NaN/inf, wrong units.
    """
    p = Path(src)
    s = str(src)
    if units not in ("m", "mm"):
        raise InputError(f"--units: expected m or mm, got {units!r}")
    if not p.exists():
        raise InputError(f"{s}: file not found")
    if p.is_dir():
        raise InputError(f"{s}: is a directory, expected a text file")
    raw = p.read_bytes()
    if b"\x00" in raw:
        raise InputError(f"{s}: binary data (NUL bytes), expected a text file")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{s}: not UTF-8 text (byte {exc.start})") from None
    rows = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
    rows = [(i, ln) for i, ln in rows if not ln.lstrip().startswith("#")]
    if not rows:
        raise InputError(f"{s}: empty file")
    delim = _delimiter(rows[0][1], delimiter)
    first = _split(rows[0][1], delim)
    has_header = not any(_is_float(c) for c in first) if header is None else header
    if expect_header and has_header and [c.lower() for c in first] != list(expect_header):
        raise InputError(
            f"{s}:{rows[0][0]}: header is {','.join(first)}; this layout expects "
            f"{','.join(expect_header)}"
        )
    if columns is None:
        if not has_header:
            raise InputError(
                f"{s}: no header row; give --columns (e.g. measured_x,measured_y,measured_z,"
                "target_x,target_y,target_z) or a --layout"
            )
        names = [c.lower() for c in first]
        known = {*REQUIRED, "payload_kg"}
        names = [n if n in known or re.fullmatch(r"cable_\d+", n) else "skip" for n in names]
        _check_columns(names, f"{s}:{rows[0][0]}: header")
    else:
        names = [c.strip().lower() for c in columns]
        _check_columns(names, "--columns")
    data = rows[1:] if has_header else rows
    if not data:
        raise InputError(f"{s}: header only, no data rows")
    ncol = len(names)
    used = [(j, n) for j, n in enumerate(names) if n not in SKIP]
    values = np.empty((len(data), len(used)))
    for r, (line_no, ln) in enumerate(data):
        cells = _split(ln, delim)
        if len(cells) != ncol:
            raise InputError(
                f"{s}:{line_no}: expected {ncol} columns ({delim} separated), found {len(cells)}"
            )
        for k, (j, n) in enumerate(used):
            try:
                v = float(cells[j])
            except ValueError:
                raise InputError(
                    f"{s}:{line_no}: column {j + 1} ({n}): not a number: {cells[j]!r}"
                ) from None
            if not math.isfinite(v):
                raise InputError(f"{s}:{line_no}: column {j + 1} ({n}): value is {cells[j]}")
            values[r, k] = v
    lines = np.array([i for i, _ in data], dtype=np.int64)
    factor = 1e-3 if units == "mm" else 1.0
    cols: dict[str, np.ndarray] = {}
    for k, (_, n) in enumerate(used):
        cols[n] = values[:, k] if n == "payload_kg" else values[:, k] * factor
    _check_units(s, cols, lines, units)
    return Table(
        s, sha256_bytes(raw), cols, lines, delim, has_header, tuple(n or "skip" for n in names)
    )


def _check_units(src: str, cols: dict[str, np.ndarray], lines: np.ndarray, units: str) -> None:
    lengths = {n: v for n, v in cols.items() if n != "payload_kg"}
    if not lengths:
        return
    stack = np.abs(np.stack(list(lengths.values()), axis=1))
    row, col = np.unravel_index(int(np.argmax(stack)), stack.shape)
    vmax, name = float(stack[row, col]), list(lengths)[col]
    if units == "m" and vmax > MAX_ABS_M:
        raise InputError(
            f"{src}:{lines[row]}: column '{name}': {vmax:g} is too large for metres; "
            "the file looks like millimetres: pass --units mm"
        )
    if units == "mm" and vmax < MIN_MM_MAX_M:
        raise InputError(
            f"{src}:{lines[row]}: largest value is {vmax * 1e3:g} with --units mm "
            f"(< {MIN_MM_MAX_M * 1e3:g} mm in the whole file): the file looks like metres "
            "already: drop --units mm (or pass --units m)"
        )
    if "payload_kg" in cols and np.any(cols["payload_kg"] <= 0):
        row = int(np.argmax(cols["payload_kg"] <= 0))
        raise InputError(f"{src}:{lines[row]}: column 'payload_kg': must be > 0")


def mad_outliers(err_m: np.ndarray, *, k: float = OUTLIER_K) -> np.ndarray:
    """Row indices whose error magnitude is far above the rest (robust MAD rule).

    A row is an outlier when ``|e| > median + k * 1.4826 * MAD`` of ``|e|`` (one-sided: only
    large errors). The MAD is floored at 1 µm so that identical errors flag nothing.

    Args:
      err_m: (N, 3) errors target - measured (m), after registration.
      k: threshold in robust standard deviations.

    Returns:
      (M,) sorted 0-based indices.
    """
    e = np.linalg.norm(np.asarray(err_m), axis=1)
    med = float(np.median(e))
    sigma = max(1.4826 * float(np.median(np.abs(e - med))), 1e-6)
    return np.flatnonzero(e > med + k * sigma)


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
    tab = read_table(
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
        ptab = read_table(paired, columns=missing, units=units, header=header, delimiter=delimiter)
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
