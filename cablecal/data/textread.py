"""Import of external measurement files (laser tracker exports, other CSVs, the paper's data).

Reads delimited text (comma, semicolon, tab or whitespace; auto-detected), maps its columns onto
the dataset columns, converts units (mm -> m) and frames (Unity Y-up -> robot z-up; tracker ->
robot by a fitted or saved transform, see :mod:`cablecal.data.registration`), and reports what it
found: repeated targets and outliers by line number. Nothing is silently changed: NaN or
non-numeric cells and values in the wrong units are refused with ``file:line``.

Presets (``layout``):

- ``paper-real``: no header, mm, ``measured_x,y,z, target_x,y,z``, measured in the tracker frame;
  registered ``rigid`` by default (a laser tracker is metric, so a fitted scale would be robot
  error taken away; pass ``register="similarity"`` to fit one anyway).
- ``paper-sim``: header ``c1,c2,c3,c4,x,y,z,tx,ty,tz``, metres, Unity Y-up frame, achieved then
  target; converted with ``(x, y, z)_robot = (z, -x, y)``; ``c1..c4`` kept as ``cable_1..4``.

The import workflow (registration, reports, writing) is in :mod:`cablecal.data.importing`.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
from pathlib import Path

import numpy as np

from cablecal.atomic import sha256_bytes
from cablecal.data.dataset import MAX_ABS_M, MEASURED_COLUMNS, TARGET_COLUMNS
from cablecal.errors import InputError

__all__ = [
    "LAYOUTS",
    "Layout",
    "TextTable",
    "read_text_table",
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
        unknown column, ragged row, non-numeric cell, NaN/inf, wrong units.
    """
    p = Path(src)
    s = str(src)
    if units not in UNITS:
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
    return TextTable(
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
