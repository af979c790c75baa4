"""The optional ``[fully_constrained]`` section: tension limits, the controller's distribution and
the workspace's wrench-feasibility check.

```toml
[controller]
lengths = "tension"                # the tension controller (default "straight": the IK's lengths)

[fully_constrained]                # cables on both sides of the platform: anchors anywhere
tension_min_n = 100.0              # one number, or one per cable (N)
tension_max_n = 3000.0
tension_method = "qp"              # or "improved-closed-form", "closed-form" (sim/tension.py)
controller_payload_kg = 0.0        # the payload the controller's distribution holds
check_grid = 5                     # grid points per axis of the feasibility check (>= 2)
margin_n = 0.0                     # a pose passes with a tension margin >= this (N)
```

The section marks a fully-constrained layout: it needs a ``[platform]`` and at least 6 cables
(the platform's degrees of freedom); the point mass's check (anchors above the workspace,
their horizontal hull around it) is replaced by a wrench-feasibility check: at every point of
a ``check_grid``^3 grid of the workspace (its corners included), the tool point at the commanded
orientation, the platform with each configured payload must be held by tensions within the
limits (:func:`cablecal.sim.wrench.tension_margin` >= ``margin_n``). A workspace that fails is
refused in one line naming the key and the pose: the tension limits where no pose of the grid
holds the payload, else the workspace box with the first failing pose (a corner first).
Without the section nothing here runs and the config's canonical form is what it was.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.errors import ConfigError
from cablecal.sim.platform import Platform
from cablecal.sim.tension import TENSION_METHODS, CableTensions
from cablecal.sim.wrench import (
    MAX_REDUNDANCY,
    gravity_wrench,
    grid_poses,
    structure_matrix,
    tension_margin,
)

__all__ = ["CONSTRAINED_KEYS", "CONTROLLER_LENGTHS", "parse_constrained", "workspace_margins"]
__all__ += ["check_workspace"]

CONSTRAINED_KEYS: dict[str, tuple[str, Any]] = {
    # key -> (kind, default); "REQ" = required (kinds as in cablecal.sim.config)
    "tension_min_n": ("numorvec", "REQ"),
    "tension_max_n": ("numorvec", "REQ"),
    "tension_method": ("str", TENSION_METHODS[0]),
    "controller_payload_kg": ("nonneg", 0.0),
    "check_grid": ("posint", 5),
    "margin_n": ("nonneg", 0.0),
}
CONTROLLER_LENGTHS = ("straight", "tension")


def _limits(parsed: dict[str, Any], key: str, n: int, source: str) -> np.ndarray:
    v = np.asarray(parsed[key], dtype=np.float64)
    if v.ndim == 1 and v.shape != (n,):
        raise ConfigError(
            f"{source}: key 'fully_constrained.{key}' must be one number or one per cable "
            f"({n}), got {v.shape[0]}"
        )
    return np.broadcast_to(v, (n,)).copy()


def parse_constrained(
    parsed: dict[str, Any], lengths: str, n_cables: int, has_platform: bool, source: str
) -> CableTensions:
    """The :class:`CableTensions` of a checked ``[fully_constrained]`` table.

    Args:
      parsed: ``{key: value}`` after the schema's type checks (:data:`CONSTRAINED_KEYS`).
      lengths: the controller's ``controller.lengths``.
      n_cables: the number of anchors.
      has_platform: whether the config has a ``[platform]``.
      source: the file name for messages.

    Raises:
      ConfigError: naming the key and what is wrong with it.
    """
    if not has_platform:
        raise ConfigError(f"{source}: section 'fully_constrained' needs a [platform] section")
    if n_cables < 6:
        raise ConfigError(
            f"{source}: key 'frame.anchors_m': a fully-constrained layout needs at least 6 "
            f"cables (the platform's degrees of freedom), got {n_cables}"
        )
    if n_cables > 6 + MAX_REDUNDANCY:
        raise ConfigError(
            f"{source}: key 'frame.anchors_m': a fully-constrained layout of more than "
            f"{6 + MAX_REDUNDANCY} cables is not supported, got {n_cables}"
        )
    lo = _limits(parsed, "tension_min_n", n_cables, source)
    hi = _limits(parsed, "tension_max_n", n_cables, source)
    if np.any(lo <= 0):
        raise ConfigError(f"{source}: key 'fully_constrained.tension_min_n' must be > 0 N")
    if np.any(hi <= lo):
        i = int(np.argmax(hi <= lo))
        raise ConfigError(
            f"{source}: key 'fully_constrained.tension_max_n' must be above tension_min_n "
            f"(cable {i}: {hi[i]:g} <= {lo[i]:g} N)"
        )
    method = parsed["tension_method"]
    if method not in TENSION_METHODS:
        raise ConfigError(
            f"{source}: key 'fully_constrained.tension_method' must be one of "
            f"{', '.join(TENSION_METHODS)}, got {method!r}"
        )
    if parsed["check_grid"] < 2:
        raise ConfigError(f"{source}: key 'fully_constrained.check_grid' must be >= 2")
    return CableTensions(
        tension_min_n=lo,
        tension_max_n=hi,
        payload_kg=np.float64(parsed["controller_payload_kg"]),
        lengths=lengths,
        method=method,
        check_grid=int(parsed["check_grid"]),
        margin_n=float(parsed["margin_n"]),
    )


def _starts(anchors: np.ndarray, points: np.ndarray, radius_m: float) -> np.ndarray:
    """Where each cable leaves the frame: the anchor, or the swivelling pulley's exit point
    (:func:`cablecal.sim.robot.pulley_geometry`'s, in NumPy float64: no JAX at config load)."""
    if radius_m <= 0.0:
        return np.broadcast_to(anchors, points.shape)
    u = points - anchors
    h = np.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2 + 1e-24)
    e = np.stack([u[..., 0] / h, u[..., 1] / h, np.zeros_like(h)], axis=-1)
    rho, v = h - radius_m, u[..., 2]
    d = np.sqrt(rho**2 + v**2)
    theta = np.arctan2(v, rho) + np.arccos(np.clip(radius_m / np.maximum(d, 1e-12), -1, 1))
    up = np.array([0.0, 0.0, 1.0])
    turn = np.cos(theta)[..., None] * e + np.sin(theta)[..., None] * up
    return anchors + radius_m * e + radius_m * turn


