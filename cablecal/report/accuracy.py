"""The report's accuracy and identification sections, from ``evaluate``'s own result dicts.

Every number comes from :func:`cablecal.deploy.evaluate.evaluate_model` (a model directory) or
:func:`cablecal.deploy.evaluate.evaluate_robot` (a robot config: the physics alone) on each
test file, so the report shows what ``cablecal evaluate --json`` prints. The
cross-validated scores are the ones ``fit`` stored in ``model.json`` and ``identify`` in its
sidecar. The maps and the histogram are drawn from the same residuals
(:func:`cablecal.deploy.evaluate.residuals`); the physics' residual map is ``evaluate``'s own
error-field plot.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import sha256_file
from cablecal.data.dataset import Dataset
from cablecal.data.payloads import row_payloads
from cablecal.deploy.evaluate import evaluate_model, evaluate_robot, residuals
from cablecal.metrics import METRIC_KEYS, ROTATION_KEYS
from cablecal.report import plots
from cablecal.report.sources import ModelInput, Sources

__all__ = ["labels", "accuracy_section", "identification_section", "display_parameter"]


def labels(sources: Sources) -> list[str]:
    """A short, unique label per model and robot input.

    Args:
      sources: the inputs.

    Returns:
      Per model, then per robot: its file or folder name (its path where two names collide).
    """
    paths = [m.path for m in sources.models] + [r.path for r in sources.robots]
    names = [p.name for p in paths]
    return [n if names.count(n) == 1 else str(p) for n, p in zip(names, paths, strict=True)]


def _row(method: str, by: str, metrics: dict[str, Any]) -> dict[str, Any]:
    row = {"method": method, "by": by, "n": metrics.get("n")}
    row.update({k: metrics[k] for k in METRIC_KEYS})
    row.update({k: metrics[k] for k in ROTATION_KEYS if k in metrics})  # a platform's (mrad)
    if "spread_mm" in metrics:
        row["spread_mm"] = metrics["spread_mm"]
    return row


def _file_rows(results: dict[str, dict[str, Any]], kinds: dict[str, str]) -> list[dict[str, Any]]:
    """raw once, then per input its linear / physics / model rows (method order of evaluate)."""
    rows: list[dict[str, Any]] = []
    first = next(iter(results.values()))
    rows.append(_row("raw", "", first["raw"]))
    for method in ("linear", "physics", "model"):
        for label, res in results.items():
            if method in res:
                rows.append(_row(method, label, res[method]))
    order = {"raw": 0, "linear": 1, "physics": 2, "model": 3}
    rows.sort(key=lambda r: (order[r["method"]], kinds.get(r["by"], "")))
    return rows


def _cv_rows(sources: Sources, names: list[str]) -> list[dict[str, Any]]:
    """The cross-validated MAE of every input (``fit``'s k-fold / ``identify``'s folds)."""
    rows = []
    for m, label in zip(sources.models, names, strict=False):
        val = m.meta.get("metrics", {}).get("val") or {}
        for method in ("raw", "linear", "physics", "model"):
            if f"{method}_mae_mm" in val:
                rows.append(
                    {
                        "method": method,
                        "by": label,
                        "mae_mm": val[f"{method}_mae_mm"],
                        "scheme": val.get("method", ""),
                    }
                )
    for r, label in zip(sources.robots, names[len(sources.models) :], strict=True):
        metrics = (r.sidecar or {}).get("metrics") or {}
        if metrics.get("cv"):
            folds = (r.sidecar.get("options") or {}).get("folds")
            row = _row("physics", label, metrics["cv"]["physics"])
            rows.append(row | {"scheme": f"{folds}-fold (identify)"})
        elif metrics.get("fit"):  # identify --folds 0: only the fitted rows' error exists
            row = _row("physics", label, metrics["fit"]["physics"])
            rows.append(row | {"scheme": "fitted rows, no CV (identify)"})
    return rows


def _model_residuals(m: ModelInput, ds: Dataset) -> dict[str, np.ndarray]:
    kg = row_payloads(ds) if m.comp.payload_aware else None
    return residuals(m.comp, ds, kg)


def accuracy_section(sources: Sources) -> tuple[dict[str, Any], dict[str, str]]:
    """Raw / linear / physics / model errors: cross-validated on the calibration rows (as
    ``fit`` and ``identify`` stored them) and evaluated on every test file (on the calibration
    files, in-sample, when no test file is given).

    Args:
      sources: the report's inputs (needs a model or a robot, and a dataset).

    Returns:
      ``(section, figures)``: ``section`` has ``cv`` (rows of the stored cross-validated
      metrics, mm) and ``files`` (per file: path, role, sha256, n, ``rows`` of metrics in mm,
      ``results``: the evaluate dict of each input, and its warnings); ``figures`` holds the
      error maps and the histogram of the headline file (the first of those files, drawn for
      the first model) and each robot's physics map on it (``physics_map:<label>``).
    """
    names = labels(sources)
    kinds = {n: ("model" if i < len(sources.models) else "robot") for i, n in enumerate(names)}
    files = [("test", ds) for ds in sources.test] or [("data", ds) for ds in sources.data]
    figures: dict[str, str] = {}
    out_files = []
    with tempfile.TemporaryDirectory(prefix="cablecal-report-") as tmp:
        for k, (role, ds) in enumerate(files):
            results: dict[str, dict[str, Any]] = {}
            for m, label in zip(sources.models, names, strict=False):
                results[label] = evaluate_model(m.path, ds.source)
            for j, r in enumerate(sources.robots):
                label = names[len(sources.models) + j]
                plot = Path(tmp) / f"physics_{j}.png" if k == 0 else None
                results[label] = evaluate_robot(r.path, ds.source, plot=plot)
                if plot is not None:
                    figures[f"physics_map:{label}"] = plots.file_uri(plot)
            warnings = [f"{lab}: {w}" for lab, res in results.items() for w in res["warnings"]]
            out_files.append(
                {
                    "path": ds.source,
                    "role": role,
                    "sha256": sha256_file(ds.source),
                    "n": len(ds),
                    "rows": _file_rows(results, kinds),
                    "results": results,
                    "warnings": warnings,
                }
            )
    if sources.models and files:
        figures.update(_headline_figures(sources.models[0], names[0], files[0][1]))
    return {"cv": _cv_rows(sources, names), "files": out_files}, figures


def _headline_figures(m: ModelInput, label: str, ds: Dataset) -> dict[str, str]:
    res = _model_residuals(m, ds)
    before_after = {"raw (before)": res["raw"], f"model {label} (after)": res["model"]}
    return {
        "error_layers": plots.error_layers_figure(ds.measured_m, before_after),
        "histogram": plots.histogram_figure(res),
    }


_DISPLAY = {"winch_scale": ("ppm", 1e6), "winch_curve": ("mm/m2", 1e3)}
_UNIT = {"m": ("mm", 1e3), "rad": ("mrad", 1e3)}


def display_parameter(row: dict[str, Any]) -> dict[str, Any]:
    """An identified parameter in reading units (mm, mrad, ppm), as ``identify`` prints it.

    Args:
      row: one entry of the sidecar's ``parameters`` (name, group, unit, nominal, estimate,
        se, prior_sigma, free).

    Returns:
      ``{name, group, unit, nominal, estimate, deviation, se, free}`` in the display unit.
    """
    unit, scale = _DISPLAY.get(row["group"]) or _UNIT.get(row["unit"], (row["unit"], 1.0))
    nom, est = float(row["nominal"]), float(row["estimate"])
    se = row.get("se")
    return {
        "name": row["name"],
        "group": row["group"],
        "unit": unit,
        "nominal": nom * scale,
        "estimate": est * scale,
        "deviation": (est - nom) * scale,
        "se": None if se is None else float(se) * scale,
        "free": bool(row.get("free", True)),
    }


def identification_section(
    sources: Sources, figures: dict[str, str]
) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Every robot config from ``cablecal identify`` (one with a sidecar): its parameters with
    nominal, estimate and standard error, the separability warnings, the physics' fit and CV
    metrics and its residual map.

    Args:
      sources: the inputs.
      figures: the accuracy section's figures (the physics maps are taken from there).

    Returns:
      ``(entries, figures)``, one entry per identified robot.
    """
    names = labels(sources)[len(sources.models) :]
    out, figs = [], {}
    for r, label in zip(sources.robots, names, strict=True):
        if r.sidecar is None:
            continue
        side: dict[str, Any] = r.sidecar
        entry = {
            "label": label,
            "path": str(r.path),
            "parameters": [display_parameter(p) for p in side.get("parameters", [])],
            "warnings": list(side.get("warnings", [])),
            "metrics": side.get("metrics") or {},
            "sigma_mm": side.get("sigma_mm"),
            "iterations": side.get("iterations"),
            "rows": side.get("rows"),
            "free_parameters": side.get("free_parameters"),
        }
        key = f"physics_map:{label}"
        if key in figures:
            figs[key] = figures[key]
        out.append(entry)
    return out, figs
