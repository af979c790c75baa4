"""The orientation of an import: rotation-vector, quaternion or reflector columns -> poses.

Columns, mapped like the others (by header name or the ``columns`` map):

- rotation vectors (rad): ``measured_rx,measured_ry,measured_rz`` and
  ``target_rx,target_ry,target_rz``, as in a dataset;
- quaternions: ``measured_q1..measured_q4`` (and ``target_q1..target_q4``) in the file's
  order; ``quaternion_order`` ("wxyz": scalar first, "xyzw": scalar last) must be given, it is
  never guessed; a quaternion more than 1 % off unit length is refused (wrong columns);
- reflectors: ``reflectorJ_x,reflectorJ_y,reflectorJ_z`` (lengths, in the file's units), the
  J-th point of the robot config's ``platform.reflectors_m``: the pose ``(r, R)`` is the rigid
  fit of the row's reflectors (:mod:`cablecal.data.pose`), the measured position the tool point
  ``r + R t`` and the measured orientation ``R``; at least 3 non-collinear points.

Each set comes whole; a file gives the measured orientation one way, and reflectors stand for
the measured position. Orientations stay in the source frame here; the import's registration
rotates them (``R_robot = R_reg R_tracker``). :func:`read_poses` also says how each was
obtained, for the sidecar.
"""

from __future__ import annotations

import dataclasses
import os
import re
from typing import Any

import numpy as np

from cablecal.data.dataset import MEASURED_COLUMNS
from cablecal.data.orientation import (
    MEASURED_ROT_COLUMNS,
    TARGET_ROT_COLUMNS,
    check_rotvecs,
    matrix_to_rotvec,
    quaternion_to_matrix,
)
from cablecal.data.platformfile import PlatformPoints, read_platform_points
from cablecal.data.pose import check_reflector_set, pose_from_reflectors
from cablecal.errors import InputError

__all__ = [
    "PoseRows",
    "read_poses",
    "is_pose_column",
    "required_columns",
    "describe",
    "ANGLE_COLUMNS",
    "REFLECTOR",
]

ROTVEC = {"measured": MEASURED_ROT_COLUMNS, "target": TARGET_ROT_COLUMNS}
QUATERNION = {k: tuple(f"{k}_q{i}" for i in range(1, 5)) for k in ("measured", "target")}
ANGLE_COLUMNS = frozenset(c for d in (ROTVEC, QUATERNION) for v in d.values() for c in v)
"""Columns that are no lengths (never converted from mm, never unit-checked)."""
REFLECTOR = re.compile(r"reflector([1-9][0-9]*)_([xyz])")
QUATERNION_NORM_TOL = 0.01


def is_pose_column(name: str) -> bool:
    """Whether ``name`` is an orientation or reflector column of an import."""
    return name in ANGLE_COLUMNS or REFLECTOR.fullmatch(name) is not None


def required_columns(cols: dict[str, np.ndarray], required: tuple[str, ...]) -> tuple[str, ...]:
    """The coordinates of ``required`` a file must give: reflectors stand for the measured
    position."""
    if any(REFLECTOR.fullmatch(c) for c in cols):
        return tuple(c for c in required if c not in MEASURED_COLUMNS)
    return required


def describe(provenance: dict[str, Any] | None, *, rotated: bool) -> dict[str, Any] | None:
    """The sidecar's ``orientation``: how the orientations were read, and whether the
    registration rotated the measured one (None without pose columns)."""
    if provenance is None:
        return None
    turned = rotated and provenance.get("measured") is not None
    how = "rotated by the transform: R_robot = R_reg R_tracker" if turned else "as read"
    return {**provenance, "measured_frame": how}


@dataclasses.dataclass(frozen=True)
class PoseRows:
    """What the pose columns gave, per row (source frame).

    Attributes:
      measured_m: (N, 3) the tool point fitted to the reflectors (m), or None.
      measured_rot_rad: (N, 3) measured orientation (rotation vectors, rad), or None.
      target_rot_rad: (N, 3) commanded orientation (rad), or None.
      provenance: how each was obtained (the sidecar's ``orientation``).
    """

    measured_m: np.ndarray | None
    measured_rot_rad: np.ndarray | None
    target_rot_rad: np.ndarray | None
    provenance: dict[str, Any]


def _whole(src: str, cols: dict[str, np.ndarray], names: tuple[str, ...]) -> bool:
    """Whether the set ``names`` is there; a part of it is refused, naming a missing column."""
    given = [c for c in names if c in cols]
    if given and len(given) < len(names):
        gone = next(c for c in names if c not in cols)
        raise InputError(
            f"{src}: column '{gone}' missing: {','.join(names)} come together or not at all"
        )
    return bool(given)


