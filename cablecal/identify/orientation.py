"""The orientation residual of a platform identification: the measured orientation fitted too.

A platform dataset can carry the measured orientation (``measured_rx,_ry,_rz``, rotation
vectors, rad; the reflectors' rigid fit). Where it does, the identification fits, beside each
row's position residual ``measured - tool point`` (m), the rotation left between the measured
orientation and the physics' rest orientation, ``vee(E - E^T) / 2`` of ``E = R_F R_meas
R_pred^T`` (``R_F`` the tracker -> robot rotation; equal to ``log E`` to third order in its
angle, a fraction of a milliradian here, and smooth at the identity, where ``log`` is not),
times :func:`orientation_scale_m`: the three more residuals a row are then in metres of the
same noise as the position's, and the solver's one noise level, robust weights and priors
treat them as it treats positions (:mod:`cablecal.identify.solve`).

The scale: the tracker's noise of a row is ``sigma`` per axis on the tool point and
``sigma / baseline`` on the orientation (a rigid fit of reflectors ``baseline`` from their
centroid, RMS; ``cablecal.sim.platform_reach``), so the ratio is the reflectors' baseline for
every row. A config without reflectors gives no scale: its orientation columns are not used
(a warning says so). The data's own ratio (RMS of the fitted orientation residual times the
scale over the RMS of the position residual) is reported beside it (``noise_ratio``: 1 where
the scale is right).

Not used (a warning): rows of several measurement stations or regions (each station's frame
would rotate its orientations too; not built), a point-mass robot (no orientation).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.data.orientation import matrix_to_rotvec, rotvec_to_matrix
from cablecal.identify.params import deviations_of
from cablecal.metrics import rotation_metrics
from cablecal.models.frames import rotation_matrix, to_robot_frame
from cablecal.models.physics import nominal_of
from cablecal.models.platform_physics import gauge_projector, reached_rotation
from cablecal.rotation import exp_rotvec

__all__ = [
    "orientation_scale_m",
    "orientation_rows",
    "pose_programs",
    "stack_pose",
    "orientation_residual_rad",
    "orientation_report",
]


def orientation_scale_m(robot: Any) -> float | None:
    """The ratio (m/rad) of a row's position noise to its orientation noise: the reflectors'
    RMS distance from their centroid, or None (a point mass, fewer than 3 reflectors)."""
    if robot.platform is None:
        return None
    refl = np.asarray(robot.platform.reflectors_m, np.float64).reshape(-1, 3)
    if len(refl) < 3:  # as cablecal.sim.platform_reach.reflector_baseline_m (not imported: MJX)
        return None
    base = float(np.sqrt(np.mean(np.sum((refl - refl.mean(axis=0)) ** 2, axis=1))))
    return base if base > 0 else None


def orientation_rows(robot: Any, rows: Any, stations: bool, init: Any = None) -> tuple[Any, list]:
    """``(rows, warnings)``: the rows with ``orientation_scale_m`` set where their measured
    orientation enters the fit, else without orientations (and a warning why not).

    Args:
      robot: the nominal robot.  rows: :class:`cablecal.identify.rows.Rows`.
      stations: the rows have several measurement stations (their frames).
      init: an identified physics the rows' positions were mapped by (its frame rotates the
        orientations too), or None.
    """
    if rows.measured_rot_rad is None:
        return rows, []
    scale = orientation_scale_m(robot)
    why = None
    if robot.platform is None:
        why = "the robot is a point mass"
    elif scale is None:
        why = "the config's platform has fewer than 3 reflectors (its orientation noise unknown)"
    elif stations or (init is not None and init.stations is not None):
        why = "the rows have several measurement stations (not built for orientations)"
    if why is not None:
        note = f"orientation: the measured orientation columns are not used: {why}"
        return dataclasses.replace(rows, measured_rot_rad=None), [note]
    rot = rows.measured_rot_rad
    if init is not None:  # the positions were mapped by the init's frame: so are orientations
        rm = np.asarray(init.frame_rotation) @ rotvec_to_matrix(rot)
        rot = matrix_to_rotvec(rm)
    note = (
        f"orientation: the measured orientation is fitted too (3 residuals a row, weighted as "
        f"the position's: x {scale:.4g} m/rad, the reflectors' baseline); the reflectors fix "
        "the platform frame's orientation, so the attachment offsets' net rotation is "
        "estimated and only their net translation held"
    )
    return dataclasses.replace(rows, measured_rot_rad=rot, orientation_scale_m=scale), [note]


def _vee_residual(r_meas: jax.Array, r_pred: jax.Array) -> jax.Array:
    """(N, 3) ``vee(E - E^T) / 2`` of ``E = R_meas R_pred^T`` (rad, to third order)."""
    e = jnp.einsum("nij,nkj->nik", r_meas, r_pred)
    return 0.5 * jnp.stack(
        [e[:, 2, 1] - e[:, 1, 2], e[:, 0, 2] - e[:, 2, 0], e[:, 1, 0] - e[:, 0, 1]], axis=1
    )


@partial(jax.jit, static_argnames=("n_cables",))
def _pose_residual(z, base, idx, scale, n_cables, nom, rows, frame0):
    """(N, 6): the position residual (m) and the scaled orientation residual (m); ``rows``
    the position residual's and the measured orientations (N, 3) and their scale ()."""
    full = base.at[idx].add(z * scale)
    dev = deviations_of(nom, n_cables, full)
    target, measured, lengths, payload, measured_rot, weight, *posed = rows
    meas = to_robot_frame(dev["frame"], frame0[0], frame0[1], measured)
    w0 = posed[0] if posed else None  # each row's commanded orientation, or the platform's
    tool, r_pred = reached_rotation(nom, dev, target, lengths, payload, rotvec_rad=w0)
    r_frame = rotation_matrix(dev["frame"][:3]) @ frame0[0]
    r_meas = jnp.einsum("ij,njk->nik", r_frame, jax.vmap(exp_rotvec)(measured_rot))
    return jnp.concatenate([meas - tool, weight * _vee_residual(r_meas, r_pred)], axis=1)


