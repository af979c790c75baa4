"""``cablecal summary``: one comparison table from the JSON results of other commands.

Reads files written with ``--json`` by ``evaluate`` (prediction error on a dataset) and
``verify`` (reached error in closed loop) and flattens them into rows (source, kind, method,
metrics in mm), so a pipeline (``make demo``, CI smoke runs) can end with one table.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cablecal.atomic import read_json
from cablecal.errors import InputError
from cablecal.metrics import METRIC_KEYS

__all__ = ["summarize"]

_METHODS = {
    "evaluate": ("raw", "linear", "physics", "model"),
    "verify": ("uncompensated", "linear", "model", "table"),
}


def _kind(doc: dict[str, Any]) -> str | None:
    if "table_vs_uncompensated" in doc:
        return "verify"
    if "raw" in doc and ("model" in doc or "physics" in doc):  # a model, or physics only
        return "evaluate"
    return None


def summarize(paths: list[str | Path]) -> dict[str, Any]:
    """Flatten evaluate/verify JSON results into comparison rows.

    Args:
      paths: JSON files written by ``cablecal evaluate --json`` or ``cablecal verify --json``.

    Returns:
      ``{"rows": [{"source", "kind", "method", "n", <metric keys>}...]}`` (mm).

    Raises:
      InputError: a file is missing, not JSON, or not such a result.
    """
    if not paths:
        raise InputError("summary: give at least one JSON result file")
    rows: list[dict[str, Any]] = []
    for p in map(Path, paths):
        doc = read_json(p, what="JSON result file")
        kind = _kind(doc) if isinstance(doc, dict) else None
        if kind is None:
            raise InputError(f"{p}: not a result of 'cablecal evaluate' or 'cablecal verify'")
        for method in _METHODS[kind]:
            if method in doc:
                row = {"source": p.stem, "kind": kind, "method": method, "n": doc["n"]}
                row.update({k: doc[method][k] for k in METRIC_KEYS})
                rows.append(row)
    return {"rows": rows}
