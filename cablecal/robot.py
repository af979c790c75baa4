"""The robot: a frozen pytree description loaded from TOML, and its inverse kinematics.

Frame and units (everywhere in cablecal): the robot frame, metres, z up; x is the long
horizontal axis, y the short one. A *target* is the point the controller is asked to reach
(the tracked reflector / effector reference point); cables attach at ``target +
attach_offset_m``. Cable lengths are measured from each pulley's entry point (the anchor).

Pulley model (``pulley_radius_m > 0``): each anchor is a guide pulley that swivels about a
vertical axis through its entry point ``a``. The cable comes up that axis, wraps over the pulley
(radius r) in the vertical plane that holds the attachment point p, and leaves it tangentially
towards p. The length is ``r * wrap_angle + |p - exit_point|``; with r = 0 it is ``|p - a|``.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from .atomic import sha256_bytes
from .errors import ConfigError

__all__ = [
    "Robot",
    "RobotErrors",
    "Randomization",
    "SimSettings",
    "load_robot",
    "builtin_robots",
    "resolve_config",
    "robot_from_dict",
    "ik",
    "command_lengths",
    "pulley_geometry",
    "forward_kinematics",
    "in_workspace",
]


@struct.dataclass
class RobotErrors:
    """How the physical robot deviates from its nominal description (what calibration learns).

    Attributes:
      anchor_offset_m: (n, 3) true anchor = nominal anchor + offset (m).
      winch_scale: (n,) relative winch scale error: paid-out rest length =
        (1 + scale) * commanded length + homing.
      winch_homing_m: (n,) winch homing (zero) offset (m).
    """

    anchor_offset_m: jax.Array
    winch_scale: jax.Array
    winch_homing_m: jax.Array


@struct.dataclass
class Randomization:
    """Per-world spreads for domain randomisation (standard deviations of Gaussians).

    All zero means every simulated world is the nominal-plus-errors robot.

    Attributes:
      payload_rel: relative payload spread (0.05 = 5 %).
      ea_rel: relative spread of the cable stiffness EA.
      anchor_m: spread of each anchor coordinate (m), on top of ``errors.anchor_offset_m``.
      winch_scale: spread of each winch scale error (relative).
      winch_homing_m: spread of each winch homing offset (m).
    """

    payload_rel: float = struct.field(pytree_node=False, default=0.0)
    ea_rel: float = struct.field(pytree_node=False, default=0.0)
    anchor_m: float = struct.field(pytree_node=False, default=0.0)
    winch_scale: float = struct.field(pytree_node=False, default=0.0)
    winch_homing_m: float = struct.field(pytree_node=False, default=0.0)


@struct.dataclass
class SimSettings:
    """Numerical settings of the settle simulation (statics do not depend on them).

    Attributes:
      dt_s: integrator time step (s).
      max_steps: step budget per world before it is reported as unsettled.
      check_every: steps between two settle checks.
      settle_speed_m_per_s: a world is settled when its speed is below this.
      damping_per_sqrt_kg: joint damping coefficient c = damping_per_sqrt_kg * sqrt(m) (N s/m).
      predictor_iterations: Newton iterations of the static predictor that gives the settle's
        initial state (0: start at the commanded pose).
    """

    dt_s: float = struct.field(pytree_node=False, default=0.01)
    max_steps: int = struct.field(pytree_node=False, default=600)
    check_every: int = struct.field(pytree_node=False, default=25)
    settle_speed_m_per_s: float = struct.field(pytree_node=False, default=1e-5)
    damping_per_sqrt_kg: float = struct.field(pytree_node=False, default=120.0)
    predictor_iterations: int = struct.field(pytree_node=False, default=12)


@struct.dataclass
class Robot:
    """A cable robot with n cables from anchors (pulleys) to one attachment point.

    Attributes:
      anchors_m: (n, 3) nominal pulley entry points, robot frame (m).
      attach_offset_m: (3,) cable attachment point relative to the target point (m).
      pulley_radius_m: () pulley radius (m); 0 means point anchors.
      workspace_lo_m: (3,) lower corner of the workspace box (m).
      workspace_hi_m: (3,) upper corner of the workspace box (m).
      cable_ea_n: () axial stiffness E*A of every cable (N); stiffness k = EA / rest length.
      noise_base_m: () tracker noise, constant part (1 sigma, m), e.g. 20e-6.
      noise_per_m: () tracker noise growing with distance from the tracker (m per m), e.g. 5e-6.
      tracker_m: (3,) tracker position (m) for the distance-dependent noise.
      errors: the true robot's deviations from nominal.
      randomization: per-world spreads for ``simulate``'s domain randomisation.
      sim: numerical settings of the settle simulation.
      controller_pulley: whether the controller's IK models the pulleys (False: it commands
        straight-cable lengths, so the pulleys become an error source the compensator learns).
      payloads_kg: default payload list (kg).
      name: robot name.
      config_json: canonical JSON of the parsed configuration (provenance).
    """

    anchors_m: jax.Array
    attach_offset_m: jax.Array
    pulley_radius_m: jax.Array
    workspace_lo_m: jax.Array
    workspace_hi_m: jax.Array
    cable_ea_n: jax.Array
    noise_base_m: jax.Array
    noise_per_m: jax.Array
    tracker_m: jax.Array
    errors: RobotErrors
    randomization: Randomization = struct.field(pytree_node=False, default=Randomization())
    sim: SimSettings = struct.field(pytree_node=False, default=SimSettings())
    controller_pulley: bool = struct.field(pytree_node=False, default=False)
    payloads_kg: tuple[float, ...] = struct.field(pytree_node=False, default=())
    name: str = struct.field(pytree_node=False, default="robot")
    config_json: str = struct.field(pytree_node=False, default="{}")

    @property
    def n_cables(self) -> int:
        """Number of cables."""
        return int(np.shape(self.anchors_m)[0])

    @property
    def config_hash(self) -> str:
        """SHA-256 of the canonical configuration (what model dirs and sidecars record)."""
        return sha256_bytes(self.config_json.encode())

    @property
    def config(self) -> dict[str, Any]:
        """The parsed configuration as a plain dict."""
        return json.loads(self.config_json)


# ----------------------------------------------------------------------------- loading

_SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {
    # section -> key -> (kind, default); default _REQ means required
    "": {"name": ("str", "robot")},
    "frame": {
        "anchors_m": ("points", "REQ"),
        "attach_offset_m": ("vec3", [0.0, 0.0, 0.0]),
        "pulley_radius_m": ("nonneg", 0.0),
    },
    "controller": {"pulley_model": ("bool", False)},
    "workspace": {"lo_m": ("vec3", "REQ"), "hi_m": ("vec3", "REQ")},
    "cable": {"ea_n": ("pos", "REQ")},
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
    },
    "randomize": {
        "payload_rel": ("nonneg", 0.0),
        "ea_rel": ("nonneg", 0.0),
        "anchor_m": ("nonneg", 0.0),
        "winch_scale": ("nonneg", 0.0),
        "winch_homing_m": ("nonneg", 0.0),
    },
    "sim": {
        "dt_s": ("pos", 0.01),
        "max_steps": ("posint", 600),
        "check_every": ("posint", 25),
        "settle_speed_m_per_s": ("pos", 1e-5),
        "damping_per_sqrt_kg": ("pos", 120.0),
        "predictor_iterations": ("posint", 12),
    },
}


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


def _inside_hull_2d(points: np.ndarray, hull: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """True where each 2-D point lies inside the convex hull of ``hull`` points (inclusive)."""
    c = hull.mean(0)
    order = np.argsort(np.arctan2(hull[:, 1] - c[1], hull[:, 0] - c[0]))
    h = hull[order]
    e = np.roll(h, -1, axis=0) - h
    rel = points[:, None, :] - h[None, :, :]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    return np.all(cross >= -tol, axis=1)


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
    parsed: dict[str, dict[str, Any]] = {}
    for section in cfg:
        if section not in _SCHEMA and section not in _SCHEMA[""]:
            raise ConfigError(f"{source}: unknown section '{section}'")
    for section, keys in _SCHEMA.items():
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
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    off = np.asarray(parsed["frame"]["attach_offset_m"])
    if not np.all(_inside_hull_2d(corners + off[:2], anchors[:, :2])):
        raise ConfigError(
            f"{source}: key 'frame.anchors_m': the anchors' horizontal hull does not enclose "
            f"the workspace {lo.tolist()}..{hi.tolist()}"
        )
    if np.any(anchors[:, 2] <= hi[2] + off[2]):
        raise ConfigError(
            f"{source}: key 'frame.anchors_m': every anchor must be above the workspace top "
            f"(z > {hi[2] + off[2]:g} m at the attachment point)"
        )

    err = parsed["errors"]
    errs = {}
    for k, shape in (("anchor_offset_m", (n, 3)), ("winch_scale", (n,)), ("winch_homing_m", (n,))):
        v = np.zeros(shape) if err[k] is None else np.asarray(err[k], dtype=np.float64)
        if v.shape != shape:
            raise ConfigError(f"{source}: key 'errors.{k}' must have shape {shape}, got {v.shape}")
        errs[k] = v
    meas = parsed["measurement"]
    canonical = {s: v for s, v in parsed.items() if s}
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
        errors=RobotErrors(**errs),
        randomization=Randomization(**parsed["randomize"]),
        sim=SimSettings(**parsed["sim"]),
        controller_pulley=parsed["controller"]["pulley_model"],
        payloads_kg=tuple(parsed["payload"]["masses_kg"]),
        name=parsed[""]["name"],
        config_json=json.dumps(canonical, sort_keys=True),
    )


BUILTIN_DIR = Path(__file__).with_name("robots")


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


# ----------------------------------------------------------------------------- kinematics


def pulley_geometry(
    anchor_m: jax.Array, point_m: jax.Array, radius_m: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Length of one cable over a swivelling pulley, and its exit point.

    Args:
      anchor_m: (..., 3) pulley entry points (on the vertical swivel axis).
      point_m: (..., 3) cable attachment points.
      radius_m: pulley radius (m), broadcastable; 0 gives straight cables.

    Returns:
      ``(length_m, exit_m)``: (...,) cable length from the entry point (wrapped arc plus free
      span), and (..., 3) the point where the cable leaves the pulley.

    Example:
      >>> float(pulley_geometry(jnp.zeros(3), jnp.array([3.0, 0, -4]), 0.0)[0])
      5.0
    """
    u = point_m - anchor_m
    h = jnp.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2 + 1e-24)
    e = jnp.stack([u[..., 0] / h, u[..., 1] / h, jnp.zeros_like(h)], axis=-1)
    rho = h - radius_m
    v = u[..., 2]
    d = jnp.sqrt(rho**2 + v**2)
    free = jnp.sqrt(jnp.maximum(d**2 - radius_m**2, 0.0))
    theta = jnp.arctan2(v, rho) + jnp.arccos(jnp.clip(radius_m / jnp.maximum(d, 1e-12), -1, 1))
    wrap = jnp.pi - theta
    up = jnp.array([0.0, 0.0, 1.0])
    r = jnp.asarray(radius_m)[..., None]
    centre = anchor_m + r * e
    exit_m = centre + r * (jnp.cos(theta)[..., None] * e + jnp.sin(theta)[..., None] * up)
    return radius_m * wrap + free, exit_m


