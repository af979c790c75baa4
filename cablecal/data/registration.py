"""Frame registration: the tracker -> robot transform, by least squares (Kabsch / Umeyama).

A laser tracker measures the end-effector in its own frame. To compare its readings with the
commanded targets (robot frame) they are mapped with ``p_robot = scale * R @ p_tracker + t``:

- ``rigid``: rotation + translation (scale fixed to 1). A laser tracker is metric (tens of
  microns per metre), so this is the physically justified model.
- ``similarity``: rotation + translation + one uniform scale (Umeyama 1991).

Both are estimated from the file's own (target, measured) pairs. That registration also absorbs
any part of the robot's own error that looks like a rigid motion (a constant sag, a tilt) or a
uniform scale (cable-length scale errors). To keep payload-dependent offsets between campaigns,
register on one campaign, save the transform and apply it to the others.

All arrays are in metres; residuals are reported in mm.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_json, read_json
from cablecal.errors import InputError

__all__ = [
    "MODES",
    "Transform",
    "identity",
    "register",
    "apply_transform",
    "residuals_mm",
    "euler_zyx_deg",
    "transform_to_dict",
    "transform_from_dict",
    "save_transform",
    "load_transform",
]

MODES = ("none", "rigid", "similarity")


@dataclasses.dataclass(frozen=True)
class Transform:
    """A similarity transform ``p_robot = scale * rotation @ p_tracker + translation_m``.

    Attributes:
      rotation: (3, 3) proper rotation matrix (det +1).
      translation_m: (3,) translation (m).
      scale: uniform scale (1.0 for a rigid transform).
      mode: how it was estimated: "rigid", "similarity" or "identity".
      residual_mm: residual |target - T(measured)| on the fitting points (mm): keys
        ``mean``, ``max``, ``rms``; empty when unknown.
      n_points: number of point pairs it was fitted on (0 when not fitted).
    """

    rotation: np.ndarray
    translation_m: np.ndarray
    scale: float = 1.0
    mode: str = "rigid"
    residual_mm: dict[str, float] = dataclasses.field(default_factory=dict)
    n_points: int = 0


def identity() -> Transform:
    """The identity transform (no registration)."""
    return Transform(np.eye(3), np.zeros(3), 1.0, "identity")


def apply_transform(T: Transform, pts: np.ndarray) -> np.ndarray:
    """Map points from the tracker frame into the robot frame.

    Args:
      T: the transform.
      pts: (N, 3) or (3,) points in the tracker frame (m).

    Returns:
      Points of the same shape in the robot frame (m).

    Example:
      >>> apply_transform(identity(), np.ones(3)).tolist()
      [1.0, 1.0, 1.0]
    """
    p = np.asarray(pts, dtype=np.float64)
    return T.scale * p @ np.asarray(T.rotation).T + np.asarray(T.translation_m)


def residuals_mm(target_m: np.ndarray, mapped_m: np.ndarray) -> dict[str, float]:
    """Summary of ``|target - mapped|`` (Euclidean, mm): mean, max, rms and per-axis MAE."""
    d = np.asarray(target_m) - np.asarray(mapped_m)
    e = np.linalg.norm(d, axis=1) * 1e3
    return {
        "mean": float(e.mean()),
        "max": float(e.max()),
        "rms": float(np.sqrt(np.mean(e**2))),
        "mae_axis": float(np.mean(np.abs(d)) * 1e3),
    }


def register(target_m: np.ndarray, measured_m: np.ndarray, *, mode: str = "rigid") -> Transform:
    """Least-squares transform that maps ``measured`` (tracker frame) onto ``target`` (robot).

    Minimises ``sum_i |target_i - (s R measured_i + t)|^2`` in closed form (Kabsch for rigid,
    Umeyama for similarity; reflections excluded).

    Args:
      target_m: (N, 3) commanded positions, robot frame (m).
      measured_m: (N, 3) measured positions, tracker frame (m).
      mode: "rigid", "similarity", or "none" (returns the identity, residual filled in).

    Returns:
      The transform, with its residual on these points.

    Raises:
      InputError: unknown mode, shape mismatch, fewer than 3 points, or points that do not
        span a plane (rotation undetermined).

    Example:
      >>> X = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
      >>> T = register(X + 0.5, X, mode="rigid")
      >>> np.round(T.translation_m, 6).tolist()
      [0.5, 0.5, 0.5]
    """
    if mode not in MODES:
        raise InputError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}", param="mode")
    Y = np.asarray(target_m, dtype=np.float64)
    X = np.asarray(measured_m, dtype=np.float64)
    if X.shape != Y.shape or X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"registration: need two (N, 3) arrays, got {X.shape} and {Y.shape}")
    n = X.shape[0]
    if mode == "none":
        T = identity()
        return dataclasses.replace(T, residual_mm=residuals_mm(Y, X), n_points=n)
    if n < 3:
        raise InputError(f"registration: need at least 3 point pairs, got {n}")
    mu_x, mu_y = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mu_x, Y - mu_y
    sigma = Yc.T @ Xc / n
    U, D, Vt = np.linalg.svd(sigma)
    if D[1] <= 1e-12 * max(D[0], 1e-300):
        raise InputError(
            f"registration: the {n} points are collinear or coincident; rotation undetermined"
        )
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    scale = 1.0
    if mode == "similarity":
        var_x = float(np.mean(np.sum(Xc**2, axis=1)))
        scale = float(np.trace(np.diag(D) @ S) / var_x)
    t = mu_y - scale * R @ mu_x
    T = Transform(R, t, scale, mode, {}, n)
    return dataclasses.replace(T, residual_mm=residuals_mm(Y, apply_transform(T, X)))


def euler_zyx_deg(R: np.ndarray) -> dict[str, float]:
    """Rotation as ZYX Euler angles, ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, in degrees.

    Also gives ``angle``: the total rotation angle (axis-angle magnitude, degrees).
    """
    R = np.asarray(R, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
    return {
        "roll_x": math.degrees(roll),
        "pitch_y": math.degrees(pitch),
        "yaw_z": math.degrees(yaw),
        "angle": math.degrees(angle),
    }


def transform_to_dict(T: Transform) -> dict[str, Any]:
    """JSON-ready form: rotation matrix, translation (m and mm), scale (and ppm), angles (deg)."""
    return {
        "kind": "cablecal.transform",
        "maps": "tracker -> robot: p_robot = scale * rotation @ p_tracker + translation_m",
        "mode": T.mode,
        "rotation": np.asarray(T.rotation).tolist(),
        "rotation_deg": euler_zyx_deg(T.rotation),
        "translation_m": np.asarray(T.translation_m).tolist(),
        "translation_mm": (np.asarray(T.translation_m) * 1e3).tolist(),
        "scale": float(T.scale),
        "scale_ppm": (float(T.scale) - 1.0) * 1e6,
        "residual_mm": dict(T.residual_mm),
        "n_points": int(T.n_points),
    }


def transform_from_dict(d: Any, *, src: str = "transform") -> Transform:
    """Rebuild and validate a :class:`Transform` from :func:`transform_to_dict` output.

    Raises:
      InputError: naming ``src`` and the key that is missing or invalid.
    """
    if not isinstance(d, dict):
        raise InputError(f"{src}: expected a JSON object")
    for key in ("rotation", "translation_m", "scale"):
        if key not in d:
            raise InputError(f"{src}: missing key '{key}'")
    try:
        R = np.asarray(d["rotation"], dtype=np.float64)
        t = np.asarray(d["translation_m"], dtype=np.float64)
        s = float(d["scale"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"{src}: rotation/translation_m/scale must be numbers: {exc}") from None
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"{src}: key 'rotation' must be a finite 3x3 matrix")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise InputError(f"{src}: key 'rotation' is not a proper rotation matrix")
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise InputError(f"{src}: key 'translation_m' must be 3 finite numbers (m)")
    if not math.isfinite(s) or s <= 0:
        raise InputError(f"{src}: key 'scale' must be > 0, got {s}")
    res = d.get("residual_mm") or {}
    return Transform(
        R,
        t,
        s,
        str(d.get("mode", "rigid")),
        {k: float(v) for k, v in res.items()} if isinstance(res, dict) else {},
        int(d.get("n_points", 0) or 0),
    )


def save_transform(path: str | os.PathLike[str], T: Transform, **extra: Any) -> Path:
    """Write ``T`` as JSON atomically (plus ``extra`` provenance keys). Returns the path."""
    return atomic_write_json(path, {**transform_to_dict(T), **extra})


def load_transform(path: str | os.PathLike[str]) -> Transform:
    """Read a transform written by :func:`save_transform`.

    Raises:
      InputError: missing file, directory, invalid JSON, or an invalid key (named).
    """
    d = read_json(path, what="transform JSON file")
    return transform_from_dict(d, src=str(Path(path)))
