"""Numeric text tables with errors that name file, line and column (both CSV readers use it).

:func:`cablecal.data.dataset.read_dataset` (the dataset format) and
:func:`cablecal.data.textread.read_text_table` (external files) differ in how they split a line
into cells and how they name a column; the file checks, the parsing of cells into finite numbers
and the checks on the values read are these.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cablecal.errors import InputError

__all__ = [
    "read_text",
    "read_csv_rows",
    "data_rows",
    "looks_numeric",
    "parse_number",
    "numeric_rows",
    "largest_abs",
    "check_positive",
]
_NUMBER_LIKE = re.compile(r"[+-]?(\d[\d.,]*|[.,]\d+)([eE][+-]?\d+)?")


def read_text(path: str | os.PathLike[str], *, what: str) -> tuple[bytes, str]:
    """The bytes and the UTF-8 text (BOM dropped) of a file that must be text.

    Args:
      path: the file; errors name it as ``str(path)``.
      what: what was expected, for the messages (e.g. ``"a CSV file"``).

    Raises:
      InputError: missing file, directory, NUL bytes, not UTF-8.
    """
    src, p = str(path), Path(path)
    if not p.exists():
        raise InputError(f"{src}: file not found")
    if p.is_dir():
        raise InputError(f"{src}: is a directory, expected {what}")
    raw = p.read_bytes()
    if b"\x00" in raw:
        raise InputError(f"{src}: binary data (NUL bytes), expected {what}")
    try:
        return raw, raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{src}: not UTF-8 text (byte {exc.start})") from None


def read_csv_rows(path: str | os.PathLike[str]) -> tuple[bytes, str, list[list[str]], list[str]]:
    """``(raw bytes, text, rows, header)`` of a CSV file: :func:`read_text`, parsed by
    :mod:`csv`; ``header`` is the first row with its cells stripped.

    Raises:
      InputError: as :func:`read_text`, an empty file, or text the csv module cannot read.
    """
    src = str(path)
    raw, text = read_text(path, what="a CSV file")
    if not text.strip():
        raise InputError(f"{src}: empty file")
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise InputError(f"{src}: not a readable CSV: {exc}") from None
    return raw, text, rows, [h.strip() for h in rows[0]]


def data_rows(src: str, rows: list[list[str]]) -> list[tuple[int, list[str]]]:
    """``(line number, cells)`` of the rows after the header that are not blank.

    Raises:
      InputError: no such row (header only).
    """
    data = [(i, row) for i, row in enumerate(rows[1:], start=2) if any(c.strip() for c in row)]
    if not data:
        raise InputError(f"{src}: header only, no data rows")
    return data


def looks_numeric(cell: str) -> bool:
    """Whether ``cell`` is a number, or one written with a decimal comma or thousands
    separators (``0,82``, ``1.234,5``): a row of such cells is data, not a header."""
    c = cell.strip()
    if _NUMBER_LIKE.fullmatch(c):
        return True
    try:
        float(c)
    except ValueError:
        return False
    return True


def parse_number(src: str, line: int, column: str, cell: str) -> float:
    """``cell`` as a finite float; ``column`` is how errors name it (``'target_z'``, ``3 (x)``)."""
    try:
        v = float(cell)
    except ValueError:
        raise InputError(f"{src}:{line}: column {column}: not a number: {cell.strip()!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{src}:{line}: column {column}: value is {cell.strip()} (NaN/inf)")
    return v


def numeric_rows(
    src: str,
    rows: Sequence[tuple[int, list[str]]],
    picks: Sequence[tuple[int, str]],
    *,
    width: int,
    exact: bool = True,
    note: str = "",
) -> np.ndarray:
    """The numbers of the picked cells of every row.

    Args:
      src: the file, for the messages.
      rows: (1-based line, cells) per data row.
      picks: (cell index, column label for :func:`parse_number`) per output column.
      width: the number of cells a row must have (at least, when not ``exact``).
      exact: refuse rows with more cells than ``width`` too.
      note: said after "expected N columns" (e.g. ``" (comma separated)"``).

    Returns:
      (len(rows), len(picks)) floats.
    """
    values = np.empty((len(rows), len(picks)))
    for r, (line, cells) in enumerate(rows):
        if len(cells) < width or (exact and len(cells) != width):
            raise InputError(f"{src}:{line}: expected {width} columns{note}, found {len(cells)}")
        for k, (j, label) in enumerate(picks):
            values[r, k] = parse_number(src, line, label, cells[j])
    return values


def largest_abs(cols: dict[str, np.ndarray]) -> tuple[int, str, float]:
    """Row index, column name and size of the largest ``|value|`` of equal-length columns."""
    stack = np.abs(np.stack(list(cols.values()), axis=1))
    row, col = np.unravel_index(int(np.argmax(stack)), stack.shape)
    return int(row), list(cols)[col], float(stack[row, col])


def check_positive(src: str, name: str, values: np.ndarray, lines: np.ndarray) -> None:
    """Refuse the first value <= 0 of column ``name``, naming its line."""
    bad = np.flatnonzero(np.asarray(values) <= 0)
    if len(bad):
        row = int(bad[0])
        raise InputError(f"{src}:{lines[row]}: column '{name}': must be > 0, got {values[row]:g}")