def _quaternions(
    src: str, cols: dict[str, np.ndarray], lines: np.ndarray, names: tuple[str, ...], order: Any
) -> np.ndarray:
    if order is None:
        raise InputError(
            f"{src}: quaternion columns {','.join(names)} need their order, wxyz (scalar first) "
            "or xyzw (scalar last); it is never guessed",
            param="quaternion_order",
        )
    q = np.stack([cols[c] for c in names], axis=1)
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOL)
    if len(bad):
        i = int(bad[0])
        raise InputError(
            f"{src}:{lines[i]}: columns '{','.join(names)}': |q| = {norm[i]:g} is no unit "
            f"quaternion ({len(bad)} rows; wrong columns?)"
        )
    return matrix_to_rotvec(quaternion_to_matrix(q, order=order))


def _orientation(
    src: str, cols: dict[str, np.ndarray], lines: np.ndarray, key: str, order: Any
) -> tuple[np.ndarray | None, str | None]:
    """The ``key`` ("measured" or "target") orientation of the rows and how it was read."""
    rv, quat = _whole(src, cols, ROTVEC[key]), _whole(src, cols, QUATERNION[key])
    if rv and quat:
        raise InputError(
            f"{src}: both rotation-vector and quaternion columns give the {key} orientation; "
            "map one of them"
        )
    if rv:
        w = np.stack([cols[c] for c in ROTVEC[key]], axis=1)
        check_rotvecs(src, ROTVEC[key], w, lines)
        return w, "rotation vector columns (rad)"
    if quat:
        w = _quaternions(src, cols, lines, QUATERNION[key], order)
        return w, f"quaternion columns ({order})"
    return None, None


def _reflectors(
    src: str, cols: dict[str, np.ndarray], config: PlatformPoints | str | os.PathLike[str] | None
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The tool point, the orientation and the provenance of a fit to the reflector columns."""
    nums = sorted({int(m.group(1)) for c in cols if (m := REFLECTOR.fullmatch(c))})
    for j in nums:
        _whole(src, cols, tuple(f"reflector{j}_{a}" for a in "xyz"))
    shown = ",".join(f"reflector{j}" for j in nums)
    if config is None:
        raise InputError(
            f"{src}: reflector columns ({shown}) need the robot config's platform "
            "(reflectors_m, tool_m)",
            param="config",
        )
    pts = config if isinstance(config, PlatformPoints) else read_platform_points(config)
    k = len(pts.reflectors_m)
    if nums[-1] > k:
        raise InputError(
            f"{src}: column 'reflector{nums[-1]}_x': the config's platform.reflectors_m has "
            f"only {k} points"
        )
    p = np.asarray(pts.reflectors_m, dtype=np.float64)[np.asarray(nums) - 1]
    check_reflector_set(p, what=f"{src}: columns {shown}")
    q = np.stack([np.stack([cols[f"reflector{j}_{a}"] for a in "xyz"], -1) for j in nums], 1)
    tool, rot, rms = pose_from_reflectors(p, q, pts.tool_m)
    prov = {
        "reflectors": [f"reflector{j}" for j in nums],
        "config": pts.source or None,
        "config_sha256": pts.sha256 or None,
        "tool_m": np.asarray(pts.tool_m, dtype=np.float64).tolist(),
        "reflector_rms_mm": {"mean": float(rms.mean() * 1e3), "max": float(rms.max() * 1e3)},
    }
    return tool, matrix_to_rotvec(rot), prov


def read_poses(
    src: str,
    cols: dict[str, np.ndarray],
    lines: np.ndarray,
    *,
    quaternion_order: str | None = None,
    config: PlatformPoints | str | os.PathLike[str] | None = None,
) -> PoseRows | None:
    """The orientations (and a reflector fit's tool point) of an import's rows.

    Args:
      src: the file named in messages.
      cols: the columns read (m; angles as read).
      lines: (N,) 1-based source lines.
      quaternion_order: "wxyz" or "xyzw"; required when there are quaternion columns.
      config: the platform's points, or the robot config to read them from (reflectors).

    Returns:
      The poses, or None when the file has no pose column.

    Raises:
      InputError: a partial set, two sources of one orientation, reflectors beside measured
        positions, quaternions without their order (``param="quaternion_order"``), reflectors
        without a config (``param="config"``), too few or collinear reflectors, angles beyond
        pi, quaternions off unit length.
      ConfigError: a config without ``[platform]`` or without reflectors.
    """
    if not any(is_pose_column(c) for c in cols):
        return None
    target, how_target = _orientation(src, cols, lines, "target", quaternion_order)
    measured, how = _orientation(src, cols, lines, "measured", quaternion_order)
    prov: dict[str, Any] = {"target": how_target}
    tool = None
    if any(REFLECTOR.fullmatch(c) for c in cols):
        clash = next((c for c in MEASURED_COLUMNS if c in cols), None)
        if clash or measured is not None:
            what = f"column '{clash}'" if clash else f"the measured orientation's {how}"
            raise InputError(
                f"{src}: reflector columns and {what}: the reflectors give the measured pose "
                "(tool point and orientation); map one of them"
            )
        tool, measured, fit = _reflectors(src, cols, config)
        how = "reflectors: rigid fit (Kabsch); measured position = the tool point r + R t"
        prov.update(fit)
    prov["measured"] = how
    return PoseRows(tool, measured, target, prov)