def _rotation(w: np.ndarray) -> np.ndarray:
    """(3, 3) ``exp(w)`` (Rodrigues) in NumPy float64."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / angle
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def workspace_margins(
    anchors_m: np.ndarray,
    platform: Platform,
    tensions: CableTensions,
    tool_targets_m: np.ndarray,
    payload_kg: float,
    radius_m: float = 0.0,
    rotation: np.ndarray | None = None,
) -> np.ndarray:
    """(P,) tension margins (N) of tool-point targets (P, 3) holding the platform + payload.

    ``rotation`` (P, 3, 3) or (3, 3) is the platform's orientation (default: the commanded one).
    """
    x = np.asarray(tool_targets_m, dtype=np.float64).reshape(-1, 3)
    if rotation is None:
        rotation = _rotation(np.asarray(platform.command_rotvec_rad, dtype=np.float64))
    rot = np.broadcast_to(np.asarray(rotation, dtype=np.float64), (len(x), 3, 3))
    tool = np.asarray(platform.tool_m, dtype=np.float64)
    r = x - rot @ tool
    b = np.asarray(platform.attachments_m, dtype=np.float64)
    arms = np.einsum("pij,nj->pni", rot, b)
    points = r[:, None, :] + arms
    starts = _starts(np.asarray(anchors_m, dtype=np.float64), points, radius_m)
    a = structure_matrix(starts, points, arms)
    m_p = float(np.asarray(platform.mass_kg))
    total = m_p + payload_kg
    com = m_p * np.asarray(platform.com_m) + payload_kg * np.asarray(platform.payload_com_m)
    com = com / max(total, 1e-30)
    f = gravity_wrench(np.full(len(x), total), rot @ com)
    return tension_margin(a, f, tensions.tension_min_n, tensions.tension_max_n)


def check_workspace(
    anchors_m: np.ndarray,
    platform: Platform,
    tensions: CableTensions,
    workspace: tuple[np.ndarray, np.ndarray],
    payloads_kg: tuple[float, ...],
    radius_m: float,
    source: str,
) -> None:
    """Refuse a workspace not wrench-feasible on its grid (module docstring).

    Raises:
      ConfigError: one line naming the key and the pose where it fails.
    """
    lo, hi = (np.asarray(v, dtype=np.float64) for v in workspace)
    grid = grid_poses(lo, hi, tensions.check_grid)
    corner = np.all(np.isclose(grid, lo) | np.isclose(grid, hi), axis=1)
    order = np.concatenate([np.flatnonzero(corner), np.flatnonzero(~corner)])
    grid = grid[order]
    for payload in payloads_kg:
        margin = workspace_margins(anchors_m, platform, tensions, grid, payload, radius_m)
        bad = margin < tensions.margin_n
        if not np.any(bad):
            continue
        i = int(np.argmax(bad))
        pose = "[" + ", ".join(f"{v:.4g}" for v in grid[i]) + "]"
        held = f"{payload:g} kg payload on the {float(np.asarray(platform.mass_kg)):g} kg platform"
        limits = f"[{np.min(tensions.tension_min_n):g}, {np.max(tensions.tension_max_n):g}] N"
        if np.all(bad):
            raise ConfigError(
                f"{source}: key 'fully_constrained.tension_max_n': no pose of the workspace "
                f"holds the {held} with tensions in {limits} (e.g. at the pose {pose} m)"
            )
        where = "corner" if i < int(corner.sum()) else "pose"
        raise ConfigError(
            f"{source}: keys 'workspace.lo_m'/'workspace.hi_m': the workspace {where} {pose} m "
            f"is not wrench-feasible "
            f"(the {held} needs tensions outside {limits}; margin {margin[i]:.4g} N)"
        )
