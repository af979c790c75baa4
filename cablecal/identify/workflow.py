"""``cablecal identify``: fit a robot config's physical parameters to measured rows.

Least squares through the static oracle (:mod:`cablecal.models.physics`), priors centred on the
nominal config (:mod:`cablecal.identify.params`), Levenberg-Marquardt in float64 on the CPU
with JAX Jacobians (:mod:`cablecal.identify.solve`). Residuals are ``measured - predicted`` in
the robot frame (the tracker frame mapped by the fitted rigid transform). Reported metrics are
in the compensators' terms (as ``cablecal evaluate``): ``physics`` is ``target - c(measured)``
with ``c`` the command the identified model needs to reach the measured point, beside ``raw``
(``target - measured``) and ``linear`` (:func:`cablecal.models.linear.fit_linear`), on the fitted
rows and on k-fold held-out rows (each fold refitted from the nominal). Everything is computed
before anything is written; the robot TOML and its ``.json`` sidecar are written atomically.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import ConfigError, InputError
from cablecal.identify.orientation import orientation_rows, pose_programs, stack_pose
from cablecal.identify.params import (
    RIG_GROUPS,
    Layout,
    deviations_of,
    make_layout,
    parse_fix,
    parse_priors,
)
from cablecal.identify.platform import (
    gauge_full,
    platform_fixes,
    posed_error_m,
    refuse_platform_groups,
)
from cablecal.identify.rigphysics import BOUNDED, rig_layout
from cablecal.identify.rows import Rows, load_rows
from cablecal.identify.solve import FitResult, last_value, solve
from cablecal.identify.stations import (
    StationStart,
    residual_and_jacobian,
    row_stations,
    station_residual_and_jacobian,
    station_start,
    station_table,
)
from cablecal.metrics import error_metrics
from cablecal.models.physics import Physics, nominal_of, reached, rotation_matrix, to_robot_frame
from cablecal.models.prior import PhysicsPrior
from cablecal.programs import stored_call
from cablecal.progress import ProgressFn
from cablecal.sim.config import load_robot, resolve_config
from cablecal.sim.robot import Robot

__all__ = ["LOSSES", "FRAMES", "fit_rows", "metrics_on", "residuals_on", "load_nominal", "rotvec"]

LOSSES = ("l2", "huber")
FRAMES = ("fit", "none")


def load_nominal(config: str | Path) -> Robot:
    """The nominal robot config; a model directory gets its own message.

    Raises:
      ConfigError: not a robot config TOML (a model directory, a missing or bad file).
    """
    p = resolve_config(config)
    if p.is_dir():
        model = (p / "model.json").exists()
        what = "a model directory (from 'cablecal fit')" if model else "a directory"
        raise ConfigError(f"{p} is {what}; identify needs a robot config TOML", param="config")
    return load_robot(p)


@partial(jax.jit, static_argnames=("n_cables",))
def _residual(z, base, idx, scale, n_cables, nom, rows, frame0):
    """(N, 3) robot-frame measured minus predicted (m) for scaled free unknowns ``z``."""
    full = base.at[idx].add(z * scale)
    dev = deviations_of(nom, n_cables, full)
    target, measured, lengths, payload = rows
    meas = to_robot_frame(dev["frame"], frame0[0], frame0[1], measured)
    return meas - reached(nom, dev, target, lengths, payload)


@partial(jax.jit, static_argnames=("n_cables",))
def _residual_and_jacobian(z, base, idx, scale, n_cables, nom, rows, frame0):
    """:func:`_residual` and its Jacobian (``stations.residual_and_jacobian``)."""
    return residual_and_jacobian(_residual, z, base, idx, scale, n_cables, nom, rows, frame0)


def rotvec(rotation: np.ndarray) -> np.ndarray:
    """(3,) rotation vector (rad) of a rotation matrix."""
    r = np.asarray(rotation, np.float64)
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0)))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = math.sin(angle)
    return 0.5 * axis if s < 1e-12 else axis * angle / (2.0 * s)


def _deviations(layout: Layout, full: np.ndarray) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, np.float64) for k, v in layout.unflatten(jnp.asarray(full)).items()}


def fit_rows(
    robot: Robot,
    rows: Rows,
    layout: Layout,
    frame0: tuple[np.ndarray, np.ndarray] | StationStart,
    mask: np.ndarray,
    *,
    loss: str,
    max_iterations: int | None,
    progress: ProgressFn | None = None,
    strict: bool = True,
    z0: np.ndarray | None = None,
) -> tuple[FitResult, Physics, np.ndarray]:
    """Fit the free parameters to the rows where ``mask`` is 1 (``strict``: as
    :func:`cablecal.identify.solve.solve`) from the layout's start, or from the scaled free
    unknowns ``z0`` (the priors stay centred on the layout's start).

    Args:
      robot: the nominal robot.
      rows: all rows.
      layout: parameters, fixed groups, priors.
      frame0: ``(R0, t0)``, the tracker -> robot start frame, or the stations and their start
        frames (:class:`cablecal.identify.stations.StationStart`: one frame per station).
      mask: (N,) 1 for fitted rows.
      loss: ``"l2"`` or ``"huber"``.
      max_iterations: LM iterations per round.
      progress: ``progress(done, total, info)``.

    Returns:
      ``(fit, physics, full)``: the solver's result, the identified physics (frame folded into
      its transform; with stations, its station table) and the (P,) deviations.
    """
    idx = np.flatnonzero(layout.free)
    both, key, rest = _programs(robot, rows, layout, frame0)
    n_rows, n_free, n_pad = len(rows), len(idx), int(rest[1].shape[0]) - len(idx)
    pose = rows.orientation_scale_m is not None and not isinstance(frame0, StationStart)
    if pose:  # the measured orientation too: each row's 3 more residuals follow the positions
        both, key, rest = pose_programs(robot.n_cables, rest, rows)
        mask, n_rows = np.concatenate([mask, mask]), 2 * n_rows
    keep = np.repeat(mask > 0, 3)

    def padded(z: np.ndarray) -> jax.Array:
        return jnp.asarray(np.concatenate([np.asarray(z, np.float64), np.zeros(n_pad)]))

    # each point tried gets its residual and Jacobian from one program (about a tenth dearer
    # than the residual alone): an accepted trial needs no second solve for its Jacobian
    @last_value
    def both_fn(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, j = stored_call(f"identify/residual_and_jacobian/{key}", both, padded(z), *rest)
        if pose:
            r, j = stack_pose(r, j, n_rows // 2)
        r = np.where(mask[:, None] > 0, np.asarray(r)[:n_rows], 0.0)
        return r, np.where(keep[:, None], np.asarray(j)[: 3 * n_rows, :n_free], 0.0)

    def data_fn(z: np.ndarray) -> np.ndarray:
        return both_fn(z)[0]

    def jac_fn(z: np.ndarray) -> np.ndarray:
        return both_fn(z)[1]

    groups = np.asarray(layout.groups)[idx]
    nom_value = {  # the compliances' nominal is 0
        "pulley_radius_m": float(np.asarray(robot.pulley_radius_m)),
        "weight_n_per_m": float(np.asarray(robot.cable_weight_n_per_m)),
    }
    start = layout.start
    lower = np.array(
        [
            -(nom_value.get(g, 0.0) + b) / s if g in BOUNDED else -np.inf
            for g, s, b in zip(groups, layout.scale[idx], start[idx], strict=True)
        ]
    )
    prior = np.isfinite(layout.prior[idx]).astype(np.float64)
    fit = solve(
        data_fn,
        jac_fn,
        np.zeros(len(idx)) if z0 is None else np.asarray(z0, np.float64),
        mask=mask.astype(np.float64),
        prior=prior,
        lower=lower,
        loss=loss,
        max_iterations=max_iterations,
        progress=progress,
        strict=strict,
    )
    full = start.copy()
    full[idx] += fit.z * layout.scale[idx]
    full = gauge_full(robot, layout, full, not pose)  # the values the residual used
    return fit, _physics(robot, _deviations(layout, full), frame0), full


FREE_BUCKET = 8
"""Free unknowns are padded to a multiple of this (scale 0, index past the parameter vector:
updates dropped, Jacobian columns cut off): nearby layouts share one compiled program."""
ROW_BUCKET = 32
"""Rows are padded to a multiple of this (copies of the first row, cut off again)."""


def _pad_rows(a: np.ndarray, n: int) -> jax.Array:
    a = np.asarray(a)
    return jnp.asarray(np.concatenate([a, np.repeat(a[:1], n - len(a), axis=0)]))


def _programs(robot: Robot, rows: Rows, layout: Layout, frame0: Any) -> tuple:
    """``(both, key, rest)``: the residual of the padded rows and its Jacobian, one function
    of ``(z, *rest)`` (``z`` padded to ``len(rest[1])`` unknowns), and the name of its stored
    program (one frame, or one per station). Padding: :data:`FREE_BUCKET`, :data:`ROW_BUCKET`."""
    idx = np.flatnonzero(layout.free)
    n_free = -(-max(len(idx), 1) // FREE_BUCKET) * FREE_BUCKET
    beyond = np.full(n_free - len(idx), len(layout.start))  # out of bounds: dropped
    n_rows = -(-len(rows) // ROW_BUCKET) * ROW_BUCKET
    n = robot.n_cables  # static; the rest are arguments of the stored programs
    rest = [
        jnp.asarray(layout.start),
        jnp.asarray(np.concatenate([idx, beyond])),
        jnp.asarray(np.concatenate([layout.scale[idx], np.zeros(len(beyond))])),
        nominal_of(robot),
        tuple(
            _pad_rows(a, n_rows)
            for a in (rows.target_m, rows.measured_m, rows.lengths_m, rows.payload_kg)
        ),
    ]
    if isinstance(frame0, StationStart):
        s = len(frame0.labels)
        both = lambda zz, *a: station_residual_and_jacobian(zz, *a[:3], n, s, *a[3:])  # noqa: E731
        index, *frames = frame0.arrays()
        start = (_pad_rows(index, n_rows), *frames)
        return both, f"stations/{n}/{s}", (*rest, start)
    both = lambda zz, *a: _residual_and_jacobian(zz, *a[:3], n, *a[3:])  # noqa: E731
    return both, str(n), (*rest, (jnp.asarray(frame0[0]), jnp.asarray(frame0[1])))


def _physics(robot: Robot, dev: dict[str, np.ndarray], frame0: Any) -> Physics:
    """The identified physics: the frame deviations folded into the whole transform(s)."""
    rot = np.asarray(rotation_matrix(jnp.asarray(dev["frame"][:3])))
    tau = dev["frame"][3:]
    dev["frame"] = np.zeros(6)
    if isinstance(frame0, StationStart):
        table = station_table(frame0, dev.pop("station_frame"))
        r_def, t_def, _ = table[frame0.default]
        return Physics(robot, dev, r_def, t_def, table, frame0.default)
    return Physics(robot, dev, rot @ frame0[0], rot @ frame0[1] + tau)


def residuals_on(
    physics: Physics, rows: Rows, sel: np.ndarray, linear: Any
) -> dict[str, np.ndarray]:
    """(N, 3) ``raw``, ``linear`` and ``physics`` residuals (command space, m) on the rows ``sel``.

    Args:
      physics: the identified physics (its frame maps the measured points).
      rows: all rows.
      sel: (N,) bool, the rows to score.
      linear: a fitted :class:`cablecal.models.linear.LinearBaseline` (robot-frame inputs).
    """
    prior = PhysicsPrior.identified(physics)
    measured = rows.measured_m[sel]
    station = None if rows.station is None or physics.stations is None else rows.station[sel]
    meas = prior.robot_frame_m(measured, station)
    target = rows.target_m[sel]
    return {
        "raw": target - meas,
        "linear": target - meas - np.asarray(linear.error_m(meas)),
        "physics": target - measured - _prior_error_m(prior, rows, sel, measured, station),
    }


def _prior_error_m(prior: PhysicsPrior, rows: Rows, sel: np.ndarray, measured, station):
    """``prior.error_m`` of the rows ``sel``; rows commanded at orientations of their own
    inverted at them (:func:`cablecal.identify.platform.posed_error_m`)."""
    posed = None if rows.posed_rot_rad is None else rows.posed_rot_rad[sel]
    return posed_error_m(prior, measured, rows.payload_kg[sel], station, posed)


def metrics_on(
    physics: Physics, rows: Rows, sel: np.ndarray, linear: Any
) -> dict[str, dict[str, float]]:
    """The metrics (:func:`cablecal.metrics.error_metrics`) of :func:`residuals_on`."""
    return {k: error_metrics(v) for k, v in residuals_on(physics, rows, sel, linear).items()}


def setup(
    config: str | Path,
    data: list[str | Path],
    *,
    fix: tuple[str, ...] | list[str],
    priors: Any,
    frame: str,
    samples: int | None = None,
    seed: int = 0,
    station_frame: str = "auto",
    frames: str = "per-file",
    init: Physics | None = None,
    extra: tuple[str, ...] = (),
) -> tuple[Robot, Rows, dict[str, Layout], StationStart | None, list[str]]:
    """Load the nominal robot and the rows (a seeded subset of ``samples`` rows when given);
    the rows' stations (:func:`cablecal.identify.stations.row_stations`, kept in
    ``rows.station``); build the layouts; refuse too few rows.

    With ``init`` (an identified physics) the nominal robot is its robot, the measured points
    are mapped into the robot frame by its frame (each row by its station's), and the layout
    starts from its deviations (the priors of the free groups centred on them); ``config`` is
    not read. ``extra``: the rig groups to identify too (an init's own: held unless freed).

    Returns:
      ``(robot, rows, layouts, start, warnings)``: ``layouts`` maps "" (one frame) or the
      station frame kinds to try ("rigid", "similarity"; both for ``station_frame="auto"``) to
      layouts; ``start`` the stations and their start frames (None: one frame).
    """
    robot = load_nominal(config) if init is None else init.robot
    if samples is not None and samples < 1:
        raise InputError(f"must be >= 1, got {samples}", param="samples")
    rows = load_rows(list(data), robot).subset(samples, seed)
    if init is not None:
        mapped = init.robot_frame_m(rows.measured_m, rows.station)
        rows = dataclasses.replace(rows, measured_m=mapped, frame="robot", station=None)
        frames = "shared"
    refuse_platform_groups(robot, fix=fix, priors=priors)
    fixed, warnings = platform_fixes(robot, parse_fix(fix))
    if frame == "none":
        if rows.frame == "tracker":
            src = next(f["path"] for f in rows.files if f["frame"] == "tracker")
            raise InputError(
                f"{src} is measured in the tracker frame, so the frame must be fitted ('fit')",
                param="frame",
            )
        fixed = (*fixed, "frame")
    labels, source = row_stations(rows, frames if frame == "fit" else "shared")
    start = (
        None
        if labels is None
        else station_start(rows, labels, source, station_frame, frame == "fit")
    )
    rows = dataclasses.replace(rows, station=None if start is None else labels)
    rows, notes = orientation_rows(robot, rows, start is not None, init)
    warnings += notes
    prior, on_platform = parse_priors(priors), robot.platform is not None
    if init is not None:  # an init's own rig groups, and those named (free)
        extra = tuple(g for g in RIG_GROUPS if g in init.deviations or g in extra)
    if start is None:
        lay = make_layout(robot.n_cables, fixed, prior, platform=on_platform, extra=extra)
        layouts = {"": lay}
        if init is not None:
            lay = layouts[""]
            zero = {g: np.zeros(s) for g, s in lay.shapes.items()}  # for the init's missing
            base = np.concatenate(
                [np.asarray(init.deviations.get(g, zero[g]), np.float64).reshape(-1) for g in zero]
            )
            layouts[""] = dataclasses.replace(lay, base=base)
    else:
        kinds = ("rigid", "similarity") if station_frame == "auto" else (station_frame,)
        layouts = {
            k: make_layout(
                robot.n_cables,
                fixed,
                prior,
                start.labels,
                k == "similarity",
                start.default,
                platform=on_platform,
                extra=extra,
            )  # fmt: skip
            for k in kinds
        }
    for k, lay in layouts.items():  # the drum's nominal start; winches that cross no layer
        layouts[k], notes = rig_layout(robot, rows.lengths_m, lay)
    warnings += notes
    n_free = max(lay.n_free for lay in layouts.values())
    need = math.ceil((n_free + 1) / 3) + 1
    if len(rows) < need:
        raise InputError(
            f"{len(rows)} rows give {3 * len(rows)} residuals for {n_free} free "
            f"parameters; need at least {need} rows, or fix parameter groups",
            param="data",
        )
    e = robot.errors
    if init is None and any(
        np.any(np.asarray(v) != 0) for v in (e.anchor_offset_m, e.winch_scale, e.winch_homing_m)
    ):
        warnings.append("config: its [errors] are ignored: identify starts from the nominal values")
    return robot, rows, layouts, start, warnings
