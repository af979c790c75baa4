"""What an identification does differently on a platform robot (a ``[platform]`` section).

The physics is :mod:`cablecal.models.platform_physics`; the parameters gain the platform groups
(:data:`~cablecal.models.platform_physics.PLATFORM_GROUPS`: attachment points, centre of mass,
tool point). What the data cannot determine is held or projected out, and said in a warning:

- the rigid motion of all platform points together (attachment points, tool point, centre of
  mass) is the same body in another platform frame: the attachment offsets' net translation and
  rotation are projected out (:func:`cablecal.identify.params.deviations_of`), so the platform
  frame is the attachment points' and the tool point is estimated relative to them;
- ``attach_offset_m`` (the point mass's one attachment point) is held: the cables end at the
  attachment points;
- ``weight_n_per_m`` is held where the nominal cables are straight (no cable weight): the
  platform physics then has no catenary for it to act on; ``pulley_radius_m`` where the
  nominal anchors are points (radius 0: the straight-cable law, as the simulator's).

The point mass has no platform group: naming one (``fix``, ``free``, ``priors``) is refused.

Rows commanded at orientations of their own (``Rows.posed_rot_rad``): the command-space
residual ``target - c(measured)`` inverts each row at its commanded orientation
(:func:`posed_error_m`); the robot's own orientation would charge the physics with what the
orientation changes (on ``cogiro`` at 100 mrad, 0.65 mm where the true robot's physics leaves the
tracker noise's 0.10).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.errors import InputError
from cablecal.identify.params import Layout, parse_fix
from cablecal.models.platform_physics import (
    PLATFORM_GROUPS,
    gauge_projector,
    platform_commands_for,
)

__all__ = [
    "platform_fixes",
    "refuse_platform_groups",
    "gauge_full",
    "platform_config",
    "platform_nominal_parts",
    "posed_error_m",
]


def _named(specs: Any, param: str) -> tuple[str, ...]:
    """The groups ``specs`` names (``fix``/``free`` names, or ``priors`` ``NAME=SIGMA`` items)."""
    if param != "priors":
        return parse_fix(specs, param=param)
    if isinstance(specs, dict):
        return parse_fix(list(specs), param=param)
    items = [p for s in specs or () for p in str(s).split(",") if p.strip()]
    return parse_fix([p.split("=", 1)[0] for p in items], param=param)


def refuse_platform_groups(robot: Any, fix: Any = (), priors: Any = None, free: Any = ()) -> None:
    """Refuse a platform group named for a point-mass robot (in ``fix``, ``priors`` or
    ``free``, the argument that names it is the ``param``).

    Raises:
      InputError: e.g. ``attachment_m`` asked of a robot without ``[platform]``.
    """
    if robot.platform is not None:
        return

    def first(named: tuple[str, ...]) -> str | None:
        return next((g for g in named if g in PLATFORM_GROUPS), None)

    def message(group: str) -> str:
        return f"{group} is a platform group; robot {robot.name!r} has no [platform] (a point mass)"

    if (g := first(_named(fix, "fix"))) is not None:
        raise InputError(message(g), param="fix")
    if (g := first(_named(priors, "priors"))) is not None:
        raise InputError(message(g), param="priors")
    if (g := first(_named(free, "free"))) is not None:
        raise InputError(message(g), param="free")


def platform_fixes(robot: Any, fixed: tuple[str, ...]) -> tuple[tuple[str, ...], list[str]]:
    """``(fixed, warnings)``: the groups a platform robot's identification holds besides the
    user's (nothing for a point mass), and the warnings that say so."""
    if robot.platform is None:
        return fixed, []
    held = ["attach_offset_m"]
    notes = [
        "platform: the attachment points fix the platform frame (the net translation and "
        "rotation of their offsets is held at zero: the same body in another frame); the tool "
        "point and the centre of mass are estimated relative to them; attach_offset_m held "
        "(the cables end at the attachment points)"
    ]
    if not robot.has_sag and "weight_n_per_m" not in fixed:
        held.append("weight_n_per_m")
        notes.append("platform: straight cables (no cable weight): weight_n_per_m held")
    if float(np.asarray(robot.pulley_radius_m)) == 0.0 and "pulley_radius_m" not in fixed:
        held.append("pulley_radius_m")  # the simulator's straight cables to point anchors
        notes.append("platform: point anchors (pulley radius 0): pulley_radius_m held")
    e = robot.platform.errors
    offsets = (e.attachment_offset_m, e.tool_offset_m, e.com_offset_m)
    if any(np.any(np.asarray(v) != 0) for v in offsets):
        notes.append(
            "config: its [platform] offsets are ignored: identify starts from the nominal platform"
        )
    return tuple(dict.fromkeys((*fixed, *held))), notes


