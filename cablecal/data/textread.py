"""Reading external measurement files (laser tracker exports, other CSVs, the paper's data).

:func:`read_text_table` reads delimited text (comma, semicolon, tab or whitespace; auto-detected)
or a sheet of an ``.xlsx`` workbook (:mod:`cablecal.data.textgrid`) into a :class:`TextTable`: it
maps the source columns onto the dataset columns, reads a decimal comma
(:mod:`cablecal.data.decimalmark`) and converts units (mm -> m). Nothing is silently changed:
NaN or non-numeric cells, thousands separators, merged or empty cells of a workbook and values in
the wrong units are refused with ``file:line`` or the cell (cells are parsed by
:mod:`cablecal.data.textcells`, as for datasets). Pose columns (orientations, reflectors;
:mod:`cablecal.data.importpose`) are mapped like the others; angles are never converted.
:func:`mad_outliers` is the outlier rule of the import reports.

Presets (:data:`LAYOUTS`, the ``layout`` of an import):

- ``paper-real``: no header, mm, ``measured_x,y,z, target_x,y,z``, measured in the tracker frame;
  registered ``rigid`` by default (a laser tracker is metric, so a fitted scale would be robot
  error taken away; ``register="similarity"`` fits one anyway).
- ``paper-sim``: header ``c1,c2,c3,c4,x,y,z,tx,ty,tz``, metres, Unity Y-up frame, achieved then
  target; the import converts it with ``(x, y, z)_robot = (z, -x, y)``; ``c1..c4`` are kept as
  ``cable_1..4``.

The import workflow (frame conversion, registration with :mod:`cablecal.data.registration`,
reports of repeated targets and outliers by line, writing) is in :mod:`cablecal.data.importing`.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import re

import numpy as np

from cablecal.atomic import sha256_bytes
from cablecal.data.dataset import MAX_ABS_M, MEASURED_COLUMNS, TARGET_COLUMNS, check_stations
from cablecal.data.decimalmark import decimal_mark, to_point
from cablecal.data.importpose import ANGLE_COLUMNS, is_pose_column
from cablecal.data.textcells import check_positive, largest_abs, looks_numeric, numeric_rows
from cablecal.data.textgrid import DELIMITERS, Cells, header_names, read_cells
from cablecal.errors import InputError

__all__ = [
    "LAYOUTS",
    "Layout",
    "TextTable",
    "read_text_table",
    "mad_outliers",
    "DELIMITERS",
    "header_names",
    "paired_columns",
    "same_stations",
]

REQUIRED = (*MEASURED_COLUMNS, *TARGET_COLUMNS)
SKIP = ("skip", "")
MIN_MM_MAX_M = 0.02
"""With units "mm", a file whose largest |coordinate| is below this (m) is taken for metres."""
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


UNITS = ("m", "mm")
"""Length units of external files."""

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
class TextTable:
    """Numeric columns of one external file, converted to metres.

    Attributes:
      src: the file path as given.
      sha256: hash of its bytes.
      columns: {dataset column: (N,) values (m; payload_kg in kg; station: labels)}.
      lines: (N,) 1-based source line of each data row.
      delimiter: the delimiter name used ("comma", "semicolon", "tab", "space"); None for
        a workbook.
      header: whether the first row was a header.
      column_map: the name given to each source column ("skip" for ignored ones).
      decimal: the decimal mark read ("." or ","; "." for a workbook).
      sheet: the sheet read of a workbook, else None.
    """

    src: str
    sha256: str
    columns: dict[str, np.ndarray]
    lines: np.ndarray
    delimiter: str | None
    header: bool
    column_map: tuple[str, ...]
    decimal: str = "."
    sheet: str | None = None


def paired_columns(
    paired: str | os.PathLike[str],
    missing: list[str],
    delimiter: str | None,
    sheet: str | None = None,
) -> list[str]:
    """The column map of a file of a paired import: the ``missing`` coordinates in order, or,
    when its header has a ``station`` or a pose column, its header's names (the coordinates, the
    station and the pose columns)."""
    names = header_names(paired, delimiter, sheet)
    if not names or not any(n == "station" or is_pose_column(n) for n in names):
        return missing
    return [n if n in (*missing, "station") or is_pose_column(n) else "skip" for n in names]


def same_stations(tab: TextTable, ptab: TextTable) -> None:
    """Refuse a paired import whose two files give a row two different stations."""
    a, b = tab.columns.get("station"), ptab.columns.get("station")
    if a is None or b is None:
        return
    bad = np.flatnonzero(a != b)
    if len(bad):
        i = int(bad[0])
        here, there = f"{tab.src}:{tab.lines[i]}", f"{ptab.src}:{ptab.lines[i]}"
        raise InputError(
            f"{here}: station {str(a[i])!r}, but {there} of the same row says {str(b[i])!r} "
            f"({len(bad)} rows differ); a row has one station",
            param="paired",
        )


def _check_columns(names: list[str], where: str | None) -> None:
    """Refuse unknown, repeated or gappy names: of the header at ``where``, or of ``columns``."""

    def refuse(message: str) -> InputError:
        if where is None:
            return InputError(message, param="columns")
        return InputError(f"{where}: {message}")

    known = [*REQUIRED, "payload_kg", "station"]
    seen: set[str] = set()
    for n in names:
        if n in SKIP:
            continue
        if n not in known and not re.fullmatch(r"cable_[1-9][0-9]*", n) and not is_pose_column(n):
            hint = difflib.get_close_matches(n, [*known, *sorted(ANGLE_COLUMNS)], n=1)
            extra = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise refuse(
                f"unknown column '{n}'{extra}; use {', '.join(known)}, cable_N, the pose "
                "columns (measured_rx.., measured_q1..q4, reflectorJ_x..) or skip"
            )
        if n in seen:
            raise refuse(f"column '{n}' given twice")
        seen.add(n)
    cables = sorted(int(n[6:]) for n in seen if n.startswith("cable_"))
    if cables != list(range(1, len(cables) + 1)):
        raise refuse("cable columns must be cable_1..cable_n without gaps")


def _column_names(
    src: str, line: int, first: list[str], has_header: bool, columns: list[str] | None
) -> list[str]:
    """The dataset name of each source column: ``columns``, else the header's known names."""
    if columns is not None:
        names = [c.strip().lower() for c in columns]
        _check_columns(names, None)
        return names
    if not has_header:
        raise InputError(
            f"{src}: no header row; give columns (e.g. measured_x,measured_y,measured_z,"
            "target_x,target_y,target_z) or a layout",
            param="columns",
        )
    known = {*REQUIRED, "payload_kg", "station"}
    names = [c.lower() for c in first]
    names = [
        n if n in known or re.fullmatch(r"cable_\d+", n) or is_pose_column(n) else "skip"
        for n in names
    ]
    _check_columns(names, f"{src}:{line}: header")
    return names