@partial(jax.jit, static_argnames=("n_cables",))
def _pose_residual_and_jacobian(z, base, idx, scale, n_cables, nom, rows, frame0):
    """:func:`_pose_residual` and its (6N, P) Jacobian from one forward-mode pass."""
    args = (base, idx, scale, n_cables, nom, rows, frame0)
    j, r = jax.jacfwd(lambda zz: (_pose_residual(zz, *args),) * 2, has_aux=True)(z)
    return r, j.reshape(-1, z.shape[0])


def pose_programs(n_cables: int, rest: list, rows: Any) -> tuple[Any, str, tuple]:
    """``(both, key, rest)`` of the pose residual, as ``identify.workflow._programs`` gives
    them for positions (``rest``: its arguments, the padded rows at 4, the start frame at 5),
    with the padded measured orientations and the scale added to the rows (and, for rows
    commanded at orientations of their own, ``rows.posed_rot_rad``: each row's rest starts
    there; another program)."""
    n_pad = int(rest[4][0].shape[0])
    nom = rest[3]
    gauge = gauge_projector(np.asarray(nom.attachments_m), np.asarray(nom.tool_m), False)
    nom = nom.replace(gauge=jnp.asarray(gauge))  # a translation of the platform points only

    def padded(a: np.ndarray) -> jax.Array:
        a = np.asarray(a, np.float64)
        return jnp.asarray(np.concatenate([a, np.repeat(a[:1], n_pad - len(a), axis=0)]))

    extra = (padded(rows.measured_rot_rad), jnp.asarray(float(rows.orientation_scale_m)))
    key = f"pose/{n_cables}"
    if rows.posed_rot_rad is not None:
        extra, key = (*extra, padded(rows.posed_rot_rad)), f"{key}/posed"
    both = lambda zz, *a: _pose_residual_and_jacobian(zz, *a[:3], n_cables, *a[3:])  # noqa: E731
    return both, key, (*rest[:3], nom, (*rest[4], *extra), *rest[5:])