def command_lengths(robot: Robot, command_m: jax.Array) -> jax.Array:
    """(..., n) cable lengths the controller sends for command positions (nominal robot).

    Uses the pulley geometry only when the config's ``controller.pulley_model`` is true.
    """
    return ik(robot, command_m, pulley=robot.controller_pulley)


def ik(
    robot: Robot,
    target_m: jax.Array,
    *,
    pulley: bool = True,
    anchors_m: jax.Array | None = None,
) -> jax.Array:
    """Inverse kinematics: cable lengths that put the target point at ``target_m``.

    Pure and jit-able; vectorised over leading axes.

    Args:
      robot: the robot.
      target_m: (..., 3) target points, robot frame (m).
      pulley: include the pulley exit geometry (no effect when the radius is 0).
      anchors_m: (n, 3) anchors to use instead of the nominal ones (e.g. the true robot's).

    Returns:
      (..., n) cable lengths (m).

    Example:
      >>> ik(robot, jnp.zeros(3)).shape
      (4,)
    """
    a = robot.anchors_m if anchors_m is None else anchors_m
    p = jnp.asarray(target_m)[..., None, :] + robot.attach_offset_m
    if not pulley:
        return jnp.linalg.norm(p - a, axis=-1)
    return pulley_geometry(a, p, robot.pulley_radius_m)[0]


