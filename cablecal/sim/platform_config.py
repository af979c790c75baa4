"""The optional ``[platform]`` section of a robot config: schema, checks, the :class:`Platform`.

```toml
[platform]
attachments_m = [[-0.2, -0.2, 0.1], ...]   # one per cable, platform frame (m), required
mass_kg = 10.0                             # the platform's own mass (the payload adds to it)
com_m = [0.0, 0.0, -0.05]                  # its centre of mass, platform frame
inertia_kg_m2 = [[0.4, 0, 0], [0, 0.4, 0], [0, 0, 0.6]]
tool_m = [0.0, 0.0, 0.0]                   # the tool point: what targets and the tracker mean
payload_com_m = [0.0, 0.0, -0.1]           # the payload's centre of mass, platform frame
reflectors_m = [[...], [...], [...]]       # >= 3 non-collinear points, or none
command_rotvec_rad = [0.0, 0.0, 0.0]       # the commanded orientation (identity)
controller_attachments = true              # the controller's IK uses b_i and the orientation
attachment_offset_m = [[...], ...]         # the true platform: b_i + offset (simulation)
tool_offset_m = [0.0, 0.0, 0.0]
com_offset_m = [0.0, 0.0, 0.0]
```

Without the section the robot is the point mass and its canonical config (and hash) is what it
was. Refused with the key named: fewer (or more) attachment points than cables, attachment
points that coincide, a reflector set of fewer than 3 or collinear points, an inertia that is
not symmetric positive definite.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.errors import ConfigError
from cablecal.sim.platform import Platform, PlatformErrors

__all__ = ["PLATFORM_KEYS", "parse_platform", "COINCIDENT_M"]

COINCIDENT_M = 1e-6
"""Two attachment points closer than this (m) are one point: refused."""

PLATFORM_KEYS: dict[str, tuple[str, Any]] = {
    # key -> (kind, default); "REQ" = required (kinds as in cablecal.sim.config)
    "attachments_m": ("points", "REQ"),
    "mass_kg": ("nonneg", 0.0),
    "com_m": ("vec3", [0.0, 0.0, 0.0]),
    "inertia_kg_m2": ("points", None),
    "tool_m": ("vec3", [0.0, 0.0, 0.0]),
    "payload_com_m": ("vec3", [0.0, 0.0, 0.0]),
    "reflectors_m": ("points", []),
    "command_rotvec_rad": ("vec3", [0.0, 0.0, 0.0]),
    "controller_attachments": ("bool", True),
    "attachment_offset_m": ("points", None),
    "tool_offset_m": ("vec3", [0.0, 0.0, 0.0]),
    "com_offset_m": ("vec3", [0.0, 0.0, 0.0]),
}


def _default_inertia(mass_kg: float, attachments: np.ndarray) -> np.ndarray:
    """A solid box spanning the attachment points (kg m^2), for a config that gives none."""
    size = np.maximum(np.ptp(attachments, axis=0), 0.05)
    m = max(mass_kg, 1.0)
    sx, sy, sz = size**2
    return np.diag([m * (sy + sz), m * (sx + sz), m * (sx + sy)]) / 12.0


def _check_reflectors(source: str, refl: np.ndarray) -> None:
    if refl.shape[0] == 0:
        return
    if refl.shape[0] < 3:
        raise ConfigError(
            f"{source}: key 'platform.reflectors_m' needs at least 3 points for a pose, "
            f"got {refl.shape[0]}"
        )
    centred = refl - refl.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] <= 1e-6 * max(sv[0], 1e-12) or sv[1] < 1e-4:
        raise ConfigError(
            f"{source}: key 'platform.reflectors_m': the reflectors are collinear "
            f"(a rigid fit needs 3 points off one line)"
        )


def _check_attachments(source: str, b: np.ndarray, n_cables: int) -> None:
    if b.shape[0] != n_cables:
        raise ConfigError(
            f"{source}: key 'platform.attachments_m' needs one point per cable "
            f"({n_cables}), got {b.shape[0]}"
        )
    d = np.linalg.norm(b[:, None, :] - b[None, :, :], axis=-1) + np.eye(len(b))
    if np.any(d < COINCIDENT_M):
        i, j = np.argwhere(d < COINCIDENT_M)[0]
        raise ConfigError(
            f"{source}: key 'platform.attachments_m': points {i} and {j} coincide "
            f"(attachment points must be at least {COINCIDENT_M:g} m apart)"
        )


def _points(parsed: dict[str, Any], key: str, shape: tuple[int, ...], source: str) -> np.ndarray:
    v = np.asarray(parsed[key], dtype=np.float64).reshape(-1, 3) if parsed[key] else None
    if v is None or v.shape != shape:
        got = None if v is None else v.shape
        raise ConfigError(f"{source}: key 'platform.{key}' must have shape {shape}, got {got}")
    return v


def parse_platform(parsed: dict[str, Any], n_cables: int, source: str) -> Platform:
    """The :class:`Platform` of a checked ``[platform]`` table (values typed, defaults filled).

    Args:
      parsed: ``{key: value}`` after the schema's type checks (:data:`PLATFORM_KEYS`).
      n_cables: the number of anchors (cables).
      source: the file name for messages.

    Raises:
      ConfigError: naming the key and what is wrong with it.
    """
    b = np.asarray(parsed["attachments_m"], dtype=np.float64).reshape(-1, 3)
    _check_attachments(source, b, n_cables)
    refl = np.asarray(parsed["reflectors_m"], dtype=np.float64).reshape(-1, 3)
    _check_reflectors(source, refl)
    if parsed["inertia_kg_m2"] is None:
        inertia = _default_inertia(parsed["mass_kg"], b)
    else:
        inertia = _points(parsed, "inertia_kg_m2", (3, 3), source)
        if not np.allclose(inertia, inertia.T, atol=1e-9) or np.linalg.eigvalsh(inertia)[0] <= 0:
            raise ConfigError(
                f"{source}: key 'platform.inertia_kg_m2' must be symmetric positive definite"
            )
    if parsed["attachment_offset_m"] is None:
        offset = np.zeros_like(b)
    else:
        offset = _points(parsed, "attachment_offset_m", b.shape, source)
    return Platform(
        attachments_m=b,
        mass_kg=np.float64(parsed["mass_kg"]),
        com_m=np.asarray(parsed["com_m"]),
        inertia_kg_m2=inertia,
        tool_m=np.asarray(parsed["tool_m"]),
        payload_com_m=np.asarray(parsed["payload_com_m"]),
        reflectors_m=refl,
        command_rotvec_rad=np.asarray(parsed["command_rotvec_rad"]),
        errors=PlatformErrors(
            attachment_offset_m=offset,
            tool_offset_m=np.asarray(parsed["tool_offset_m"]),
            com_offset_m=np.asarray(parsed["com_offset_m"]),
        ),
        controller_attachments=parsed["controller_attachments"],
    )
