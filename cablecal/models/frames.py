"""Tracker -> robot frames: rotations, and one frame per measurement station.

A station frame maps a data-frame point ``p`` to the robot frame as
``scale * rotation @ p + translation_m`` (a similarity; ``scale`` 1 for a rigid frame). The
identified physics (:class:`cablecal.models.physics.Physics`) keeps a table ``{label: (rotation,
translation_m, scale)}`` when ``cablecal identify`` fitted one frame per station.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import InputError

__all__ = [
    "rotation_matrix",
    "to_robot_frame",
    "map_by_station",
    "stations_to_dict",
    "stations_from_dict",
]

StationTable = dict[str, tuple[np.ndarray, np.ndarray, float]]


def map_by_station(
    position_m: np.ndarray, station: Any, stations: StationTable, default: str | None
) -> np.ndarray:
    """(N, 3) positions (m) mapped to the robot frame, each row by its station's frame.

    Args:
      position_m: (N, 3) data-frame positions (m).
      station: (N,) labels, or None: every row in the ``default`` station.
      stations: the station table.
      default: the station of rows without one.

    Raises:
      InputError: a label without a frame.
    """
    p = np.asarray(position_m, np.float64).reshape(-1, 3)
    labels = np.full(len(p), str(default)) if station is None else station
    labels = np.asarray(labels).astype(str).reshape(-1)
    out = np.empty_like(p)
    for name in np.unique(labels):
        if name not in stations:
            raise InputError(
                f"the data's station {name!r} has no frame in the physics (it has frames for "
                f"stations {', '.join(sorted(stations))})"
            )
        rot, tr, sc = stations[name]
        sel = labels == name
        out[sel] = float(sc) * p[sel] @ np.asarray(rot).T + np.asarray(tr)
    return out


def stations_to_dict(stations: StationTable) -> dict[str, Any]:
    """JSON-able form of a station table."""
    return {
        k: {
            "rotation": np.asarray(r).tolist(),
            "translation_m": np.asarray(t).tolist(),
            "scale": float(sc),
        }
        for k, (r, t, sc) in stations.items()
    }


def stations_from_dict(d: dict[str, Any] | None) -> StationTable | None:
    """Inverse of :func:`stations_to_dict` (None stays None)."""
    if d is None:
        return None
    return {
        str(k): (np.asarray(v["rotation"]), np.asarray(v["translation_m"]), float(v["scale"]))
        for k, v in d.items()
    }


def rotation_matrix(rotvec: jnp.ndarray) -> jnp.ndarray:
    """(3, 3) rotation of a rotation vector (rad; Rodrigues, smooth at zero)."""
    theta2 = jnp.sum(rotvec**2)
    small = theta2 < 1e-12
    t2 = jnp.where(small, 1.0, theta2)
    t = jnp.sqrt(t2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(t)) / t2)
    x, y, z = rotvec[0], rotvec[1], rotvec[2]
    zero = jnp.zeros_like(x)
    k = jnp.array([[zero, -z, y], [z, zero, -x], [-y, x, zero]])
    return jnp.eye(3, dtype=rotvec.dtype) + a * k + b * (k @ k)


def to_robot_frame(
    frame_dev: jax.Array, rotation0: jax.Array, translation0_m: jax.Array, measured_m: jax.Array
) -> jax.Array:
    """(N, 3) measured points mapped to the robot frame: ``R(w) (R0 m + t0) + tau`` (m)."""
    base = measured_m @ jnp.asarray(rotation0).T + jnp.asarray(translation0_m)
    return base @ rotation_matrix(frame_dev[:3]).T + frame_dev[3:]
