"""The ``identify`` workflow: fit, diagnose, cross-validate, write the identified robot config.

See :mod:`cablecal.identify.workflow` for the model, residuals and metrics. The output is a
normal robot config (the nominal with the identified anchors, attachment offset, pulley radius,
EA and cable weight as its values, ``[errors]`` zeroed) that ``simulate``, ``verify`` and
``export`` accept, plus ``<out>.json``: provenance (data hashes, options), the parameter table,
metrics, warnings and the complete identified physics (the nominal config whose IK made the
commands, every deviation including the winch scales and homing offsets, which have no config
key, and the tracker -> robot frame) that ``cablecal evaluate ROBOT.toml`` uses.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import jax
import numpy as np

from cablecal.atomic import atomic_write_json, atomic_write_text, sha256_bytes
from cablecal.data.dataset import created_at
from cablecal.data.registration import Transform, register, transform_to_dict
from cablecal.errors import InputError
from cablecal.identify.report import diagnostics, parameter_table, robot_toml
from cablecal.identify.workflow import (
    check_options,
    fit_rows,
    metrics_on,
    residuals_on,
    rotvec,
    setup,
)
from cablecal.metrics import error_metrics
from cablecal.models.folds import make_folds
from cablecal.models.linear import fit_linear
from cablecal.models.sidecar import sidecar_of
from cablecal.progress import ProgressFn
from cablecal.sim.config import robot_from_dict

__all__ = ["identify_robot"]


def _identified_config(robot: Any, physics: Any) -> dict[str, Any]:
    cfg = robot.config
    dev = physics.deviations
    cfg["name"] = f"{cfg.get('name', 'robot')}-identified"
    cfg["frame"]["anchors_m"] = (np.asarray(robot.anchors_m) + dev["anchor_m"]).tolist()
    cfg["frame"]["attach_offset_m"] = (
        np.asarray(robot.attach_offset_m) + dev["attach_offset_m"]
    ).tolist()
    r = float(np.asarray(robot.pulley_radius_m)) + float(dev["pulley_radius_m"])
    cfg["frame"]["pulley_radius_m"] = max(r, 0.0)
    cfg["cable"]["ea_n"] = float(np.asarray(robot.cable_ea_n)) * math.exp(float(dev["ea_rel"]))
    w = float(np.asarray(robot.cable_weight_n_per_m)) + float(dev["weight_n_per_m"])
    cfg["cable"]["weight_n_per_m"] = max(w, 0.0)
    n = robot.n_cables
    cfg["errors"] = {
        "anchor_offset_m": [[0.0, 0.0, 0.0]] * n,
        "winch_scale": [0.0] * n,
        "winch_homing_m": [0.0] * n,
    }
    return cfg


def _cv(robot, rows, layout, frame0, *, folds, seed, loss, max_iterations, progress):
    masks = make_folds(len(rows), folds, seed)
    res: dict[str, list[np.ndarray]] = {"raw": [], "linear": [], "physics": []}
    held_out = np.zeros((len(rows), 3))  # each row's physics residual from the fold without it
    unconverged = 0
    for f, val in enumerate(masks):
        train = (~val).astype(np.float64)

        def part(done: int, total: int, info: dict, f: int = f) -> None:
            if progress is not None:
                progress(f + 1, folds + 1, {"stage": f"fold {f + 1}/{folds}", **info})

        fit, phys, _ = fit_rows(
            robot,
            rows,
            layout,
            frame0,
            train,
            loss=loss,
            max_iterations=max_iterations,
            progress=part,
            strict=False,  # a fold only estimates the error: its last iterate is scored
        )
        unconverged += not fit.converged
        tr = train > 0
        meas = rows.measured_m @ phys.frame_rotation.T + phys.frame_translation_m
        lin = fit_linear(meas[tr], rows.target_m[tr] - meas[tr])
        fold = residuals_on(phys, rows, val, lin)
        for k in res:  # pooled over the folds' held-out rows
            res[k].append(fold[k])
        held_out[val] = res["physics"][-1]
    out: dict[str, Any] = {k: _pool(v) for k, v in res.items()}
    out["unconverged_folds"] = int(unconverged)
    return out, held_out


HELD_OUT_MAX_ROWS = 4000
"""The sidecar keeps each row's held-out physics residual up to this many rows (about 200 bytes
a row): ``fit --physics`` on the same rows scores its residual candidates with them."""


def _held_out_table(rows: Any, residual_m: np.ndarray) -> dict[str, Any] | None:
    """The sidecar's ``cv_residuals``: per row its target, measured point (as in the file) and
    the physics residual ``target - c(measured)`` of the CV fold that did not fit it (m)."""
    if len(rows) > HELD_OUT_MAX_ROWS:
        return None
    return {
        "target_m": rows.target_m.tolist(),
        "measured_m": rows.measured_m.tolist(),
        "residual_m": residual_m.tolist(),
    }


def _cv_warnings(cv: dict[str, Any], folds: int, max_iterations: int) -> list[str]:
    if not cv["unconverged_folds"]:
        return []
    return [
        f"{cv['unconverged_folds']} of {folds} CV folds did not converge in {max_iterations} "
        "iterations; their last iterates are scored"
    ]


def _pool(parts: list[np.ndarray]) -> dict[str, float]:
    return error_metrics(np.concatenate(parts))


def _start_frame(rows: Any, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """``(R0, t0)``: the rigid registration of the rows' pairs with ``frame`` "fit", else none."""
    if frame != "fit":
        return np.eye(3), np.zeros(3)
    t0 = register(rows.target_m, rows.measured_m, mode="rigid")
    return np.asarray(t0.rotation), np.asarray(t0.translation_m)


