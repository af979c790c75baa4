"""The ``report`` workflow: collect the result dicts of the other commands, draw the figures,
write one self-contained HTML page.

Order: check the output's folder, read and check every input (:mod:`.sources`: a table from
another model is refused here), build the sections present for the inputs given (provenance
always; coverage with datasets; accuracy with a model or robot and a dataset; identification
with an ``identify`` sidecar; the table; the closed loop; trust with a model), render the page
(:mod:`.page`) and write it atomically. On any error nothing is written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cablecal.atomic import atomic_write_text
from cablecal.errors import InputError
from cablecal.metrics import METRIC_KEYS
from cablecal.progress import ProgressFn
from cablecal.report.accuracy import accuracy_section, identification_section
from cablecal.report.coverage import coverage_section
from cablecal.report.page import render_page
from cablecal.report.provenance import provenance_section
from cablecal.report.sources import Sources, check_out, load_sources
from cablecal.report.trust import table_section, trust_section, verify_section

__all__ = ["SECTIONS", "build_report", "headline", "write_report"]

SECTIONS = tuple("headline provenance coverage accuracy identification table verify trust".split())
"""Every section a report can have, in page order."""


def headline(accuracy: dict[str, Any] | None) -> dict[str, Any] | None:
    """The headline: every method's error on the first test file (else the first calibration
    file), as in the accuracy section.

    Args:
      accuracy: the accuracy section, or None.

    Returns:
      ``{"path", "role", "n", "rows": [{"method", "by", <metric keys>}...]}`` or None.
    """
    if not accuracy or not accuracy["files"]:
        return None
    f = accuracy["files"][0]
    rows = [
        {"method": r["method"], "by": r["by"], **{k: r[k] for k in METRIC_KEYS}} for r in f["rows"]
    ]
    return {"path": f["path"], "role": f["role"], "n": f["n"], "rows": rows}


def _tick(progress: ProgressFn | None, done: int, stage: str) -> None:
    if progress is not None:
        progress(done, 6, {"stage": stage})


def build_report(
    sources: Sources, *, progress: ProgressFn | None = None
) -> tuple[dict[str, Any], dict[str, str]]:
    """Every section the inputs allow, and its figures.

    Args:
      sources: the checked inputs (:func:`cablecal.report.sources.load_sources`).
      progress: ``progress(done, total, info)`` per section.

    Returns:
      ``(doc, figures)``: ``doc`` has ``sections`` (present, in page order), ``title``,
      ``subtitle`` and one entry per section (see the section functions); ``figures`` maps
      names to PNG data URIs.
    """
    figures: dict[str, str] = {}
    doc: dict[str, Any] = {"provenance": provenance_section(sources)}
    _tick(progress, 1, "coverage")
    doc["coverage"], figs = coverage_section(sources)
    figures.update(figs)
    _tick(progress, 2, "accuracy")
    has_files = bool(sources.data or sources.test)
    if has_files and (sources.models or sources.robots):
        doc["accuracy"], figs = accuracy_section(sources)
        figures.update(figs)
        doc["identification"], figs = identification_section(sources, figs)
        figures.update(figs)
    _tick(progress, 3, "table")
    doc["table"], figs = table_section(sources)
    figures.update(figs)
    doc["verify"] = verify_section(sources)
    _tick(progress, 4, "trust")
    doc["trust"], figs = trust_section(sources)
    figures.update(figs)
    doc["headline"] = headline(doc.get("accuracy"))
    doc["sections"] = [s for s in SECTIONS if doc.get(s)]
    names = [p["label"] for p in doc["provenance"]["models"] + doc["provenance"]["robots"]]
    doc["title"] = "cablecal report" + (f": {', '.join(names)}" if names else "")
    doc["subtitle"] = (
        f"cablecal {doc['provenance']['cablecal_version']}, written "
        f"{doc['provenance']['created_at']}"
    )
    _tick(progress, 5, "page")
    return doc, figures


def _summary(path: Path, doc: dict[str, Any], size: int) -> dict[str, Any]:
    """The small machine-readable result of :func:`write_report`."""
    h = doc.get("headline")
    out: dict[str, Any] = {
        "path": str(path),
        "bytes": size,
        "sections": doc["sections"],
        "models": [
            {"path": m["path"], "model_hash": m["model_hash"]} for m in doc["provenance"]["models"]
        ],
        "headline": h,
    }
    if doc.get("table") and doc["table"].get("interpolation"):
        out["table_interp_max_mm"] = doc["table"]["interpolation"]["max_mm"]
        out["table_extrapolated"] = doc["table"]["extrapolated"]
    if doc.get("verify"):
        out["table_vs_uncompensated"] = doc["verify"]["table_vs_uncompensated"]
    warnings = [w for f in (doc.get("accuracy") or {}).get("files", []) for w in f["warnings"]]
    warnings += (doc.get("verify") or {}).get("warnings", [])
    out["warnings"] = warnings
    return out


def write_report(
    inputs: list[str | Path],
    *,
    out: str | Path,
    data: list[str | Path] | None = None,
    test: list[str | Path] | None = None,
    table: str | Path | None = None,
    verify: str | Path | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Write the HTML report of a calibration.

    Args:
      inputs: model directories (``cablecal fit``) and robot configs (``.toml``; with the
        sidecar of ``cablecal identify``, the identification section).
      out: the HTML file (its folder must exist; written atomically).
      data: calibration datasets (CSV).
      test: held-out test datasets (CSV).
      table: a table from ``cablecal export`` (CSV or JSON); it must come from one of the
        models given.
      verify: the JSON of ``cablecal verify --json``.
      progress: ``progress(done, total, info)``.

    Returns:
      ``{"path", "bytes", "sections", "models" (path, model_hash), "headline",
      "table_interp_max_mm", "table_extrapolated", "table_vs_uncompensated", "warnings"}``
      (the table and verify keys only with those inputs).

    Raises:
      InputError: no input, a missing or unreadable file, an output folder that does not
        exist (``param="out"``), a table from another model (``param="table"``); nothing is
        written then.
    """
    path = check_out(out)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"{path}: must end in .html", param="out")
    sources = load_sources(
        list(inputs), data=list(data or []), test=list(test or []), table=table, verify=verify
    )
    doc, figures = build_report(sources, progress=progress)
    text = render_page(doc, figures)
    atomic_write_text(path, text)
    _tick(progress, 6, "written")
    return _summary(path, doc, len(text.encode("utf-8")))
