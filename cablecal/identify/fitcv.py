"""One identification of the rows: the fit on all rows, its metrics and its k-fold CV; and the
station frame kind (rigid / similarity) that the CV prefers.

Each CV fold is refitted from the nominal on the other folds' rows; every row's physics residual
comes from the fold that held it out (the sidecar's ``cv_residuals``, which ``fit --physics``
validates its residual candidates on).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from cablecal.identify.orientation import orientation_report, orientation_residual_rad
from cablecal.identify.solve import iteration_budget
from cablecal.identify.stations import StationStart
from cablecal.identify.workflow import fit_rows, metrics_on, residuals_on, rotvec
from cablecal.metrics import error_metrics
from cablecal.models.folds import make_folds
from cablecal.models.linear import fit_linear

__all__ = [
    "HELD_OUT_MAX_ROWS",
    "IdentifyRun",
    "identify_once",
    "choose_station_frame",
    "stations_report",
]


class IdentifyRun(NamedTuple):
    """One identification of the rows (:func:`identify_once`).

    Attributes:
      fit: the solver's result on all rows (:class:`cablecal.identify.solve.FitResult`).
      physics: the identified physics.  full: its (P,) deviations.
      fit_metrics: raw / linear / physics errors on the fitted rows.
      cv: the k-fold CV block (None without folds).
      held_out: the sidecar's ``cv_residuals`` table (None without folds or over
        :data:`HELD_OUT_MAX_ROWS` rows).
      warnings: the solve's and the folds' notes.
      fold_full: each fold's (P,) deviations.  fold_physics: each fold's physics.
      orientation: where the rows' measured orientations were fitted, the sidecar's
        ``orientation`` block (:func:`cablecal.identify.orientation.orientation_report`),
        else None.
    """

    fit: Any
    physics: Any
    full: np.ndarray
    fit_metrics: dict[str, Any]
    cv: dict[str, Any] | None
    held_out: dict[str, Any] | None
    warnings: list[str]
    fold_full: list[np.ndarray]
    fold_physics: list[Any]
    orientation: dict[str, Any] | None = None


def identify_once(
    robot,
    rows,
    layout,
    frame0,
    *,
    kind,
    folds,
    seed,
    loss,
    max_iterations,
    progress,
    warm=None,
    fold_frames=None,
):
    """One identification of the rows with ``layout``: the fit on all rows, its metrics, and
    the k-fold CV, as an :class:`IdentifyRun`. ``fold_frames``: ``fold_frames(f, train)`` the
    start frames of fold ``f``'s solve from its (N,) training-row mask (default: ``frame0``
    for every fold).

    ``warm``: ``(layout, full, fold_full)`` of another identification of the same rows and
    folds; each solve starts at its counterpart's values of the parameters both layouts share
    (the single ``frame`` group excepted), the rest at the start. A fold's start saw only that
    fold's training rows, so its CV stays the procedure's own."""
    stage = f"fit ({kind} station frames)" if kind else "fit"
    max_iterations = max_iterations or iteration_budget(layout.n_free)

    def main_part(done: int, total: int, info: dict) -> None:
        if progress is not None:
            progress(0, 1 + folds, {"stage": stage, **info})

    fit, phys, full = fit_rows(
        robot,
        rows,
        layout,
        frame0,
        np.ones(len(rows)),
        loss=loss,
        max_iterations=max_iterations,
        progress=main_part,
        z0=None if warm is None else warm_start(layout, warm[0], warm[1]),
    )
    meas = phys.robot_frame_m(rows.measured_m, rows.station)
    lin = fit_linear(meas, rows.target_m - meas)
    fit_metrics = metrics_on(phys, rows, np.ones(len(rows), bool), lin)
    notes = [] if fit.note is None else [fit.note]
    pose = rows.orientation_scale_m is not None and not isinstance(frame0, StationStart)
    if not folds:
        rot = orientation_report(phys, rows, fit, None) if pose else None
        return IdentifyRun(fit, phys, full, fit_metrics, None, None, notes, [], [], rot)
    how = {"folds": folds, "seed": seed, "loss": loss, "max_iterations": max_iterations}
    starts = None
    if warm is not None:
        starts = [warm_start(layout, warm[0], f) for f in warm[2]]
    frames = (lambda f, train: frame0) if fold_frames is None else fold_frames
    cv, resid, fold_full, fold_phys = _cv(
        robot, rows, layout, frames, progress=progress, starts=starts, **how
    )
    warn = notes + _cv_warnings(cv, folds, max_iterations)
    held = _held_out_table(rows, resid)
    rot = None
    if pose:  # each row's orientation residual from the fold that held it out
        held_rot = np.zeros((len(rows), 3))
        for val, fp in zip(make_folds(len(rows), folds, seed), fold_phys, strict=True):
            held_rot[val] = orientation_residual_rad(fp, rows, val)
        rot = orientation_report(phys, rows, fit, held_rot)
        if held is not None:
            held["rotation_residual_rad"] = held_rot.tolist()
    out = (fit, phys, full, fit_metrics, cv, held, warn, fold_full, fold_phys, rot)
    return IdentifyRun(*out)


def warm_start(layout, other, full: np.ndarray) -> np.ndarray:
    """The scaled free unknowns of ``layout`` at the values that ``full`` (the (P',) deviations
    of layout ``other``) gives the parameters of the same name, but the single ``frame``
    group; 0 (the layout's start) for the rest."""
    at = {n: i for i, n in enumerate(other.names) if other.groups[i] != "frame"}
    idx = np.flatnonzero(layout.free)
    z = np.zeros(len(idx))
    for j, i in enumerate(idx):
        if layout.names[i] in at:
            z[j] = (full[at[layout.names[i]]] - layout.start[i]) / layout.scale[i]
    return z


def choose_station_frame(runs: dict[str, IdentifyRun], folds: int) -> tuple[str, list[str]]:
    """The station frame kind of the lowest CV physics MAE (the only one when one was run;
    rigid without CV), and a note when the choice could not be made by CV."""
    if len(runs) == 1:
        return next(iter(runs)), []
    if not folds:
        return "rigid", ["station_frame auto without CV folds: rigid station frames kept"]
    return min(runs, key=lambda k: runs[k].cv["physics"]["mae_mm"]), []


def stations_report(start, kind, runs, phys, table) -> dict[str, Any]:
    """The ``stations`` block of the report: each station's frame, rows, standard errors and
    frame relative to the default station's, the kind chosen and the CV (physics MAE, mm) of
    every kind tried."""
    se = {r["name"]: r["se"] for r in table if r["group"] == "station_frame"}
    frames = {}
    r0, t0, s0 = phys.stations[start.default]
    for k, name in enumerate(start.labels):
        rot, tr, sc = phys.stations[name]
        # relative to the default station (what the data pin down; their common motion is
        # shared with the anchors): p_default = s_rel R_rel p + t_rel
        rel = {
            "scale": float(sc / s0),
            "rotvec_rad": rotvec(r0.T @ rot).tolist(),
            "translation_m": (r0.T @ (tr - t0) / s0).tolist(),
        }
        frames[name] = {
            "rows": int(np.sum(start.index == k)),
            "rotation": np.asarray(rot).tolist(),
            "rotvec_rad": rotvec(rot).tolist(),
            "translation_m": np.asarray(tr).tolist(),
            "scale": float(sc),
            "se": {key: se[f"station_frame[{name}].{key}"] for key in ("tx", "ty", "tz", "s")},
            "relative_to_default": rel,
        }
    cv = {k: (None if r.cv is None else r.cv["physics"]["mae_mm"]) for k, r in runs.items()}
    return {
        "source": start.source,
        "station_frame": kind,
        "default": start.default,
        "cv_physics_mae_mm": cv,
        "frames": frames,
    }


def _cv(robot, rows, layout, frames, *, folds, seed, loss, max_iterations, progress, starts):
    """k-fold CV of the physics. Each fold is solved from the layout's start, as the fit on all
    rows is: the error of the procedure itself. (A fold started at that fit converged in a
    fraction of the iterations, but on the paper's real 33 kg rows its CV physics MAE came out
    3 % lower, 4.753 -> 4.615 mm: the start had seen the fold's held-out rows.) The CV block
    lists each fold's iterations. ``frames(f, train)``: fold ``f``'s start frames."""
    masks = make_folds(len(rows), folds, seed)
    res: dict[str, list[np.ndarray]] = {"raw": [], "linear": [], "physics": []}
    held_out = np.zeros((len(rows), 3))  # each row's physics residual from the fold without it
    fold_full, fold_phys = [], []
    unconverged = 0
    iterations = []
    for f, val in enumerate(masks):
        train = (~val).astype(np.float64)

        def part(done: int, total: int, info: dict, f: int = f) -> None:
            if progress is not None:
                progress(f + 1, folds + 1, {"stage": f"fold {f + 1}/{folds}", **info})

        fit, phys, full = fit_rows(
            robot,
            rows,
            layout,
            frames(f, ~val),
            train,
            loss=loss,
            max_iterations=max_iterations,
            progress=part,
            strict=False,  # a fold only estimates the error: its last iterate is scored
            z0=None if starts is None else starts[f],
        )
        fold_full.append(full)
        fold_phys.append(phys)
        unconverged += not fit.converged
        iterations.append(int(fit.iterations))
        tr = train > 0
        meas = phys.robot_frame_m(rows.measured_m, rows.station)
        lin = fit_linear(meas[tr], rows.target_m[tr] - meas[tr])
        fold = residuals_on(phys, rows, val, lin)
        for k in res:  # pooled over the folds' held-out rows
            res[k].append(fold[k])
        held_out[val] = res["physics"][-1]
    out: dict[str, Any] = {k: _pool(v) for k, v in res.items()}
    out["unconverged_folds"] = int(unconverged)
    out["fold_iterations"] = iterations
    return out, held_out, fold_full, fold_phys


HELD_OUT_MAX_ROWS = 4000
"""The sidecar keeps each row's held-out physics residual up to this many rows (about 200 bytes
a row): a fit on the same rows with this physics prior (``FitOptions.physics``) scores its
residual candidates with them."""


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