def identify_robot(
    data: list[str | Path],
    *,
    config: str | Path,
    out: str | Path,
    fix: tuple[str, ...] | list[str] = (),
    priors: list[str] | dict[str, float] | None = None,
    loss: str = "l2",
    frame: str = "fit",
    folds: int = 5,
    seed: int = 0,
    max_iterations: int = 100,
    samples: int | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Identify a robot's physical parameters from (target, measured) datasets.

    Args:
      data: dataset CSVs (several payloads identify one robot jointly).
      config: the nominal robot config (TOML or built-in name); priors are centred on it and
        its IK made the commands.
      out: the identified robot config to write (``.toml``; sidecar ``<out>.json``).
      fix: parameter groups held at nominal (:data:`cablecal.identify.params.GROUPS`, short
        names such as ``anchor`` allowed).
      priors: ``NAME=SIGMA`` items (or a dict) overriding the default prior spreads.
      loss: ``"l2"`` or ``"huber"`` (robust).
      frame: ``"fit"`` (a rigid tracker -> robot transform is fitted) or ``"none"`` (the data
        is in the robot frame).
      folds: k of the k-fold cross-validation (0: none).
      seed: seed of the folds and of the ``samples`` subset.
      max_iterations: Levenberg-Marquardt iterations per round.
      samples: identify on a seeded random subset of this many rows (None: all rows; for one
        file the rows ``cablecal fit --samples N --seed S`` uses).
      progress: ``progress(done, total, info)`` over the fit and the folds.

    Returns:
      The report (also the sidecar's content): ``parameters`` (name, group, unit, nominal,
      estimate, se, prior_sigma, free), ``metrics`` (``fit`` and ``cv``: ``raw``, ``linear``,
      ``physics``, each :func:`cablecal.metrics.error_metrics`), ``frame`` (the tracker ->
      robot transform), ``warnings``, ``sigma_mm``, ``iterations``, ``data``, ``options``,
      ``physics``, ``out``, ``sidecar``.

    Raises:
      InputError: bad options, unreadable data, targets outside the nominal workspace, too few
        rows for the free parameters.
      ConfigError: the config is not a robot config (e.g. a model directory).
      NumericalError: the solve diverged or did not converge.
    """
    out = Path(out)
    if out.suffix.lower() != ".toml":
        raise InputError(f"out: {out} must end in .toml (the sidecar is {out.name}.json)")
    check_options(loss, frame, folds, max_iterations)
    robot, rows, layout, warnings = setup(
        config, data, fix=fix, priors=priors, frame=frame, samples=samples, seed=seed
    )
    with jax.enable_x64(True):
        frame0 = _start_frame(rows, frame)
        stages = 1 + (folds if folds else 0)

        def main_part(done: int, total: int, info: dict) -> None:
            if progress is not None:
                progress(0, stages, {"stage": "fit", **info})

        mask = np.ones(len(rows))
        fit, phys, full = fit_rows(
            robot,
            rows,
            layout,
            frame0,
            mask,
            loss=loss,
            max_iterations=max_iterations,
            progress=main_part,
        )
        meas = rows.measured_m @ phys.frame_rotation.T + phys.frame_translation_m
        lin = fit_linear(meas, rows.target_m - meas)
        fit_metrics = metrics_on(phys, rows, np.ones(len(rows), bool), lin)
        cv, held_out = None, None
        if folds:
            how = {"folds": folds, "seed": seed, "loss": loss, "max_iterations": max_iterations}
            cv, resid = _cv(robot, rows, layout, frame0, progress=progress, **how)
            held_out = _held_out_table(rows, resid)
            warnings += _cv_warnings(cv, folds, max_iterations)
        if progress is not None:
            progress(stages, stages, {"stage": "done"})
    table = _parameters(robot, layout, fit, phys, full)
    warnings += diagnostics(layout, fit.normal, fit.data_jacobian)
    cfg = _identified_config(robot, phys)
    header = _header(rows, phys)
    text = robot_toml(cfg, header)
    identified = robot_from_dict(tomllib.loads(text), source=str(out))
    tr = Transform(
        phys.frame_rotation,
        phys.frame_translation_m,
        1.0,
        "rigid" if frame == "fit" else "identity",
        n_points=len(rows),
    )
    result = _report(
        robot,
        identified,
        rows,
        layout,
        table,
        tr=tr,
        fit=fit,
        phys=phys,
        warnings=warnings,
        text=text,
        metrics={"fit": fit_metrics, "cv": cv},
        options={
            "loss": loss,
            "frame": frame,
            "folds": folds,
            "seed": seed,
            "max_iterations": max_iterations,
            "samples": samples,
        },
        config=config,
        out=out,
    )
    atomic_write_text(out, text)
    side = result if held_out is None else {**result, "cv_residuals": held_out}
    atomic_write_json(sidecar_of(out), side)
    return result


def _parameters(robot: Any, layout: Any, fit: Any, phys: Any, full: np.ndarray) -> list[dict]:
    """The parameter table: estimates (the frame as rotation vector + translation) and SEs."""
    idx = np.flatnonzero(layout.free)
    cov = np.linalg.inv(fit.normal)
    se = np.zeros(len(layout.names))
    se[idx] = np.sqrt(np.maximum(np.diag(cov), 0.0)) * layout.scale[idx]
    report_full = full.copy()
    fr = [i for i, g in enumerate(layout.groups) if g == "frame"]
    report_full[fr] = np.concatenate([rotvec(phys.frame_rotation), phys.frame_translation_m])
    return parameter_table(layout, _nominal_vector(robot, layout), report_full, se)


def _report(
    robot: Any,
    identified: Any,
    rows: Any,
    layout: Any,
    table: list[dict[str, Any]],
    *,
    tr: Transform,
    fit: Any,
    phys: Any,
    warnings: list[str],
    text: str,
    metrics: dict[str, Any],
    options: dict[str, Any],
    config: str | Path,
    out: Path,
) -> dict[str, Any]:
    """The identification's report (the sidecar's content), JSON-ready."""
    result: dict[str, Any] = {
        "kind": "cablecal.identified_robot",
        "created_at": created_at(),
        "config": str(config),
        "config_hash": robot.config_hash,
        "identified_config_hash": identified.config_hash,
        "toml_sha256": sha256_bytes(text.encode()),
        "data": rows.files,
        "rows": len(rows),
        "data_frame": rows.frame,
        "options": {
            "fix": sorted(set(layout.groups[i] for i in np.flatnonzero(~layout.free))),
            "priors": {
                g: (None if not math.isfinite(p) else p)
                for g, p in zip(layout.groups, layout.prior, strict=True)
            },
            **options,
        },
        "parameters": [
            {
                k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in r.items()
            }
            for r in table
        ],
        "frame": transform_to_dict(tr),
        "metrics": metrics,
        "sigma_mm": fit.sigma_m * 1e3,
        "iterations": fit.iterations,
        "free_parameters": layout.n_free,
        "warnings": warnings,
        "physics": phys.to_dict(),
        "out": str(out),
        "sidecar": str(sidecar_of(out)),
    }
    return result


def _nominal_vector(robot: Any, layout: Any) -> np.ndarray:
    n = robot.n_cables
    parts = {
        "anchor_m": np.asarray(robot.anchors_m).reshape(-1),
        "winch_scale": np.zeros(n),
        "winch_homing_m": np.zeros(n),
        "winch_curve": np.zeros(n),
        "ea_rel": [float(np.asarray(robot.cable_ea_n))],
        "attach_offset_m": np.asarray(robot.attach_offset_m),
        "pulley_radius_m": [float(np.asarray(robot.pulley_radius_m))],
        "weight_n_per_m": [float(np.asarray(robot.cable_weight_n_per_m))],
        "frame": np.zeros(6),
    }
    return np.concatenate([np.asarray(parts[g], np.float64) for g in layout.shapes])


def _header(rows: Any, phys: Any) -> list[str]:
    dev = phys.deviations
    fmt = lambda v: ", ".join(f"{x:+.6g}" for x in np.asarray(v).reshape(-1))  # noqa: E731
    return [
        "Robot config identified by 'cablecal identify' (provenance, parameter table and",
        "metrics in the .json sidecar beside this file). [errors] are zeroed: the identified",
        "anchors, attachment offset, pulley radius, EA and cable weight are the nominal values.",
        f"Data: {', '.join(Path(f['path']).name for f in rows.files)} ({len(rows)} rows).",
        "Identified winch calibration (no config key; applied by 'cablecal evaluate'):",
        f"  winch_scale = [{fmt(dev['winch_scale'])}]",
        f"  winch_homing_m = [{fmt(dev['winch_homing_m'])}]",
        f"  winch_curve_per_m = [{fmt(dev['winch_curve'])}]",
    ]