def stack_pose(r: Any, j: Any, n_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The pose program's ``(N_pad, 6)`` residual and ``(6 N_pad, P)`` Jacobian as the solver's
    rows: ``(2 n, 3)`` (the positions, then the orientations) and ``(6 n, P)``."""
    r = np.asarray(r)[:n_rows]
    j = np.asarray(j).reshape(-1, 6, np.shape(j)[-1])[:n_rows]
    r2 = np.concatenate([r[:, :3], r[:, 3:]])
    j2 = np.concatenate([j[:, :3].reshape(-1, j.shape[-1]), j[:, 3:].reshape(-1, j.shape[-1])])
    return r2, j2


@jax.jit
def _rotation_of(nom, dev, target, lengths, payload, rotvec=None):
    return reached_rotation(nom, dev, target, lengths, payload, rotvec_rad=rotvec)[1]


def orientation_residual_rad(physics: Any, rows: Any, sel: np.ndarray) -> np.ndarray:
    """(n, 3) ``log(R_F R_meas R_pred^T)`` (rad) on the rows ``sel``: the measured orientation
    against the physics' rest orientation for the rows' commands (float64; each rest started
    at its row's commanded orientation where the rows have their own, ``rows.posed_rot_rad``)."""
    posed = () if rows.posed_rot_rad is None else (rows.posed_rot_rad[sel],)
    with jax.enable_x64(True):
        robot, dev = physics.in_float64()
        pred = np.asarray(
            _rotation_of(
                nominal_of(robot),
                dev,
                jnp.asarray(rows.target_m[sel]),
                jnp.asarray(rows.lengths_m[sel]),
                jnp.asarray(rows.payload_kg[sel]),
                *(jnp.asarray(w) for w in posed),
            )
        )
    meas = np.asarray(physics.frame_rotation) @ rotvec_to_matrix(rows.measured_rot_rad[sel])
    return matrix_to_rotvec(meas @ np.swapaxes(pred, -1, -2))


def orientation_report(
    physics: Any, rows: Any, fit: Any, held_out_rad: np.ndarray | None
) -> dict[str, Any]:
    """The sidecar's ``orientation`` block: the scale, the data's noise ratio, and the
    orientation metrics (mrad, :func:`cablecal.metrics.rotation_metrics`) of the raw rows
    (against the commanded orientation), the fit's physics and the CV's (each row by the
    fold that held it out).

    Args:
      physics: the identified physics.  rows: the rows (with orientations).
      fit: the solver's result on all rows (its ``(2n, 3)`` residuals).
      held_out_rad: (n, 3) each row's held-out orientation residual (rad), or None.
    """
    n, scale = len(rows), float(rows.orientation_scale_m)
    res = np.asarray(fit.residual_m)
    pos, rot = res[:n], res[n : 2 * n]
    ratio = float(np.sqrt(np.mean(rot**2)) / max(np.sqrt(np.mean(pos**2)), 1e-300))
    cmd = rows.target_rot_rad
    if cmd is None:
        cmd = np.broadcast_to(np.asarray(physics.robot.platform.command_rotvec_rad), (n, 3))
    meas = np.asarray(physics.frame_rotation) @ rotvec_to_matrix(rows.measured_rot_rad)
    raw = matrix_to_rotvec(meas @ np.swapaxes(rotvec_to_matrix(np.asarray(cmd)), -1, -2))
    every = np.ones(n, bool)
    out: dict[str, Any] = {
        "scale_m_per_rad": scale,
        "noise_ratio": ratio,
        "fit": {
            "raw": rotation_metrics(raw),
            "physics": rotation_metrics(orientation_residual_rad(physics, rows, every)),
        },
        "cv": None,
    }
    if held_out_rad is not None:
        out["cv"] = {"physics": rotation_metrics(held_out_rad)}
    return out
