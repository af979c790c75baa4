"""Robot configuration files (TOML): schema, validation with clear errors, built-in robots.

A config names every value with its unit (``anchors_m``, ``ea_n``, ``masses_kg``). Unknown
sections and keys are refused (typos are errors), missing required keys, wrong types, negative
masses/stiffnesses, an empty workspace and anchors that do not enclose the workspace are refused
with the file and key in the message. ``default`` (and the other names in
:func:`builtin_robots`) are shipped inside the package.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.errors import ConfigError
from cablecal.sim.constrained import (
    CONSTRAINED_KEYS,
    CONTROLLER_LENGTHS,
    check_workspace,
    parse_constrained,
)
from cablecal.sim.platform_config import PLATFORM_KEYS, parse_platform
from cablecal.sim.rig import DRUM_KEYS, compliance_of, parse_drum
from cablecal.sim.robot import Randomization, Robot, RobotErrors, SimSettings

__all__ = ["load_robot", "robot_from_dict", "builtin_robots", "resolve_config", "BUILTIN_DIR"]


def _defaults(cls: type) -> dict[str, Any]:
    """Field defaults of a (flax struct) dataclass: the one place config defaults are set."""
    return {f.name: f.default for f in dataclasses.fields(cls)}


_ROBOT, _RAND, _SIM = _defaults(Robot), _defaults(Randomization), _defaults(SimSettings)
_SIM_KINDS = {
    "dt_s": "pos",
    "max_steps": "posint",
    "check_every": "posint",
    "settle_speed_m_per_s": "pos",
    "damping_per_sqrt_kg": "pos",
    "predictor_iterations": "posint",
}

_SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {
    # section -> key -> (kind, default); the default "REQ" means required
    "": {"name": ("str", _ROBOT["name"])},
    "frame": {
        "anchors_m": ("points", "REQ"),
        "attach_offset_m": ("vec3", [0.0, 0.0, 0.0]),
        "pulley_radius_m": ("nonneg", 0.0),
    },
    "controller": {
        "pulley_model": ("bool", _ROBOT["controller_pulley"]),
        "lengths": ("str", CONTROLLER_LENGTHS[0]),
    },
    "workspace": {"lo_m": ("vec3", "REQ"), "hi_m": ("vec3", "REQ")},
    "cable": {"ea_n": ("pos", "REQ"), "weight_n_per_m": ("nonneg", 0.0)},
    "payload": {"masses_kg": ("posvec", "REQ")},
    "measurement": {
        "noise_base_m": ("nonneg", 0.0),
        "noise_per_m": ("nonneg", 0.0),
        "tracker_m": ("vec3", [0.0, 0.0, 0.0]),
    },
    "errors": {
        "anchor_offset_m": ("points", None),
        "winch_scale": ("vecn", None),
        "winch_homing_m": ("vecn", None),
        "anchor_compliance_m_per_n": ("vecn", None),
        "frame_compliance_m_per_n": ("nonneg", None),
    },
    "randomize": {k: ("nonneg", v) for k, v in _RAND.items()},
    "sim": {k: (_SIM_KINDS[k], v) for k, v in _SIM.items()},
    "platform": PLATFORM_KEYS,
    "fully_constrained": CONSTRAINED_KEYS,
    "drum": DRUM_KEYS,
}
_OPTIONAL_SECTIONS = ("platform", "fully_constrained", "drum")
"""Sections parsed only where the file has them (a point-mass config keeps its canonical form)."""


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check(src: str, key: str, kind: str, v: Any) -> Any:
    where = f"{src}: key '{key}'"
    if kind == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"{where} must be true or false, got {v!r}")
        return v
    if kind == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{where} must be a string, got {type(v).__name__}")
        return v
    if kind in ("pos", "nonneg", "posint"):
        if not _is_num(v):
            raise ConfigError(f"{where} must be a finite number, got {v!r}")
        if kind == "pos" and v <= 0:
            raise ConfigError(f"{where} must be > 0, got {v}")
        if kind == "nonneg" and v < 0:
            raise ConfigError(f"{where} must be >= 0, got {v}")
        if kind == "posint" and (int(v) != v or v < 1):
            raise ConfigError(f"{where} must be a whole number >= 1, got {v}")
        return int(v) if kind == "posint" else float(v)
    if kind == "numorvec":  # one number, or a list of them
        return _check(src, key, "vecn" if isinstance(v, list) else "nonneg", v)
    if kind in ("vec3", "vecn", "posvec"):
        if not isinstance(v, list) or not all(_is_num(x) for x in v):
            raise ConfigError(f"{where} must be a list of finite numbers, got {v!r}")
        if kind == "vec3" and len(v) != 3:
            raise ConfigError(f"{where} must have 3 numbers (x, y, z), got {len(v)}")
        if kind == "posvec" and (not v or any(x <= 0 for x in v)):
            raise ConfigError(f"{where} must be a non-empty list of numbers > 0, got {v!r}")
        return [float(x) for x in v]
    if kind == "points":
        ok = isinstance(v, list) and all(
            isinstance(p, list) and len(p) == 3 and all(_is_num(x) for x in p) for p in v
        )
        if not ok:
            raise ConfigError(f"{where} must be a list of [x, y, z] points, got {v!r}")
        return [[float(x) for x in p] for p in v]
    raise AssertionError(kind)


HULL_TOLERANCE_M = 0.01
"""Workspace corners may lie this far outside the anchors' horizontal hull (an identified robot's
anchors sit a few mm off a nominal hull that passes through the workspace's edges)."""