def _numbers(
    src: str,
    grid: Cells,
    data: list[tuple[int, list[str]]],
    used: list[tuple[int, str]],
    *,
    width: int,
    decimal: str | None,
) -> tuple[np.ndarray, str]:
    """The (rows, used columns) numbers of ``data`` and the decimal mark they were read with."""
    labels = [(j, f"{j + 1} ({n})") for j, n in used]
    if grid.sheet is not None:  # numbers as stored; the sheet refused its odd cells
        note = f" (sheet {grid.sheet.name!r})"
        return numeric_rows(src, data, labels, width=width, note=note), "."
    assert grid.delimiter is not None
    cells = ((line, label, c[j]) for line, c in data for j, label in labels if j < len(c))
    mark = decimal_mark(src, cells, delimiter=grid.delimiter, given=decimal)
    if mark != ".":
        picked = {j for j, _ in used}
        data = [
            (line, [to_point(x, mark) if j in picked else x for j, x in enumerate(c)])
            for line, c in data
        ]
    note = f" ({grid.delimiter} separated)"
    return numeric_rows(src, data, labels, width=width, note=note), mark


def read_text_table(
    src: str | os.PathLike[str],
    *,
    columns: list[str] | None = None,
    units: str = "m",
    header: bool | None = None,
    delimiter: str | None = None,
    expect_header: tuple[str, ...] = (),
    decimal: str | None = None,
    sheet: str | None = None,
) -> TextTable:
    """Read one delimited text file, or one sheet of an ``.xlsx`` workbook, into metres (blank
    lines and ``#`` comments skipped).

    Args:
      src: the file (a workbook by its suffix, ``.xlsx`` or ``.xlsm``).
      columns: dataset name of each source column, in order ("skip" or "" to ignore one).
        Default: the header's own names (unknown names ignored).
      units: "m" or "mm" (coordinates and cable lengths; payload_kg is always kg).
      header: whether the first row is a header; None: a header iff no cell of the first
        row is a number.
      delimiter: ",", ";", "tab", "space" (or names comma/semicolon); None: auto-detect.
      expect_header: refuse a header other than this one (presets).
      decimal: the decimal mark of a text file, "." or ","; None: detect
        (:mod:`cablecal.data.decimalmark`).
      sheet: a workbook's sheet, by name or 1-based position; None: the first.

    Returns:
      The table.

    Raises:
      InputError: naming file (and line, column, or a workbook's cell): missing file,
        directory, empty, binary, unknown column, ragged row, non-numeric cell, NaN/inf,
        wrong units, thousands separators, merged or empty cells. Bad arguments are named in
        ``param`` (``units``, ``delimiter``, ``columns``, ``decimal``, ``sheet``).
    """
    s = str(src)
    if units not in UNITS:
        raise InputError(f"expected m or mm, got {units!r}", param="units")
    grid = read_cells(src, delimiter, decimal, sheet)
    first_line, first = grid.rows[0]
    has_header = not any(looks_numeric(c) for c in first) if header is None else header
    if expect_header and has_header and [c.lower() for c in first] != list(expect_header):
        raise InputError(
            f"{s}:{first_line}: header is {','.join(first)}; this layout expects "
            f"{','.join(expect_header)}"
        )
    names = _column_names(s, first_line, first, has_header, columns)
    data = grid.rows[1:] if has_header else grid.rows
    if not data:
        raise InputError(f"{s}: header only, no data rows")
    used = [(j, n) for j, n in enumerate(names) if n not in (*SKIP, "station")]
    if grid.sheet is not None:
        station = [names.index("station")] if "station" in names else []
        grid.sheet.check(first_line if has_header else None, [j for j, _ in used], station)
    values, mark = _numbers(s, grid, data, used, width=len(names), decimal=decimal)
    lines = np.array([i for i, _ in data], dtype=np.int64)
    factor = 1e-3 if units == "mm" else 1.0
    cols: dict[str, np.ndarray] = {}
    for k, (_, n) in enumerate(used):
        cols[n] = values[:, k] if n == "payload_kg" or n in ANGLE_COLUMNS else values[:, k] * factor
    _check_units(s, cols, lines, units)
    if "station" in names:  # labels, not numbers: kept as text
        j = names.index("station")
        cols["station"] = check_stations(s, [c[j] for _, c in data], lines)
    column_map = tuple(n or "skip" for n in names)
    return TextTable(
        s,
        sha256_bytes(grid.raw),
        cols,
        lines,
        grid.delimiter,
        has_header,
        column_map,
        mark,
        grid.sheet.name if grid.sheet is not None else None,
    )


def _check_units(src: str, cols: dict[str, np.ndarray], lines: np.ndarray, units: str) -> None:
    lengths = {n: v for n, v in cols.items() if n != "payload_kg" and n not in ANGLE_COLUMNS}
    if lengths:
        row, name, vmax = largest_abs(lengths)
        if units == "m" and vmax > MAX_ABS_M:
            raise InputError(
                f"{src}:{lines[row]}: column '{name}': {vmax:g} is too large for metres; "
                "the file looks like millimetres: pass mm",
                param="units",
            )
        if units == "mm" and vmax < MIN_MM_MAX_M:
            raise InputError(
                f"{src}:{lines[row]}: largest value is {vmax * 1e3:g} with units mm "
                f"(< {MIN_MM_MAX_M * 1e3:g} mm in the whole file): the file looks like metres "
                "already: pass m",
                param="units",
            )
    if "payload_kg" in cols:
        check_positive(src, "payload_kg", cols["payload_kg"], lines)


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
