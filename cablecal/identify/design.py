"""Measurement-pose planning: the rows to measure so that ``identify`` determines the robot.

Optimal experiment design at the nominal robot. A candidate pool of ``K x N`` poses is drawn
with ``simulate``'s own samplers (uniform targets in the workspace box,
:func:`cablecal.sim.sampling.sample_targets`; with a spread, orientations uniform in a ball
about the platform's, :func:`cablecal.sim.sampling.sample_orientations`). Each candidate's
Jacobian of the predicted measurement (the tool point's position and, where the robot's
reflectors measure it, its orientation scaled by their baseline) with respect to identify's
free parameters comes from identify's own residual program at the nominal
(:func:`cablecal.identify.workflow.fit_rows`'s, :mod:`cablecal.identify.orientation`'s): the
same layout, priors, gauge and lengths (the controller's, at each pose's orientation). A
candidate whose nominal rest is not finite (no equilibrium, no command) is not reachable and
is dropped.

The rows are picked greedily. The information matrix in identify's scaled unknowns starts at
its prior, ``A_0 = diag(1 where the prior is finite, RIDGE where flat)``, and each row adds
``J_i^T J_i / sigma^2`` (``sigma``: the tracker's noise, its RMS over the pool: identify's one
noise level); the covariance ``C = A^-1`` is carried by rank-k (Woodbury) updates; each
step takes the row of the largest gain by the criterion (:mod:`cablecal.identify.criteria`).

The standard errors predicted for the plan and for the same number of uniform rows (the
first ``N`` of the sampler, ``simulate --samples N`` with the same seed) are those identify's
parameter table reports (``sqrt(diag(A^-1))`` times the scale); the attachment and tool
points' in the identification's gauge (their rigid motion, a translation where the
orientation is measured, projected out: :func:`cablecal.models.platform_physics.gauge_projector`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import InputError
from cablecal.identify.criteria import CRITERIA, row_gain
from cablecal.identify.orientation import orientation_rows, pose_programs
from cablecal.identify.params import make_layout, parse_fix, parse_priors
from cablecal.identify.platform import platform_fixes, refuse_platform_groups
from cablecal.identify.rigphysics import rig_layout
from cablecal.identify.rows import Rows, posed_orientations
from cablecal.identify.workflow import FRAMES, ROW_BUCKET, _programs
from cablecal.models.platform_physics import gauge_projector
from cablecal.programs import stored_call
from cablecal.progress import ProgressFn
from cablecal.sim.robot import Robot, command_lengths
from cablecal.sim.sampling import sample_orientations, sample_targets

__all__ = [
    "CRITERIA",
    "RIDGE",
    "Candidates",
    "candidates",
    "chunk_rows_for",
    "greedy_pick",
    "information",
    "pool_of",
    "standard_errors",
]

RIDGE = 1e-6
"""The start information of a flat-prior unknown (the frame's: scaled 1 mrad / 1 mm), so that
the greedy start is well posed."""
CHUNK_ROWS = 320
"""Candidates are evaluated in blocks of this many rows by default (one program for every
block); :func:`chunk_rows_for` gives the block of an ``N``-row identify's own program."""


def chunk_rows_for(samples: int) -> int:
    """The rows of the program an identify of ``samples`` rows runs (its row bucket), so that
    a plan's blocks and the identification of the plan share one compiled program."""
    return -(-max(int(samples), 1) // ROW_BUCKET) * ROW_BUCKET


@dataclasses.dataclass(frozen=True)
class Candidates:
    """A candidate pool at the nominal robot.

    Attributes:
      target_m: (M, 3) targets (m).  rot_rad: (M, 3) commanded orientations (rad) or None.
      jacobian: (M, k, P) each row's scaled Jacobian ``J_i / sigma`` (k = 3, or 6 with the
        orientation) in identify's scaled free unknowns.
      reachable: (M,) the nominal rest is finite.
      names, groups: (P,) the free unknowns' labels and groups.  scale: (P,) their scales.
      prior: (P,) the start information (1, or :data:`RIDGE` for a flat prior).
      sigma_m: the noise level the Jacobians are divided by.
      gauge: ``(index, projector)`` of the attachment and tool coordinates in the free
        unknowns and their gauge projector, or None.
      orientation: whether the measured orientation is in the rows.
      sigma_row_m: (M,) each row's own tracker noise (m a coordinate); None: ``sigma_m``.
    """

    target_m: np.ndarray
    rot_rad: np.ndarray | None
    jacobian: np.ndarray
    reachable: np.ndarray
    names: tuple[str, ...]
    groups: tuple[str, ...]
    scale: np.ndarray
    prior: np.ndarray
    sigma_m: float
    gauge: tuple[np.ndarray, np.ndarray] | None
    orientation: bool
    sigma_row_m: np.ndarray | None = None


def _rows(robot: Robot, target_m: np.ndarray, rot: np.ndarray | None, payload_kg: float) -> Rows:
    """The candidates as identify's rows: measured at the target (the Jacobian does not depend
    on it but through the frame), the nominal controller's lengths at each pose."""
    posed = posed_orientations(robot, rot)
    with jax.enable_x64(True):
        kw = {} if posed is None else {"rotvec_rad": jnp.asarray(posed)}
        lengths = np.asarray(command_lengths(robot, jnp.asarray(target_m), **kw), np.float64)
    n = len(target_m)
    measured_rot = None
    if robot.platform is not None:
        own = np.asarray(robot.platform.command_rotvec_rad, np.float64).reshape(1, 3)
        measured_rot = np.repeat(own, n, axis=0) if rot is None else np.asarray(rot)
    return Rows(
        target_m=np.asarray(target_m, np.float64),
        measured_m=np.asarray(target_m, np.float64),
        payload_kg=np.full(n, float(payload_kg)),
        lengths_m=lengths,
        file_index=np.zeros(n, np.int64),
        frame="robot",
        files=[],
        measured_rot_rad=measured_rot,
        target_rot_rad=None if rot is None else np.asarray(rot, np.float64),
        posed_rot_rad=posed,
    )


def _block(rows: Rows, a: int, b: int) -> Rows:
    """Rows ``a:b`` (the fields the residual programs read)."""

    def cut(x: Any) -> Any:
        return None if x is None else x[a:b]

    return dataclasses.replace(
        rows,
        target_m=rows.target_m[a:b],
        measured_m=rows.measured_m[a:b],
        payload_kg=rows.payload_kg[a:b],
        lengths_m=rows.lengths_m[a:b],
        file_index=rows.file_index[a:b],
        measured_rot_rad=cut(rows.measured_rot_rad),
        target_rot_rad=cut(rows.target_rot_rad),
        posed_rot_rad=cut(rows.posed_rot_rad),
    )


def _row_noise_m(robot: Robot, target_m: np.ndarray) -> np.ndarray:
    """Each row's tracker noise (m a coordinate) at its target."""
    dist = np.linalg.norm(np.asarray(target_m) - np.asarray(robot.tracker_m), axis=1)
    return float(robot.noise_base_m) + float(robot.noise_per_m) * dist


def _rms(sigma_m: np.ndarray) -> float:
    return max(float(np.sqrt(np.mean(np.asarray(sigma_m) ** 2))), 1e-9)


def candidates(
    robot: Robot,
    samples: int,
    *,
    payload_kg: float,
    rot_spread_mrad: float = 0.0,
    seed: int = 0,
    frame: str = "fit",
    fix: tuple[str, ...] = (),
    priors: Any = None,
    chunk_rows: int = CHUNK_ROWS,
    progress: ProgressFn | None = None,
) -> Candidates:
    """The pool of ``samples`` candidates (simulate's uniform sampler with ``seed``) and their
    scaled Jacobians at the nominal robot (identify's layout for ``frame``, ``fix``,
    ``priors``), evaluated in blocks of ``chunk_rows`` rows.

    Raises:
      InputError: a bad frame, fix or prior (as identify's).
    """
    if frame not in FRAMES:
        raise InputError(f"unknown frame {frame!r}; use one of {FRAMES}", param="frame")
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    target = sample_targets(lo, hi, samples, "uniform", seed=seed)
    rot = None
    if rot_spread_mrad > 0:
        own = np.asarray(robot.platform.command_rotvec_rad, np.float64)
        rot = sample_orientations(own, samples, rot_spread_mrad, seed=seed)
    return pool_of(
        robot,
        target,
        rot,
        payload_kg=payload_kg,
        frame=frame,
        fix=fix,
        priors=priors,
        chunk_rows=chunk_rows,
        progress=progress,
    )


def pool_of(
    robot: Robot,
    target_m: np.ndarray,
    rot_rad: np.ndarray | None,
    *,
    payload_kg: float,
    frame: str = "fit",
    fix: tuple[str, ...] = (),
    priors: Any = None,
    chunk_rows: int = CHUNK_ROWS,
    progress: ProgressFn | None = None,
) -> Candidates:
    """The candidates at the poses ``target_m`` (M, 3) and commanded orientations ``rot_rad``
    (M, 3, or None: the platform's own): their scaled Jacobians at the nominal robot, as
    :func:`candidates` (whose sampled poses it is given).

    Raises:
      InputError: a bad frame, fix or prior (as identify's).
    """
    if frame not in FRAMES:
        raise InputError(f"unknown frame {frame!r}; use one of {FRAMES}", param="frame")
    target = np.asarray(target_m, np.float64).reshape(-1, 3)
    rot = None if rot_rad is None else np.asarray(rot_rad, np.float64).reshape(-1, 3)
    rows = _rows(robot, target, rot, payload_kg)
    refuse_platform_groups(robot, fix=fix, priors=priors)
    fixed, _ = platform_fixes(robot, parse_fix(fix))
    if frame == "none":
        fixed = (*fixed, "frame")
    rows, _ = orientation_rows(robot, rows, False)
    layout = make_layout(
        robot.n_cables, fixed, parse_priors(priors), platform=robot.platform is not None
    )
    layout, _ = rig_layout(robot, rows.lengths_m, layout)
    pose = rows.orientation_scale_m is not None
    idx = np.flatnonzero(layout.free)
    k = 6 if pose else 3
    m = len(rows)
    pad = -(-m // chunk_rows) * chunk_rows
    order = np.concatenate([np.arange(m), np.zeros(pad - m, np.int64)])
    full = dataclasses.replace(  # padded with copies of the first row, cut off again
        rows,
        **{
            f.name: getattr(rows, f.name)[order]
            for f in dataclasses.fields(rows)
            if isinstance(getattr(rows, f.name), np.ndarray)
        },
    )
    jac = np.empty((pad, k, len(idx)))
    for a in range(0, pad, chunk_rows):
        block = _block(full, a, a + chunk_rows)
        both, key, rest = _programs(robot, block, layout, (np.eye(3), np.zeros(3)))
        if pose:
            both, key, rest = pose_programs(robot.n_cables, rest, block)
        z = jnp.zeros(int(rest[1].shape[0]))
        _, j = stored_call(f"identify/residual_and_jacobian/{key}", both, z, *rest)
        j = np.asarray(j).reshape(-1, k, int(rest[1].shape[0]))[:chunk_rows, :, : len(idx)]
        jac[a : a + chunk_rows] = j
        if progress is not None:
            progress(min(a + chunk_rows, m), m, {"phase": "jacobians"})
    jac = jac[:m]
    reachable = np.all(np.isfinite(jac.reshape(m, -1)), axis=1)
    sigma_row = _row_noise_m(robot, target)
    sigma = _rms(sigma_row)
    jac = np.where(reachable[:, None, None], jac, 0.0) / sigma
    names = tuple(str(layout.names[i]) for i in idx)
    groups = tuple(str(layout.groups[i]) for i in idx)
    prior = np.where(np.isfinite(layout.prior[idx]), 1.0, RIDGE)
    gauge = None
    if robot.platform is not None:
        at = np.flatnonzero(np.isin(groups, ("attachment_m", "tool_m")))
        p = robot.platform
        proj = gauge_projector(np.asarray(p.attachments_m), np.asarray(p.tool_m), not pose)
        gauge = (at, proj) if len(at) == proj.shape[0] else None
    return Candidates(
        target_m=target,
        rot_rad=rot,
        jacobian=jac,
        reachable=reachable,
        names=names,
        groups=groups,
        scale=np.asarray(layout.scale[idx], np.float64),
        prior=prior,
        sigma_m=sigma,
        sigma_row_m=sigma_row,
        gauge=gauge,
        orientation=pose,
    )


def _logdet(a: np.ndarray) -> float:
    return float(np.linalg.slogdet(a)[1])


def greedy_pick(
    pool: Candidates,
    samples: int,
    *,
    criterion: str = "d",
    allowed: np.ndarray | None = None,
    progress: ProgressFn | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(chosen, logdet)``: ``samples`` distinct candidate indices picked greedily by
    ``criterion`` from the reachable (and ``allowed``) ones, and ``log det A`` after each pick
    (``samples + 1`` values, the prior's first: non-decreasing).

    Raises:
      InputError: unknown criterion (``criterion``), more samples than reachable candidates
        (``samples``).
    """
    if criterion not in CRITERIA:
        raise InputError(
            f"unknown criterion {criterion!r}; use one of {CRITERIA}", param="criterion"
        )
    ok = pool.reachable.copy() if allowed is None else pool.reachable & allowed
    if samples > int(ok.sum()):
        raise InputError(
            f"{samples} rows asked, but only {int(ok.sum())} of the {len(ok)} candidates are "
            "reachable; ask fewer rows or more candidates",
            param="samples",
        )
    j = pool.jacobian  # (M, k, P), already / sigma
    k = j.shape[1]
    a0 = np.diag(pool.prior)
    c = np.diag(1.0 / pool.prior)
    g = j @ c  # (M, k, P): J_i C
    weight = np.zeros(len(pool.prior))
    weight[[i for i, grp in enumerate(pool.groups) if grp == "anchor_m"]] = 1.0
    weight *= pool.scale**2  # variances in m^2
    eye = np.eye(k)
    chosen: list[int] = []
    logdet = [_logdet(a0)]
    for step in range(samples):
        s = eye + g @ np.swapaxes(j, 1, 2)  # (M, k, k): I + J_i C J_i^T
        gain = np.where(ok, row_gain(criterion, s, g, np.diag(c), weight), -np.inf)
        i = int(np.argmax(gain))
        chosen.append(i)
        ok[i] = False
        u = g[i]  # (k, P)
        s_inv_u = np.linalg.solve(s[i], u)  # (k, P)
        c = c - u.T @ s_inv_u
        c = 0.5 * (c + c.T)
        g = g - (g @ j[i].T) @ s_inv_u
        logdet.append(logdet[-1] + float(np.linalg.slogdet(s[i])[1]))
        if progress is not None:
            progress(step + 1, samples, {"phase": "pick", "criterion": criterion})
    return np.asarray(chosen, np.int64), np.asarray(logdet)


def information(pool: Candidates, index: np.ndarray) -> np.ndarray:
    """(P, P) ``A`` of the rows ``index``: the prior plus their ``J^T J / sigma^2``."""
    jj = pool.jacobian[np.asarray(index, np.int64)].reshape(-1, len(pool.prior))
    return np.diag(pool.prior) + jj.T @ jj


def standard_errors(
    pool: Candidates, index: np.ndarray, cov: np.ndarray | None = None
) -> dict[str, Any]:
    """The predicted standard errors (mm) of the rows ``index``: the largest coordinate's and
    the RMS over the coordinates of the anchors, attachment points and tool point (the last
    two in the identification's gauge), each anchor's and attachment point's 3D spread
    ``sqrt(trace)`` (its largest: ``point_max_mm``), with ``log det A``; from ``cov`` (P, P;
    physical units) where given, else ``A^-1``.

    Returns:
      ``{"logdet", "rows", "anchor_m": {"max_mm", "rms_mm", "point_max_mm"},
      "attachment_m": ..., "tool_m": ..., "winch_homing_m": ...}`` (the groups the layout
      frees).
    """
    a = information(pool, index)
    if cov is None:
        cov = np.linalg.inv(a) * np.outer(pool.scale, pool.scale)  # physical units
    var = np.diag(cov).copy()
    if pool.gauge is not None:
        at, proj = pool.gauge
        var[at] = np.diag(proj @ cov[np.ix_(at, at)] @ proj.T)
    se = np.sqrt(np.maximum(var, 0.0)) * 1e3
    out: dict[str, Any] = {"logdet": _logdet(a), "rows": int(len(index))}
    groups = np.asarray(pool.groups)
    for grp in ("anchor_m", "attachment_m", "tool_m", "winch_homing_m"):
        sel = groups == grp
        if sel.any():
            out[grp] = {
                "max_mm": float(se[sel].max()),
                "rms_mm": float(np.sqrt(np.mean(se[sel] ** 2))),
            }
            if grp in ("anchor_m", "attachment_m"):  # each point's sqrt(trace): its 3D spread
                point = np.sqrt(np.sum(se[sel].reshape(-1, 3) ** 2, axis=1))
                out[grp]["point_max_mm"] = float(point.max())
    return out
