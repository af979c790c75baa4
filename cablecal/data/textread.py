"""Reading external measurement files (laser tracker exports, other CSVs, the paper's data).

:func:`read_text_table` reads delimited text (comma, semicolon, tab or whitespace; auto-detected)
into a :class:`TextTable`: it maps the source columns onto the dataset columns and converts units
(mm -> m). Nothing is silently changed: NaN or non-numeric cells and values in the wrong units are
refused with ``file:line`` (cells are parsed by :mod:`cablecal.data.textcells`, as for datasets).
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
from cablecal.data.textcells import check_positive, largest_abs, numeric_rows, read_text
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
DELIMITERS = {"comma": ",", "semicolon": ";", "tab": "\t", "space": " "}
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
                f"unknown {given!r}; use one of , ; tab space (or comma, semicolon)",
                param="delimiter",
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


def header_names(src: str | os.PathLike[str], delimiter: str | None = None) -> list[str] | None:
    """The lower-case cells of a file's header row (first non-comment line), or None when that
    row holds a number (no header) or the file cannot be read (its reader says why)."""
    try:
        _, text = read_text(src, what="a text file")
    except InputError:
        return None
    first = next(
        (ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")), None
    )
    if first is None:
        return None
    cells = _split(first, _delimiter(first, delimiter))
    return None if any(_is_float(c) for c in cells) else [c.lower() for c in cells]


def paired_columns(
    paired: str | os.PathLike[str], missing: list[str], delimiter: str | None
) -> list[str]:
    """The column map of a file of a paired import: the ``missing`` coordinates in order, or,
    when its header has a ``station`` column, its header's names (the coordinates and the
    station)."""
    names = header_names(paired, delimiter)
    if not names or "station" not in names:
        return missing
    return [n if n in (*missing, "station") else "skip" for n in names]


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
        if n not in known and not re.fullmatch(r"cable_[1-9][0-9]*", n):
            hint = difflib.get_close_matches(n, known, n=1)
            extra = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise refuse(f"unknown column '{n}'{extra}; use {', '.join(known)}, cable_N or skip")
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
    names = [n if n in known or re.fullmatch(r"cable_\d+", n) else "skip" for n in names]
    _check_columns(names, f"{src}:{line}: header")
    return names


def read_text_table(
    src: str | os.PathLike[str],
    *,
    columns: list[str] | None = None,
    units: str = "m",
    header: bool | None = None,
    delimiter: str | None = None,
    expect_header: tuple[str, ...] = (),
) -> TextTable:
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
        unknown column, ragged row, non-numeric cell, NaN/inf, wrong units. Bad arguments
        are named in ``param`` (``units``, ``delimiter``, ``columns``).
    """
    s = str(src)
    if units not in UNITS:
        raise InputError(f"expected m or mm, got {units!r}", param="units")
    raw, text = read_text(src, what="a text file")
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
    names = _column_names(s, rows[0][0], first, has_header, columns)
    data = rows[1:] if has_header else rows
    if not data:
        raise InputError(f"{s}: header only, no data rows")
    used = [(j, n) for j, n in enumerate(names) if n not in (*SKIP, "station")]
    cells = [(line, _split(ln, delim)) for line, ln in data]
    values = numeric_rows(
        s,
        cells,
        [(j, f"{j + 1} ({n})") for j, n in used],
        width=len(names),
        note=f" ({delim} separated)",
    )
    lines = np.array([i for i, _ in data], dtype=np.int64)
    factor = 1e-3 if units == "mm" else 1.0
    cols: dict[str, np.ndarray] = {}
    for k, (_, n) in enumerate(used):
        cols[n] = values[:, k] if n == "payload_kg" else values[:, k] * factor
    _check_units(s, cols, lines, units)
    if "station" in names:  # labels, not numbers: kept as text
        j = names.index("station")
        cols["station"] = check_stations(s, [c[j] for _, c in cells], lines)
    return TextTable(
        s, sha256_bytes(raw), cols, lines, delim, has_header, tuple(n or "skip" for n in names)
    )


def _check_units(src: str, cols: dict[str, np.ndarray], lines: np.ndarray, units: str) -> None:
    lengths = {n: v for n, v in cols.items() if n != "payload_kg"}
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
