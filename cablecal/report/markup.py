"""HTML building blocks of the report's page: number formats, tables, images, warnings.

Every text that comes from an input goes through :func:`html.escape` here; numbers are
formatted by :func:`fmt_mm` (metrics, three decimals) and :func:`fmt_num` (anything else).
"""

from __future__ import annotations

import html
from typing import Any

from cablecal.metrics import METRIC_KEYS, ROTATION_KEYS

__all__ = [
    "METRIC_COLUMNS",
    "fmt_mm",
    "fmt_num",
    "esc",
    "table",
    "kv",
    "img",
    "warning_list",
    "metric_rows",
    "ROTATION_COLUMNS",
    "rotation_rows",
]

METRIC_COLUMNS = METRIC_KEYS
"""Metric columns of the tables (mm), in the order of the CLI's tables."""
ROTATION_COLUMNS = ROTATION_KEYS
"""Orientation columns (mrad) of a platform's tables."""


def fmt_mm(v: Any) -> str:
    """A metric in mm with three decimals (the headline's and the tables' format).

    Args:
      v: the value (mm), or None.

    Returns:
      e.g. ``"0.124"``; ``"-"`` for None.
    """
    return "-" if v is None else f"{float(v):.3f}"


def fmt_num(v: Any) -> str:
    """Any other value as text.

    Args:
      v: a number, bool, list, dict, text or None.

    Returns:
      Numbers with up to 6 significant digits, lists and dicts joined, text as is, ``"-"``
      for None (not yet HTML-escaped: see :func:`esc`).
    """
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple):
        return ", ".join(fmt_num(x) for x in v)
    if isinstance(v, dict):
        return "; ".join(f"{k} {fmt_num(x)}" for k, x in v.items())
    return str(v)


def esc(v: Any) -> str:
    """:func:`fmt_num`, HTML-escaped."""
    return html.escape(fmt_num(v))


def table(columns: list[str], rows: list[list[str]], *, ident: str = "", text: int = 1) -> str:
    """An HTML table.

    Args:
      columns: header texts (escaped here).
      rows: cells, already HTML.
      ident: the table's ``id``, or none.
      text: how many leading columns are left-aligned text (the rest: numbers).

    Returns:
      The ``<table>`` element.
    """
    attr = f' id="{ident}"' if ident else ""
    head = "".join(
        f'<th class="{"t" if i < text else ""}">{html.escape(c)}</th>'
        for i, c in enumerate(columns)
    )
    body = "".join(
        "<tr>"
        + "".join(f'<td class="{"t" if i < text else ""}">{c}</td>' for i, c in enumerate(r))
        + "</tr>"
        for r in rows
    )
    return f"<table{attr}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def kv(pairs: list[tuple[str, Any]]) -> str:
    """A two-column item / value table; items without a value (None, empty) are left out."""
    rows = [
        [html.escape(k), f"<code>{esc(v)}</code>"]
        for k, v in pairs
        if v is not None and not (isinstance(v, str | list | tuple | dict) and len(v) == 0)
    ]
    return table(["item", "value"], rows, text=2)


def img(uri: str | None, alt: str) -> str:
    """An inline image (a data URI), or nothing."""
    return "" if not uri else f'<img src="{uri}" alt="{html.escape(alt)}">'


def warning_list(items: list[str]) -> str:
    """A list of warnings, or nothing."""
    if not items:
        return ""
    return "<ul>" + "".join(f'<li class="warn">{html.escape(w)}</li>' for w in items) + "</ul>"


def metric_rows(rows: list[dict[str, Any]], *, with_by: bool = True, count: str = "n") -> str:
    """A table of error metrics (mm), one row per method.

    Args:
      rows: ``{"method", ["by"], <count>, <metric keys>}`` each (missing metrics show '-').
      with_by: show the ``by`` column (which model or robot).
      count: the key of the third column (``n`` rows, or e.g. ``scheme`` for CV rows).
    """
    cols = ["method", *(["by"] if with_by else []), count, *METRIC_COLUMNS]
    body = []
    for r in rows:
        cells = [html.escape(r["method"])] + ([html.escape(r.get("by", ""))] if with_by else [])
        cells.append(esc(r.get(count)))
        cells += [fmt_mm(r.get(k)) for k in METRIC_COLUMNS]
        body.append(cells)
    return table(cols, body, text=(2 if with_by else 1) + (count != "n"))


def rotation_rows(rows: list[dict[str, Any]]) -> str:
    """The orientation errors (mrad) of the rows that have them, a table like
    :func:`metric_rows`'s (empty where none has ``mae_rot_mrad``)."""
    rows = [r for r in rows if r.get("mae_rot_mrad") is not None]
    if not rows:
        return ""
    cols = ["method", "by", "n", *ROTATION_COLUMNS]
    body = [
        [html.escape(r["method"]), html.escape(r.get("by", "")), esc(r.get("n"))]
        + [fmt_mm(r.get(k)) for k in ROTATION_KEYS]
        for r in rows
    ]
    return table(cols, body, text=2)