def _inside_hull_2d(points: np.ndarray, hull: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """True where each 2-D point lies inside the convex hull of the ``hull`` points (inclusive).

    A real hull (Qhull), so anchors inside the hull of the others are allowed; points that span
    no area (all on one line) enclose nothing.
    """
    from scipy.spatial import ConvexHull, QhullError

    try:
        eq = ConvexHull(hull).equations  # (F, 3): normal . p + offset <= 0 inside
    except QhullError:
        return np.zeros(len(points), dtype=bool)
    return np.all(points @ eq[:, :2].T + eq[:, 2] <= tol, axis=1)


def _parse_sections(cfg: dict[str, Any], source: str) -> dict[str, dict[str, Any]]:
    """Every schema key checked, defaults filled: ``{section: {key: value}}`` ("" = top level)."""
    parsed: dict[str, dict[str, Any]] = {}
    for section in cfg:
        if section not in _SCHEMA and section not in _SCHEMA[""]:
            raise ConfigError(f"{source}: unknown section '{section}'")
    for section, keys in _SCHEMA.items():
        if section in _OPTIONAL_SECTIONS and section not in cfg:
            continue
        table = cfg if section == "" else cfg.get(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: '{section}' must be a table")
        if section:
            for k in table:
                if k not in keys:
                    raise ConfigError(f"{source}: unknown key '{section}.{k}'")
        out = {}
        for k, (kind, default) in keys.items():
            full = f"{section}.{k}" if section else k
            if k in table:
                out[k] = _check(source, full, kind, table[k])
            elif default == "REQ":
                raise ConfigError(f"{source}: missing key '{full}'")
            else:
                out[k] = default
        parsed[section] = out

    return parsed


def robot_from_dict(cfg: dict[str, Any], *, source: str = "config") -> Robot:
    """Validate a parsed TOML dict and build a :class:`Robot`.

    Args:
      cfg: the parsed configuration.
      source: name used in error messages (usually the file path).

    Returns:
      The robot.

    Raises:
      ConfigError: naming the bad key and what is wrong with it.
    """
    if not isinstance(cfg, dict):
        raise ConfigError(f"{source}: configuration must be a table")
    parsed = _parse_sections(cfg, source)

    anchors = np.asarray(parsed["frame"]["anchors_m"], dtype=np.float64)
    n = anchors.shape[0]
    if n < 3:
        raise ConfigError(f"{source}: key 'frame.anchors_m' needs at least 3 anchors, got {n}")
    lo = np.asarray(parsed["workspace"]["lo_m"])
    hi = np.asarray(parsed["workspace"]["hi_m"])
    if np.any(lo >= hi):
        axis = "xyz"[int(np.argmax(lo >= hi))]
        raise ConfigError(
            f"{source}: workspace is empty: 'workspace.lo_m' must be below 'workspace.hi_m' "
            f"on every axis ({axis}: {lo['xyz'.index(axis)]} >= {hi['xyz'.index(axis)]})"
        )
    off = np.asarray(parsed["frame"]["attach_offset_m"])
    if "fully_constrained" not in parsed:
        _check_suspended(anchors, off, lo, hi, source)
    lengths = _controller_lengths(parsed, source)

    err = parsed["errors"]
    errs = {}
    for k, shape in (("anchor_offset_m", (n, 3)), ("winch_scale", (n,)), ("winch_homing_m", (n,))):
        v = np.zeros(shape) if err[k] is None else np.asarray(err[k], dtype=np.float64)
        if v.shape != shape:
            raise ConfigError(f"{source}: key 'errors.{k}' must have shape {shape}, got {v.shape}")
        errs[k] = v
    compliance, drum = _rig(parsed, n, source)
    meas = parsed["measurement"]
    platform = parse_platform(parsed["platform"], n, source) if "platform" in parsed else None
    tensions = None
    if "fully_constrained" in parsed:
        fc = parsed["fully_constrained"]
        tensions = parse_constrained(fc, lengths, n, platform is not None, source)
        radius = float(parsed["frame"]["pulley_radius_m"])
        payloads = tuple(parsed["payload"]["masses_kg"])
        check_workspace(anchors, platform, tensions, (lo, hi), payloads, radius, source)
    canonical = {s: v for s, v in parsed.items() if s}
    if lengths == CONTROLLER_LENGTHS[0]:  # the straight controller: the canonical form as before
        canonical["controller"] = {k: v for k, v in parsed["controller"].items() if k != "lengths"}
    if parsed["cable"]["weight_n_per_m"] == 0.0:  # straight cables: same canonical form as before
        canonical["cable"] = {k: v for k, v in parsed["cable"].items() if k != "weight_n_per_m"}
    canonical["errors"] = {k: v for k, v in err.items() if v is not None or k in errs}
    canonical["name"] = parsed[""]["name"]
    return Robot(
        anchors_m=anchors,
        attach_offset_m=off,
        pulley_radius_m=np.float64(parsed["frame"]["pulley_radius_m"]),
        workspace_lo_m=lo,
        workspace_hi_m=hi,
        cable_ea_n=np.float64(parsed["cable"]["ea_n"]),
        noise_base_m=np.float64(meas["noise_base_m"]),
        noise_per_m=np.float64(meas["noise_per_m"]),
        tracker_m=np.asarray(meas["tracker_m"]),
        errors=RobotErrors(**errs, compliance_m_per_n=compliance),
        cable_weight_n_per_m=np.float64(parsed["cable"]["weight_n_per_m"]),
        platform=platform,
        tensions=tensions,
        drum=drum,
        randomization=Randomization(**parsed["randomize"]),
        sim=SimSettings(**parsed["sim"]),
        controller_pulley=parsed["controller"]["pulley_model"],
        payloads_kg=tuple(parsed["payload"]["masses_kg"]),
        name=parsed[""]["name"],
        config_json=json.dumps(canonical, sort_keys=True),
    )


def _rig(parsed: dict[str, dict[str, Any]], n: int, source: str) -> tuple[Any, Any]:
    """``(compliance, drum)`` of a point-mass robot (:mod:`cablecal.sim.rig`; None: absent)."""
    compliance = compliance_of(parsed["errors"], n, source)
    drum = parse_drum(parsed["drum"], n, source) if "drum" in parsed else None
    if (compliance is not None or drum is not None) and "platform" in parsed:
        raise ConfigError(f"{source}: mount compliance and [drum] are for point-mass robots")
    if compliance is not None and parsed["cable"]["weight_n_per_m"] > 0.0:
        raise ConfigError(
            f"{source}: key 'errors.anchor_compliance_m_per_n': mount compliance is simulated "
            "on straight cables only (cable.weight_n_per_m = 0)"
        )
    return compliance, drum


def _check_suspended(
    anchors: np.ndarray, off: np.ndarray, lo: np.ndarray, hi: np.ndarray, source: str
) -> None:
    """The point mass's and the suspended platform's anchors: their horizontal hull encloses
    the workspace and every anchor is above its top."""
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    if not np.all(_inside_hull_2d(corners + off[:2], anchors[:, :2], HULL_TOLERANCE_M)):
        raise ConfigError(
            f"{source}: key 'frame.anchors_m': the anchors' horizontal hull does not enclose "
            f"the workspace {lo.tolist()}..{hi.tolist()} (to within {HULL_TOLERANCE_M:g} m)"
        )
    if np.any(anchors[:, 2] <= hi[2] + off[2]):
        raise ConfigError(
            f"{source}: key 'frame.anchors_m': every anchor must be above the workspace top "
            f"(z > {hi[2] + off[2]:g} m at the attachment point)"
        )


def _controller_lengths(parsed: dict[str, dict[str, Any]], source: str) -> str:
    """``controller.lengths``, checked: the tension controller needs ``[fully_constrained]``
    and straight cables."""
    lengths = parsed["controller"]["lengths"]
    if lengths not in CONTROLLER_LENGTHS:
        raise ConfigError(
            f"{source}: key 'controller.lengths' must be one of {', '.join(CONTROLLER_LENGTHS)}, "
            f"got {lengths!r}"
        )
    if lengths == "tension" and "fully_constrained" not in parsed:
        raise ConfigError(
            f"{source}: key 'controller.lengths': the tension controller needs a "
            f"[fully_constrained] section (its tension limits)"
        )
    if lengths == "tension" and parsed["cable"]["weight_n_per_m"] > 0.0:
        raise ConfigError(
            f"{source}: key 'controller.lengths': the tension controller models straight "
            f"cables (cable.weight_n_per_m must be 0)"
        )
    return lengths


BUILTIN_DIR = Path(__file__).parents[1] / "robots"


def builtin_robots() -> list[str]:
    """Names of the robot configs shipped inside the package (``default``, ...)."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def resolve_config(path: str | Path) -> Path:
    """A config path, or the name of a built-in robot (``default``) when no such file exists."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and (BUILTIN_DIR / f"{p.name}.toml").is_file():
        return BUILTIN_DIR / f"{p.name}.toml"
    return p


def load_robot(path: str | Path) -> Robot:
    """Load and validate a robot configuration file (TOML).

    Args:
      path: the ``.toml`` file, or the name of a built-in robot (``default``; see
        :func:`builtin_robots`), used when no file of that name exists.

    Returns:
      The robot.

    Raises:
      ConfigError: file missing/unreadable/not TOML, or a bad key (named in the message).
    """
    p = resolve_config(path)
    if not p.exists():
        hint = f" (built-in robots: {', '.join(builtin_robots())})" if p.suffix == "" else ""
        raise ConfigError(f"{p}: config file not found{hint}")
    if p.is_dir():
        raise ConfigError(f"{p}: is a directory, expected a .toml file")
    try:
        cfg = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return robot_from_dict(cfg, source=str(p))
