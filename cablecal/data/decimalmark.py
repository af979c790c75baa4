"""The decimal mark of a text file's numbers: ``.`` or ``,``, given or detected, never guessed.

Spreadsheets saved in a German or Russian locale write ``0,821770`` between ``;`` fields.
:func:`decimal_mark` decides the mark of the numeric cells an import reads:

- given (``"."`` or ``","``): every cell must agree (a ``,`` in a ``.`` file, or a ``.`` in a
  ``,`` file, is refused naming the cell), and a decimal comma needs a delimiter other than
  ``,``;
- detected (None): ``.`` for a comma-separated file (a cell cannot hold a comma there); else
  ``,`` where some cell has a comma and none a point, ``.`` otherwise. A file with both, or
  whose every comma is followed by exactly three digits (``1,234``: a decimal comma or a
  thousands separator), is refused as ambiguous, naming the argument (``decimal``).

Thousands separators (``1.234,5``, ``1,234.5``, ``1.234.567``) are refused, never guessed.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from cablecal.errors import InputError

__all__ = ["DECIMALS", "decimal_mark", "to_point"]

DECIMALS = (".", ",")
"""The decimal marks an import reads."""
_THOUSANDS_LIKE = re.compile(r"[+-]?\d{1,3},\d{3}")


def _where(src: str, line: int, label: str, cell: str) -> str:
    return f"{src}:{line}: column {label}: {cell!r}"


def decimal_mark(
    src: str, cells: Iterable[tuple[int, str, str]], *, delimiter: str, given: str | None
) -> str:
    """The decimal mark of ``cells``, checked against every one of them.

    Args:
      src: the file, for the messages.
      cells: (1-based line, column label, cell text) of every numeric cell read.
      delimiter: the file's delimiter name ("comma", "semicolon", "tab", "space").
      given: "." or ","; None: detect.

    Returns:
      "." or ",".

    Raises:
      InputError: a thousands separator (naming the cell); with ``param="decimal"``: an
        unknown mark, a decimal comma in a comma-separated file, a cell against the given
        mark, an ambiguous file.
    """
    if given is not None and given not in DECIMALS:
        raise InputError(f"unknown {given!r}; choose . or ,", param="decimal")
    if given == "," and delimiter == "comma":
        raise InputError(
            f"{src}: ',' separates the fields of this file; a decimal comma needs another "
            "delimiter (; or tab)",
            param="decimal",
        )
    comma = point = None
    thousands_like = True
    for line, label, cell in cells:
        c = cell.strip()
        n_comma, n_point = c.count(","), c.count(".")
        if n_comma + n_point > 1:
            raise InputError(
                f"{_where(src, line, label, c)} has a thousands separator; thousands "
                "separators are not read (save the numbers without them)"
            )
        if n_comma:
            comma = comma or (line, label, c)
            thousands_like = thousands_like and _THOUSANDS_LIKE.fullmatch(c) is not None
        elif n_point:
            point = point or (line, label, c)
    if given == "." and comma is not None:
        raise InputError(
            f"{_where(src, *comma)} has a ',' but the decimal mark is '.'", param="decimal"
        )
    if given == "," and point is not None:
        raise InputError(
            f"{_where(src, *point)} has a '.' but the decimal mark is ',' (a thousands separator?)",
            param="decimal",
        )
    if given is not None:
        return given
    if comma is None or delimiter == "comma":
        return "."
    if point is not None:
        raise InputError(
            f"{src}: the decimal mark is ambiguous: line {comma[0]} has {comma[2]!r}, line "
            f"{point[0]} has {point[2]!r}; choose . or ,",
            param="decimal",
        )
    if thousands_like:
        raise InputError(
            f"{_where(src, *comma)}: every ',' in the file is followed by 3 digits, a decimal "
            "comma or a thousands separator; choose . or ,",
            param="decimal",
        )
    return ","


def to_point(cell: str, mark: str) -> str:
    """``cell`` with the decimal mark ``mark`` written as a point (``"0,82"`` -> ``"0.82"``)."""
    return cell.replace(",", ".") if mark == "," else cell
