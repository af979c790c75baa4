"""Measurement stations: one tracker -> robot frame per station, fitted with the robot physics.

A row's station is its dataset's ``station`` column (:mod:`cablecal.data.dataset`), or, for
several files without one and ``frames="per-file"``, the file it came from (each campaign its
own frame). With two or more stations the identification holds the single ``frame`` group and
fits ``station_frame`` (:mod:`cablecal.identify.params`), 7 numbers per station: a rotation
vector ``w``, a translation ``tau`` and a log scale ``ls`` (held at 0 for ``rigid`` frames, free
for ``similarity``), as ``F(q) = exp(ls) R(w) q + tau``. The default station ``d`` (the one with
the most rows) maps a measured point ``m`` to ``F_d(S_d m)`` and every other station ``k`` to
``F_d(F_k(S_k m))``, with ``S_k m = R0_k m + t0_k`` the rigid registration of that station's own
(target, measured) pairs. So ``F_k`` is station ``k`` relative to the default station (what the
data pin down), and ``F_d`` the motion all stations share (rigid: the default station's scale is
held at 1, as the single frame is; a tracker is metric, and a common scale of the measurements
is the same as a common winch scale, which the data cannot tell apart).

A station needs at least :data:`MIN_STATION_ROWS` rows: 4 for a rigid frame (6 unknowns from
12 residuals, one row beyond the 3 that fix a rigid frame), 5 for a similarity (``auto`` tries
one).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.data.registration import register
from cablecal.errors import InputError
from cablecal.identify.params import deviations_of
from cablecal.models.frames import rotation_matrix
from cablecal.models.physics import Physics, reached

__all__ = [
    "STATION_FRAMES",
    "FRAME_SHARING",
    "MIN_STATION_ROWS",
    "StationStart",
    "row_stations",
    "station_start",
    "station_residual",
    "station_residual_and_jacobian",
    "residual_and_jacobian",
    "station_table",
    "compose_frames",
]

STATION_FRAMES = ("auto", "rigid", "similarity")
FRAME_SHARING = ("per-file", "shared")
MIN_STATION_ROWS = {"rigid": 4, "similarity": 5, "auto": 5}


@dataclasses.dataclass(frozen=True)
class StationStart:
    """The stations of the rows and each one's start frame.

    Attributes:
      labels: (S,) station labels, sorted.
      index: (N,) each row's station (index into ``labels``).
      rotation0: (S, 3, 3) and translation0_m: (S, 3): each station's rigid registration.
      default: the station with the most rows (rows without a station use its frame).
      source: "column" (the files' ``station`` column) or "per-file".
    """

    labels: tuple[str, ...]
    index: np.ndarray
    rotation0: np.ndarray
    translation0_m: np.ndarray
    default: str
    source: str

    def arrays(self) -> tuple[jax.Array, ...]:
        """``(index, R0, t0, relative)`` as the residual takes them (``relative``: (S,) 1 for
        the stations mapped relative to the default one)."""
        relative = np.array([name != self.default for name in self.labels], np.float64)
        return (
            jnp.asarray(self.index),
            jnp.asarray(self.rotation0),
            jnp.asarray(self.translation0_m),
            jnp.asarray(relative),
        )


def row_stations(rows: Any, frames: str) -> tuple[np.ndarray | None, str]:
    """(N,) the rows' station labels and where they come from ("column", "per-file"), or
    ``(None, "shared")`` for one frame.

    Args:
      rows: the identification's rows (:class:`cablecal.identify.rows.Rows`).
      frames: "per-file" (several files without a station column: one frame per file) or
        "shared".
    """
    if rows.station is not None:
        return np.asarray(rows.station).astype(str), "column"
    if frames == "per-file" and len(rows.files) > 1:
        names: list[str] = []
        for f in rows.files:
            stem = Path(f["path"]).stem
            names.append(stem if stem not in names else f"{stem}.{len(names) + 1}")
        return np.asarray(names)[rows.file_index], "per-file"
    return None, "shared"


def station_start(
    rows: Any,
    labels: np.ndarray,
    source: str,
    mode: str,
    fit_frame: bool,
    reference_m: np.ndarray | None = None,
    use: np.ndarray | None = None,
) -> StationStart | None:
    """The stations of ``labels`` and their start frames, or None for fewer than two.

    Each station's start frame is the rigid registration of its measured points onto
    ``reference_m`` (N, 3; robot frame, m): the rows' targets by default, or the points an
    identified physics predicts for their commands (a frame that the physics' errors do not
    pull off). ``use``: (N,) the rows the registrations see (default all; a station with fewer
    than 4 of them is registered on all its rows).

    Raises:
      InputError: a station with fewer rows than its frame needs (:data:`MIN_STATION_ROWS`),
        or stations with ``frame="none"`` (data in the robot frame has no station frames).
    """
    names, index, counts = np.unique(labels, return_inverse=True, return_counts=True)
    if len(names) < 2:
        return None
    if not fit_frame:
        raise InputError(
            f"the rows come from {len(names)} stations ({source}), each with its own frame; "
            "fit the frames (frame='fit')",
            param="frame",
        )
    need = MIN_STATION_ROWS[mode]
    if counts.min() < need:
        k = int(np.argmin(counts))
        what = "rigid" if mode == "rigid" else "similarity"
        hint = "; a rigid frame needs 4 (station_frame='rigid')" if mode != "rigid" else ""
        msg = (
            f"station {str(names[k])!r} has {int(counts[k])} row(s); a {what} station frame "
            f"needs at least {need}{hint}"
        )
        if source == "column":
            raise InputError(msg, param="station_frame")
        raise InputError(msg, param="frames")
    ref = rows.target_m if reference_m is None else reference_m
    rot, tr = [], []
    for k in range(len(names)):
        sel = index == k
        if use is not None and np.sum(sel & use) >= 4:
            sel = sel & use
        t = register(ref[sel], rows.measured_m[sel], mode="rigid")
        rot.append(np.asarray(t.rotation))
        tr.append(np.asarray(t.translation_m))
    return StationStart(
        labels=tuple(str(n) for n in names),
        index=index.astype(np.int64),
        rotation0=np.stack(rot),
        translation0_m=np.stack(tr),
        default=str(names[int(np.argmax(counts))]),
        source=source,
    )


def _apply(f: jax.Array, q: jax.Array) -> jax.Array:
    """``F(q) = exp(ls) R(w) q + tau`` per row: ``f`` (N, 7) frames, ``q`` (N, 3) points."""
    rot = jax.vmap(rotation_matrix)(f[:, :3])
    return jnp.exp(f[:, 6:7]) * jnp.einsum("nij,nj->ni", rot, q) + f[:, 3:6]


def _mapped(sf: jax.Array, start: tuple, measured: jax.Array) -> jax.Array:
    """(N, 3) measured points in the robot frame through their stations' frames ``sf`` (S, 7)
    (the module docstring: the default station's frame after each other station's own)."""
    index, rotation0, translation0, relative = start
    base = jnp.einsum("nij,nj->ni", rotation0[index], measured) + translation0[index]
    own = sf[index] * relative[index][:, None]  # the default station's rows: identity here
    default = jnp.broadcast_to(sf[jnp.argmin(relative)], own.shape)
    return _apply(default, _apply(own, base))


@partial(jax.jit, static_argnames=("n_cables", "n_stations"))
def station_residual(z, base, idx, scale, n_cables, n_stations, nom, rows, start):
    """(N, 3) robot-frame measured minus predicted (m), each row mapped by its station."""
    full = base.at[idx].add(z * scale)
    dev = deviations_of(nom, n_cables, full, n_stations)
    target, measured, lengths, payload = rows
    meas = _mapped(dev["station_frame"], start, measured)
    return meas - reached(nom, dev, target, lengths, payload)


def residual_and_jacobian(residual, z, *args):
    """``(r, J)``: ``residual(z, *args)`` (N, 3) and its (3N, P) Jacobian in ``z`` from one
    forward-mode pass (``r`` is the pass's primal: one equilibrium solve for both)."""
    j, r = jax.jacfwd(lambda zz: (residual(zz, *args),) * 2, has_aux=True)(z)
    return r, j.reshape(-1, z.shape[0])


@partial(jax.jit, static_argnames=("n_cables", "n_stations"))
def station_residual_and_jacobian(z, base, idx, scale, n_cables, n_stations, nom, rows, start):
    """:func:`station_residual` and its Jacobian (:func:`residual_and_jacobian`)."""
    args = (base, idx, scale, n_cables, n_stations, nom, rows, start)
    return residual_and_jacobian(station_residual, z, *args)


def station_table(
    start: StationStart, station_dev: np.ndarray
) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """``{label: (rotation, translation_m, scale)}``: each station's whole frame
    (``p_robot = scale * rotation @ p + translation_m``) from the deviations (S, 7)."""

    def frame(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        return np.asarray(rotation_matrix(jnp.asarray(f[:3]))), f[3:6], float(np.exp(f[6]))

    rd, td, sd = frame(station_dev[start.labels.index(start.default)])
    out = {}
    for k, name in enumerate(start.labels):
        rk, tk, sk = frame(station_dev[k]) if name != start.default else (np.eye(3), 0.0, 1.0)
        rot = rd @ rk @ start.rotation0[k]  # F_d(F_k(R0 m + t0))
        tr = sd * rd @ (sk * rk @ start.translation0_m[k] + tk) + td
        out[name] = (rot, tr, sd * sk)
    return out


def compose_frames(init: Physics, physics: Physics) -> Physics:
    """``physics`` identified on rows that ``init``'s frames mapped into the robot frame, with
    those frames put back in front of its own (a fitted correction, or the identity): the
    physics of the rows as they were measured, station by station."""
    rc, tc = np.asarray(physics.frame_rotation), np.asarray(physics.frame_translation_m)
    rot = rc @ np.asarray(init.frame_rotation)
    tr = rc @ np.asarray(init.frame_translation_m) + tc
    if init.stations is None:
        return dataclasses.replace(physics, frame_rotation=rot, frame_translation_m=tr)
    table = {
        k: (rc @ np.asarray(r), rc @ np.asarray(t) + tc, float(sc))
        for k, (r, t, sc) in init.stations.items()
    }
    return dataclasses.replace(
        physics,
        frame_rotation=rot,
        frame_translation_m=tr,
        stations=table,
        default_station=init.default_station,
        regions=init.regions,  # rows without a station keep their region's frame
    )
