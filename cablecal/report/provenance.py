"""What a report was made from: provenance (versions, configs, hashes, dates, the fit's options
and CV choice), and the workspace box the figures draw (the data's coverage is
:mod:`cablecal.report.coverage`).

Hashes are SHA-256: of each file's bytes (datasets, TOML, table, verify JSON) and, for a model
directory, :func:`cablecal.deploy.export.model_hash` (the one an exported JSON table records).
The rest is read from the artefacts' own records: ``model.json``, the dataset sidecars and the
``identify`` sidecar.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal import __version__
from cablecal.data.dataset import Dataset, created_at
from cablecal.report.accuracy import labels
from cablecal.report.sources import ModelInput, RobotInput, Sources

__all__ = ["provenance_section", "workspace_box"]

_MODEL_KEYS = tuple(
    (
        "cablecal_version strategy ensemble payload_kg payloads_kg payload_aware rows_train "
        "rows_total data_source data_sha256 training_files source_model robot_config_hash "
        "weights_sha256 loss optimizer seed hyper architecture options train_lo_m train_hi_m"
    ).split()
)
"""The ``model.json`` entries the provenance shows."""

_DATA_KEYS = tuple(
    (
        "kind config robot_config_hash payload_kg created_at cablecal_version sampler seed "
        "source source_units source_frame register layout"
    ).split()
)
"""The dataset sidecar entries the provenance shows (those present)."""


def _model(m: ModelInput, label: str) -> dict[str, Any]:
    meta = m.meta
    cv = meta.get("cv") or {}
    physics = meta.get("physics") or None
    return {
        "label": label,
        "path": str(m.path),
        "model_hash": m.hash,
        "written_at": m.written_at,
        **{k: meta.get(k) for k in _MODEL_KEYS if k in meta},
        "physics_prior": None
        if not physics
        else {k: physics.get(k) for k in ("path", "toml_sha256", "use_frame") if k in physics},
        "kernel_blend": None  # the share and its CV scores; the field itself is data
        if not meta.get("kernel_blend")
        else {k: meta["kernel_blend"].get(k) for k in ("weight", "cv_mm")},
        "cv": {
            "method": cv.get("method"),
            "folds": cv.get("folds"),
            "chosen": cv.get("chosen"),
            "best_mm": cv.get("best_mm"),
            "candidates_mm": cv.get("candidates_mm") or {},
            "scores_mm": cv.get("scores_mm") or {},
            "prior_gate": cv.get("prior_gate"),  # with --physics: the prior against the plain
        },
    }


def _robot(r: RobotInput, label: str) -> dict[str, Any]:
    side = r.sidecar or {}
    out: dict[str, Any] = {
        "label": label,
        "path": str(r.path),
        "sha256": r.sha256,
        "config_hash": r.robot.config_hash,
        "name": r.robot.config.get("name"),
        "identified": bool(side),
    }
    if side:
        out.update(
            created_at=side.get("created_at"),
            nominal_config=side.get("config"),
            nominal_config_hash=side.get("config_hash"),
            data=side.get("data") or [],
            options=side.get("options") or {},
        )
    return out


def _dataset(ds: Dataset, role: str, models: list[ModelInput]) -> dict[str, Any]:
    trained_on = [
        str(m.path)
        for m in models
        if m.meta.get("data_sha256") == ds.sha256
        or any(f.get("sha256") == ds.sha256 for f in m.meta.get("training_files") or [])
    ]
    return {
        "path": ds.source,
        "role": role,
        "sha256": ds.sha256,
        "rows": len(ds),
        "sidecar": {k: ds.meta[k] for k in _DATA_KEYS if k in ds.meta},
        "trained_on_by": trained_on,
    }


def provenance_section(sources: Sources) -> dict[str, Any]:
    """Versions, configs, hashes and dates of every input, the fit's options and CV choice.

    Args:
      sources: the report's inputs.

    Returns:
      ``{"created_at", "cablecal_version", "models", "robots", "datasets", "table",
      "verify", "robot_config_hashes"}`` (the last: every robot config hash the inputs name,
      to see at a glance whether they agree).
    """
    names = labels(sources)
    models = [_model(m, n) for m, n in zip(sources.models, names, strict=False)]
    robots = [
        _robot(r, n) for r, n in zip(sources.robots, names[len(sources.models) :], strict=True)
    ]
    datasets = [_dataset(d, "data", sources.models) for d in sources.data]
    datasets += [_dataset(d, "test", sources.models) for d in sources.test]
    hashes = {m["robot_config_hash"] for m in models if m.get("robot_config_hash")}
    hashes |= {
        d["sidecar"]["robot_config_hash"] for d in datasets if "robot_config_hash" in d["sidecar"]
    }
    table = None
    if sources.table is not None:
        t = sources.table
        table = {
            "path": str(t.path),
            "sha256": t.sha256,
            "from_model": None if t.model is None else names[t.model],
            "match": t.match,
            **{
                k: t.table.meta.get(k)
                for k in ("created_at", "model_hash", "cablecal_version", "robot_config_hash")
                if k in t.table.meta
            },
        }
    verify = None
    if sources.verify is not None:
        v = sources.verify
        verify = {"path": str(v.path), "sha256": v.sha256, "table_path": v.result["table_path"]}
    return {
        "created_at": created_at(),
        "cablecal_version": __version__,
        "models": models,
        "robots": robots,
        "datasets": datasets,
        "table": table,
        "verify": verify,
        "robot_config_hashes": sorted(hashes),
    }


def workspace_box(sources: Sources) -> tuple[list[float], list[float]] | None:
    """The box the maps cover.

    Args:
      sources: the inputs.

    Returns:
      ``(lo, hi)`` corners (m): the table's, else a robot config's workspace, else the first
      model's training box grown by 10 % per side; None without any of them.
    """
    if sources.table is not None:
        t = sources.table.table
        return t.lo_m.tolist(), t.hi_m.tolist()
    if sources.robots:
        r = sources.robots[0].robot
        return np.asarray(r.workspace_lo_m).tolist(), np.asarray(r.workspace_hi_m).tolist()
    for m in sources.models:
        lo, hi = m.meta.get("train_lo_m"), m.meta.get("train_hi_m")
        if lo is not None and hi is not None:
            lo, hi = np.asarray(lo, float), np.asarray(hi, float)
            pad = 0.1 * (hi - lo)
            return (lo - pad).tolist(), (hi + pad).tolist()
    return None