def forward_kinematics(
    robot: Robot,
    lengths_m: jax.Array,
    *,
    pulley: bool = True,
    iterations: int = 30,
) -> jax.Array:
    """Rigid-cable forward kinematics: the target point whose IK gives ``lengths_m``.

    Gauss-Newton least squares over the n >= 3 lengths, started at the workspace centre.

    Args:
      robot: the robot.
      lengths_m: (..., n) cable lengths (m).
      pulley: use the pulley geometry (as in :func:`ik`).
      iterations: Gauss-Newton iterations.

    Returns:
      (..., 3) target points (m).
    """
    lengths_m = jnp.asarray(lengths_m)

    def solve(ell: jax.Array) -> jax.Array:
        def resid(x: jax.Array) -> jax.Array:
            return ik(robot, x, pulley=pulley) - ell

        def step(x: jax.Array, _: None) -> tuple[jax.Array, None]:
            j = jax.jacfwd(resid)(x)
            dx = jnp.linalg.solve(j.T @ j + 1e-12 * jnp.eye(3), j.T @ resid(x))
            return x - dx, None

        x0 = 0.5 * (jnp.asarray(robot.workspace_lo_m) + jnp.asarray(robot.workspace_hi_m))
        x, _ = jax.lax.scan(step, x0.astype(ell.dtype), None, length=iterations)
        return x

    flat = lengths_m.reshape(-1, lengths_m.shape[-1])
    return jax.vmap(solve)(flat).reshape(*lengths_m.shape[:-1], 3)


def in_workspace(robot: Robot, points_m: jax.Array, *, margin_m: float = 0.0) -> jax.Array:
    """(...,) True where points lie inside the workspace box grown by ``margin_m``."""
    lo = jnp.asarray(robot.workspace_lo_m) - margin_m
    hi = jnp.asarray(robot.workspace_hi_m) + margin_m
    return jnp.all((points_m >= lo) & (points_m <= hi), axis=-1)