def gauge_full(robot: Any, layout: Layout, full: np.ndarray, rotation: bool = True) -> np.ndarray:
    """(P,) deviations with the attachment offsets' rigid motion projected out (the values the
    residual used; unchanged for a point mass); ``rotation=False``: their net translation only
    (a fit of the measured orientation, :mod:`cablecal.identify.orientation`)."""
    if robot.platform is None or "attachment_m" not in layout.shapes:
        return full
    groups = np.asarray(layout.groups)
    at = np.flatnonzero((groups == "attachment_m") | (groups == "tool_m"))
    p = robot.platform
    out = np.asarray(full, np.float64).copy()
    proj = gauge_projector(np.asarray(p.attachments_m), np.asarray(p.tool_m), rotation)
    out[at] = proj @ out[at]
    return out


def platform_config(cfg: dict[str, Any], robot: Any, dev: dict[str, np.ndarray]) -> None:
    """Put the identified platform into the config ``cfg`` (in place): attachment points,
    centre of mass and tool point as its values, its offsets zeroed."""
    if robot.platform is None:
        return
    p, sec = robot.platform, cfg["platform"]
    sec["attachments_m"] = (np.asarray(p.attachments_m) + dev["attachment_m"]).tolist()
    sec["com_m"] = (np.asarray(p.com_m) + dev["com_m"]).tolist()
    sec["tool_m"] = (np.asarray(p.tool_m) + dev["tool_m"]).tolist()
    sec["attachment_offset_m"] = [[0.0, 0.0, 0.0]] * robot.n_cables
    sec["tool_offset_m"] = [0.0, 0.0, 0.0]
    sec["com_offset_m"] = [0.0, 0.0, 0.0]


def platform_nominal_parts(robot: Any) -> dict[str, np.ndarray]:
    """The platform groups' nominal values for the parameter table (empty for a point mass)."""
    if robot.platform is None:
        return {}
    p = robot.platform
    return {
        "attachment_m": np.asarray(p.attachments_m, np.float64).reshape(-1),
        "com_m": np.asarray(p.com_m, np.float64),
        "tool_m": np.asarray(p.tool_m, np.float64),
    }


def posed_error_m(
    prior: Any, measured_m: np.ndarray, payload_kg: np.ndarray, station: Any, rotvec_rad: Any
) -> np.ndarray:
    """(N, 3) ``c(T p) - p`` of a physics prior (:class:`cablecal.models.prior.PhysicsPrior`,
    its ``error_m``) with each row's command ``c`` solved at the row's commanded orientation
    ``rotvec_rad`` (N, 3) (rad; None: ``prior.error_m`` itself).

    Raises:
      InputError: no finite command for some row.
    """
    if rotvec_rad is None:
        return prior.error_m(measured_m, payload_kg, station)
    p = np.asarray(measured_m, np.float64).reshape(-1, 3)
    kg = np.broadcast_to(np.asarray(payload_kg, np.float64), (len(p),))
    q = prior.robot_frame_m(p, station)
    cmd = platform_commands_for(prior.physics, q, kg, rotvec_rad=rotvec_rad)
    if not np.all(np.isfinite(cmd)):
        raise InputError(f"{prior.path}: the physics gives no finite command for some rows")
    return cmd - p
