"""The rows of cells of an external file: delimited text, or one sheet of a workbook.

:func:`read_cells` gives the rows (1-based line or sheet row, cell texts) that
:func:`cablecal.data.textread.read_text_table` maps onto dataset columns: for text, blank lines
and ``#`` comments left out and the delimiter given or detected (tab, then semicolon, then
comma in the first row; else whitespace); for an ``.xlsx`` workbook (by its suffix), the cells
of :func:`cablecal.data.xlsxread.read_sheet`, which need no delimiter and no decimal mark.
"""

from __future__ import annotations

import dataclasses
import os

from cablecal.data.textcells import looks_numeric, read_text
from cablecal.data.xlsxread import Sheet, is_workbook, read_sheet
from cablecal.errors import InputError

__all__ = ["DELIMITERS", "Cells", "read_cells", "header_names"]

DELIMITERS = {"comma": ",", "semicolon": ";", "tab": "\t", "space": " "}


@dataclasses.dataclass(frozen=True)
class Cells:
    """The rows of a file as cells: (1-based line or sheet row, cell texts), comments and
    blank lines left out; ``delimiter`` None and ``sheet`` set for a workbook."""

    raw: bytes
    rows: list[tuple[int, list[str]]]
    delimiter: str | None
    sheet: Sheet | None = None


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


def _text_cells(src: str | os.PathLike[str], delimiter: str | None) -> Cells:
    raw, text = read_text(src, what="a text file")
    rows = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
    rows = [(i, ln) for i, ln in rows if not ln.lstrip().startswith("#")]
    if not rows:
        raise InputError(f"{src}: empty file")
    delim = _delimiter(rows[0][1], delimiter)
    return Cells(raw, [(i, _split(ln, delim)) for i, ln in rows], delim)


def read_cells(
    src: str | os.PathLike[str], delimiter: str | None, decimal: str | None, sheet: str | None
) -> Cells:
    """The cells of a text file, or of one sheet of an ``.xlsx`` workbook (by its suffix)."""
    if not is_workbook(src):
        if sheet is not None:
            raise InputError(f"{src} is no .xlsx workbook, so it has no sheets", param="sheet")
        return _text_cells(src, delimiter)
    if delimiter is not None:
        raise InputError(f"{src} is a workbook: its cells need no delimiter", param="delimiter")
    if decimal is not None:
        raise InputError(
            f"{src} is a workbook: it stores numbers, with no decimal mark", param="decimal"
        )
    book = read_sheet(src, sheet)
    return Cells(book.raw, book.rows, None, book)


def header_names(
    src: str | os.PathLike[str], delimiter: str | None = None, sheet: str | None = None
) -> list[str] | None:
    """The lower-case cells of a file's header row (first non-comment line, or row of a
    workbook's sheet), or None when that row holds a number (no header) or the file cannot be
    read (its reader says why)."""
    try:
        first = read_cells(src, delimiter, None, sheet).rows[0][1]
    except InputError:
        return None
    return None if any(looks_numeric(c) for c in first) else [c.lower() for c in first]
