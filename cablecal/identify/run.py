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

import dataclasses
import functools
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
from cablecal.formats import stamp
from cablecal.identify import platform as plat
from cablecal.identify.fitcv import choose_station_frame, identify_once, stations_report
from cablecal.identify.options import check_options
from cablecal.identify.params import GROUPS, RIG_GROUPS, parse_fix, parse_priors
from cablecal.identify.paramtable import parameters_of
from cablecal.identify.refit import choose_free, free_is_auto
from cablecal.identify.regions import check_regions, identify_regions, parse_regions
from cablecal.identify.report import diagnostics, robot_toml
from cablecal.identify.response import response_of
from cablecal.identify.rigphysics import identify_groups
from cablecal.identify.solve import iteration_budget
from cablecal.identify.stations import compose_frames
from cablecal.identify.workflow import setup
from cablecal.models.physics import load_physics
from cablecal.models.platform_physics import PLATFORM_GROUPS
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
    plat.platform_config(cfg, robot, dev)  # a platform's attachment points, centre of mass, tool
    return cfg


def _start_frame(rows: Any, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """``(R0, t0)``: the rigid registration of the rows' pairs with ``frame`` "fit", else none."""
    if frame != "fit":
        return np.eye(3), np.zeros(3)
    t0 = register(rows.target_m, rows.measured_m, mode="rigid")
    return np.asarray(t0.rotation), np.asarray(t0.translation_m)


def identify_robot(
    data: list[str | Path],
    *,
    config: str | Path | None = None,
    out: str | Path,
    fix: tuple[str, ...] | list[str] = (),
    priors: list[str] | dict[str, float] | None = None,
    loss: str = "huber",
    frame: str = "fit",
    folds: int = 5,
    seed: int = 0,
    max_iterations: int | None = None,
    samples: int | None = None,
    station_frame: str = "auto",
    frames: str = "per-file",
    init: str | Path | None = None,
    free: tuple[str, ...] | list[str] = (),
    regions: str | int | None = "none",
    progress: ProgressFn | None = None,
    groups: tuple[str, ...] | list[str] | str = (),
    extra: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Identify a robot's physical parameters from (target, measured) datasets.

    Long because it is the one place that runs the options in their order: the rig groups or
    ``free="auto"`` (each a loop of these identifications), the init, the setup, the solves
    (frame kinds, regions), the report and the writes.

    Args:
      data: dataset CSVs (several payloads identify one robot jointly).
      config: the nominal robot config (TOML or built-in name; None: ``default``); priors are
        centred on it and its IK made the commands. Not with ``init``.
      out: the identified robot config to write (``.toml``; sidecar ``<out>.json``).
      fix: parameter groups held at nominal (:data:`cablecal.identify.params.GROUPS`, short
        names such as ``anchor`` allowed).
      priors: ``NAME=SIGMA`` items (or a dict) overriding the default prior spreads.
      loss: ``"huber"`` (robust; the default: measured better on the paper's real data and on
        simulated data with tracker outliers, equal on clean simulated data,
        ``benchmarks/loss_bench.py``) or ``"l2"`` (least squares).
      frame: ``"fit"`` (a rigid tracker -> robot transform is fitted) or ``"none"`` (the data
        is in the robot frame).
      folds: k of the k-fold cross-validation (0: none).
      seed: seed of the folds and of the ``samples`` subset.
      max_iterations: Levenberg-Marquardt iterations per round (None: 100, or 3 per free
        parameter where there are more, :func:`cablecal.identify.solve.iteration_budget`).
      samples: identify on a seeded random subset of this many rows (None: all rows; for one
        file the rows ``cablecal fit --samples N --seed S`` uses).
      station_frame: the frame of each measurement station (rows of two or more stations,
        :mod:`cablecal.identify.stations`): "rigid", "similarity" or "auto" (the one of lower
        CV error; rigid without CV folds).
      frames: "per-file" (files without a ``station`` column: one frame per file) or
        "shared" (one frame for all rows); a ``station`` column decides when present.
      init: an identified robot (``identify``'s TOML with its sidecar) to start from: its
        nominal robot, deviations and frames; only the ``free`` groups are estimated again,
        their priors centred on its values, the rest held (a new payload's few rows re-estimate
        what depends on the payload, e.g. ``free=["ea"]``). The rows are read in its frames
        (each row by its station's); ``frame`` among ``free`` fits a correction on top.
      free: the groups to estimate again from ``init`` (short names allowed), or ``auto``:
        each set of :func:`cablecal.identify.refit.free_candidates` (EA, the frame, both; an
        init's compliance with EA, and with EA and the frame) is
        identified and the one of the lowest CV physics error kept (needs folds >= 2; the
        report's ``free_auto`` holds each candidate's CV).
      regions: "none" (one frame), "auto" (search a split of the workspace by a vertical
        plane, one frame per side under the shared physics, kept only where the CV is better)
        or a number of regions 2-4 (parallel planes, kept): :mod:`cablecal.identify.regions`.
        Rows of one frame only (one file, or ``frames="shared"``), at least 10 per region.
      progress: ``progress(done, total, info)`` over the fit and the folds.
      groups: a large rig's groups (compliance, drum layers), named or ``auto``, held where the
        data leave them to their prior (:mod:`cablecal.identify.rigphysics`); ``extra``: the
        rig groups, as they are.

    Returns:
      The report (also the sidecar's content): ``parameters`` (name, group, unit, nominal,
      estimate, se, prior_sigma, free), ``metrics`` (``fit`` and ``cv``: ``raw``, ``linear``,
      ``physics``, each :func:`cablecal.metrics.error_metrics`), ``frame`` (the tracker ->
      robot transform), ``warnings``, ``sigma_mm``, ``iterations``, ``data``, ``options``,
      ``physics``, ``out``, ``sidecar``; with stations ``stations`` (their frames, rows, the
      frame kind chosen and the CV of each kind tried); with ``regions`` the ``regions`` block
      (the planes, rows per region, CV with one frame and with the regions, kept or not).

    Raises:
      InputError: bad options, unreadable data, targets outside the nominal workspace, too few
        rows for the free parameters.
      ConfigError: the config is not a robot config (e.g. a model directory).
      NumericalError: the solve diverged or did not converge.
    """
    out = Path(out)
    if out.suffix.lower() != ".toml":
        raise InputError(f"{out} must end in .toml (the sidecar is {out.name}.json)", param="out")
    check_options(loss, frame, folds, max_iterations, station_frame, frames)
    if groups:  # the rig groups (named, or chosen by the CV), each identified with ``extra``
        return identify_groups(_each(data, locals()), groups, out=out, folds=folds, fix=fix)
    if free_is_auto(free):
        bound = dict(config=config, fix=fix, priors=priors, loss=loss, frame=frame, folds=folds)
        bound |= dict(seed=seed, max_iterations=max_iterations, samples=samples, init=init)
        bound |= dict(station_frame=station_frame, frames=frames, regions=regions, extra=extra)
        each = functools.partial(identify_robot, data, progress=progress, **bound)
        return choose_free(each, out=out, folds=folds, init=init)
    mode = parse_regions(regions)
    init_phys, fix, frame = _init_options(init, free, config, fix, frame, mode, extra)
    robot, rows, layouts, start, warnings = setup(
        "default" if config is None else config,
        data,
        init=init_phys,
        fix=fix,
        priors=priors,
        frame=frame,
        samples=samples,
        seed=seed,
        station_frame=station_frame,
        frames=frames,
        extra=tuple(extra),
    )
    if mode is not None:
        check_regions(mode, len(rows), stations=start is not None, frame=frame, folds=folds)
    how = {"folds": folds, "seed": seed, "loss": loss, "max_iterations": max_iterations}
    reg = {"station_frame": station_frame}
    if mode is not None:
        reg |= {"mode": mode, "fixed": parse_fix(fix), "prior": parse_priors(priors)}
    solved = _solve_all(robot, rows, layouts, start, frame, how, reg, progress)
    rows, start, layouts, runs, kind, note, split = solved
    layout, run = layouts[kind], runs[kind]  # run: an IdentifyRun
    fit, phys, full = run.fit, run.physics, run.full
    if init_phys is not None:
        phys = compose_frames(init_phys, phys)
    if split is not None and split.kept:
        phys = dataclasses.replace(phys, regions=split.regions)
    warnings += run.warnings + note
    table = parameters_of(robot, layout, fit, phys, full)
    warnings += diagnostics(layout, fit.normal, fit.data_jacobian)
    cfg = _identified_config(robot, phys)
    header = _header(rows, phys)
    text = robot_toml(cfg, header)
    identified = robot_from_dict(tomllib.loads(text), source=str(out))
    result = _report(
        robot,
        identified,
        rows,
        layout,
        table,
        fit=fit,
        phys=phys,
        warnings=warnings,
        text=text,
        metrics={"fit": run.fit_metrics, "cv": run.cv},
        options={
            "loss": loss,
            "frame": frame,
            "station_frame": station_frame,
            "frames": frames,
            "folds": folds,
            "seed": seed,
            "max_iterations": max_iterations or iteration_budget(layout.n_free),
            "samples": samples,
            "regions": "none" if mode is None else str(mode),
            **({"init": str(init), "free": sorted(parse_fix(free, param="free"))} if init else {}),
        },
        config=config,
        out=out,
    )
    response = response_of(run.physics, rows, run.held_out)  # two payloads or more
    if response is not None:
        result["payload_response"] = response
    if run.orientation is not None:  # the measured orientation was fitted too
        result["orientation"] = run.orientation
    if start is not None:
        result["stations"] = stations_report(start, kind, runs, phys, table)
    if split is not None:  # with the frames of the sides and their SEs where it is kept
        frames = {"frames": result["stations"]["frames"]} if split.kept else {}
        result["regions"] = {**split.report, **frames}
    atomic_write_text(out, text)
    side = result if run.held_out is None else {**result, "cv_residuals": run.held_out}
    atomic_write_json(sidecar_of(out), side)
    return result


def _solve_all(robot, rows, layouts, start, frame, how, regions, progress) -> tuple:
    """Every identification: one per layout (station frame kind), then with ``regions`` (the
    options of :func:`cablecal.identify.regions.identify_regions`, with ``mode``) the split.

    Returns:
      ``(rows, start, layouts, runs, kind, note, split)``: the chosen identification's rows,
      stations, layouts and runs (the split's where it is kept), the frame kind chosen, its
      notes, and the :class:`~cablecal.identify.regions.RegionSplit` or None.
    """
    split = None
    with jax.enable_x64(True):
        frame0 = _start_frame(rows, frame) if start is None else start
        runs = {
            kind: identify_once(robot, rows, lay, frame0, kind=kind, progress=progress, **how)
            for kind, lay in layouts.items()
        }
        kind, note = choose_station_frame(runs, how["folds"])
        if "mode" in regions:
            one = (runs[kind], layouts[kind])
            split = identify_regions(robot, rows, *one, how=how, progress=progress, **regions)
            if split.kept:
                rows, start, layouts, runs = split.rows, split.start, split.layouts, split.runs
                kind = split.kind
        if progress is not None:
            progress(1, 1, {"stage": "done"})
    return rows, start, layouts, runs, kind, note, split


def _each(data: Any, args: dict[str, Any]) -> Any:
    """:func:`identify_robot` on ``data`` with the options of ``args`` (its locals) bound but
    ``out``, ``fix``, ``groups`` and ``extra``."""
    keep = {k: v for k, v in args.items() if k not in ("data", "out", "fix", "groups", "extra")}
    return functools.partial(identify_robot, data, **keep)


def _init_options(init, free, config, fix, frame, mode, extra=()) -> tuple:
    """``(init physics or None, groups to hold, frame)``: with ``init`` every group but the
    ``free`` ones and the rig groups ``extra`` (and the user's ``fix``) is held, and the frame
    is fitted only when freed."""
    if init is None:
        if free:
            raise InputError("needs an identified robot to start from (init)", param="free")
        return None, tuple(fix), frame
    if mode is not None:  # parse_regions' value
        raise InputError("an init keeps its own frames; regions are not searched", param="regions")
    if config is not None:
        msg = "the robot of an init is its own nominal robot; give init or config, not both"
        raise InputError(msg, param="config")
    freed = parse_fix(free, param="free") + tuple(extra)
    if not freed:
        raise InputError("name the parameter groups to estimate again (free)", param="init")
    phys, _ = load_physics(init)
    plat.refuse_platform_groups(phys.robot, free=free)  # a point mass has none to free
    groups = GROUPS + RIG_GROUPS + (PLATFORM_GROUPS if phys.robot.platform is not None else ())
    held = tuple(g for g in groups if g not in freed) + parse_fix(fix)
    return phys, held, "fit" if "frame" in freed else "none"


def _report(
    robot: Any,
    identified: Any,
    rows: Any,
    layout: Any,
    table: list[dict[str, Any]],
    *,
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
    how = "rigid" if options["frame"] == "fit" else "identity"
    tr = Transform(phys.frame_rotation, phys.frame_translation_m, 1.0, how, n_points=len(rows))
    result: dict[str, Any] = {
        "kind": "cablecal.identified_robot",
        **stamp("identify"),
        "created_at": created_at(),
        "config": str(config),
        "config_hash": robot.config_hash,
        "identified_config_hash": identified.config_hash,
        "toml_sha256": sha256_bytes(text.encode()),
        "data": rows.files,
        "rows": len(rows),
        "data_frame": rows.frame,
        "options": {
            "fix": sorted(  # groups with no free entry (a station frame's held scale is not)
                set(layout.groups) - {layout.groups[i] for i in np.flatnonzero(layout.free)}
            ),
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
