"""Reading one sheet of an ``.xlsx`` workbook into the rows of cells an import reads.

openpyxl is an optional extra (``pip install cablecal[xlsx]``), imported when a workbook is
read. Numbers are taken as stored (no decimal mark to choose): each numeric cell becomes the
text of its float (``repr``, which reads back to the same number). The sheet's rows are numbered
as the spreadsheet numbers them; empty rows and rows whose first cell starts with ``#`` are
skipped, as blank lines and comments of a text file. :meth:`Sheet.check` refuses, naming the
cell (``B3``), a merged cell in the table, and in a column that is read an empty cell, a value
that is no number (text, a date, TRUE/FALSE) or a cell beyond the header's last column.
"""

from __future__ import annotations

import dataclasses
import datetime
import io
import os
import zipfile
from pathlib import Path

from cablecal.data.dataset import WORKBOOK_SUFFIXES
from cablecal.errors import InputError

__all__ = ["Sheet", "is_workbook", "read_sheet"]


def is_workbook(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names an ``.xlsx`` (or ``.xlsm``) workbook, by its suffix."""
    return Path(path).suffix.lower() in WORKBOOK_SUFFIXES


def _letter(col: int) -> str:
    """The spreadsheet name of 0-based column ``col`` (0 -> A, 26 -> AA)."""
    name = ""
    col += 1
    while col:
        col, r = divmod(col - 1, 26)
        name = chr(65 + r) + name
    return name


@dataclasses.dataclass(frozen=True)
class Sheet:
    """The cells of one sheet, as text.

    Attributes:
      src: the file as given.  name: the sheet's name.  raw: the file's bytes.
      rows: (1-based sheet row, cell texts) of every row that is not empty or a comment, each
        as wide as the first of them (the header, or the first data row).
      odd: {(sheet row, 0-based column): what the cell holds} for every cell that is not a
        number: "empty", "merged (A1:B1)", "text 'x'", "a date or time", "TRUE", or "beyond
        the last column" (a value right of the first row's last cell).
    """

    src: str
    name: str
    raw: bytes
    rows: list[tuple[int, list[str]]]
    odd: dict[tuple[int, int], str]

    def cell(self, row: int, col: int) -> str:
        """``B3``: the name of a cell (1-based sheet row, 0-based column)."""
        return f"{_letter(col)}{row}"

    def check(self, header_row: int | None, numeric: list[int], labels: list[int]) -> None:
        """Refuse the first odd cell of the table: merged cells anywhere in it (the header
        row included), cells beyond the last column, and in the ``numeric`` columns every
        non-number, in the ``labels`` columns (station) every cell that is no text or number.

        Raises:
          InputError: naming the file, sheet and cell.
        """
        table = {row for row, _ in self.rows}
        for (r, j), what in sorted(self.odd.items()):
            if r not in table:
                continue
            merged = what.startswith(("merged", "beyond"))
            data = r != header_row
            bad_number = data and j in numeric
            bad_label = data and j in labels and not what.startswith("text")
            if merged or bad_number or bad_label:
                raise InputError(
                    f"{self.src}: sheet {self.name!r}: cell {self.cell(r, j)}: {what}"
                    + ("; expected a number" if bad_number and not merged else "")
                )


def _openpyxl(src: str):
    try:
        import openpyxl
    except ImportError:
        raise InputError(
            f"{src}: reading .xlsx needs openpyxl: pip install cablecal[xlsx]"
        ) from None
    return openpyxl


def _pick(book, sheet: str | None, src: str):
    """The sheet named ``sheet``, else the ``sheet``-th (1-based), else the first."""
    names = book.sheetnames
    if sheet is None:
        return book[names[0]]
    if sheet in names:
        return book[sheet]
    if sheet.strip().isdigit() and 1 <= int(sheet) <= len(names):
        return book[names[int(sheet) - 1]]
    raise InputError(
        f"{src}: no sheet {sheet!r}; the sheets are {', '.join(map(repr, names))} "
        f"(or 1..{len(names)})",
        param="sheet",
    )


def _text(v: object) -> tuple[str, str | None]:
    """A cell's text and, when it is no number, what it holds."""
    if v is None or (isinstance(v, str) and not v.strip()):
        return "", "empty"
    if isinstance(v, bool):
        return str(v).upper(), str(v).upper()
    if isinstance(v, int):
        return str(v), None
    if isinstance(v, float):
        return repr(v), None
    if isinstance(v, datetime.date | datetime.time | datetime.timedelta):
        return str(v), "a date or time"
    s = str(v).strip()
    return s, f"text {s!r}"


def _load(path: str | os.PathLike[str]):
    src, p = str(path), Path(path)
    if not p.exists():
        raise InputError(f"{src}: file not found")
    if p.is_dir():
        raise InputError(f"{src}: is a directory, expected an .xlsx workbook")
    openpyxl = _openpyxl(src)
    raw = p.read_bytes()
    try:  # not read-only: only a full load knows the merged cells
        return raw, openpyxl.load_workbook(io.BytesIO(raw), data_only=True)
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, TypeError) as exc:
        raise InputError(f"{src}: not a readable .xlsx workbook ({exc})") from None


def read_sheet(path: str | os.PathLike[str], sheet: str | None = None) -> Sheet:
    """The cells of one sheet of a workbook.

    Args:
      path: the ``.xlsx`` file.
      sheet: a sheet's name or 1-based position; None: the first.

    Returns:
      The sheet (see :class:`Sheet`; formulas give their stored values).

    Raises:
      InputError: missing file, directory, no workbook, no openpyxl (saying how to install
        it), an unknown sheet (``param="sheet"``), a sheet without rows.
    """
    src = str(path)
    raw, book = _load(path)
    ws = _pick(book, sheet, src)
    odd: dict[tuple[int, int], str] = {}
    for rng in ws.merged_cells.ranges:
        for r in range(rng.min_row, rng.max_row + 1):
            for c in range(rng.min_col - 1, rng.max_col):
                odd[(r, c)] = f"merged ({rng.coord})"
    merged_rows = {r for r, _ in odd}
    rows: list[tuple[int, list[str]]] = []
    width = head = 0
    for r, values in enumerate(ws.iter_rows(min_row=1, min_col=1, values_only=True), start=1):
        texts = [_text(v) for v in values]
        if all(what == "empty" for _, what in texts) and r not in merged_rows:
            continue
        if texts and texts[0][0].startswith("#"):
            continue
        if not rows:  # the first row sets the width: up to its last cell that holds a value
            filled = [j + 1 for j, (_, what) in enumerate(texts) if what != "empty"]
            width, head = max(filled, default=len(texts)), r
        for j, (_, what) in enumerate(texts):
            if what is not None and (r, j) not in odd:
                odd[(r, j)] = what
            if j >= width and what != "empty":
                odd[(r, j)] = f"beyond the last column {_letter(width - 1)} of row {head}"
        rows.append((r, [t for t, _ in texts[:width]] + [""] * (width - len(texts))))
    if not rows:
        raise InputError(f"{src}: sheet {ws.title!r} is empty")
    return Sheet(src, ws.title, raw, rows, odd)
