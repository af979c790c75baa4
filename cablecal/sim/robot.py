"""The robot: a frozen pytree description (loaded by :mod:`cablecal.sim.config`) and its kinematics.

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
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cablecal.atomic import sha256_bytes
from cablecal.sim.platform import Platform, attachment_points_m, commanded_pose
from cablecal.sim.tension import CableTensions, controller_tensions, stretched_rest_lengths

__all__ = [
    "commands_orientation",
    "Robot",
    "RobotErrors",
    "Randomization",
    "SimSettings",
    "ik",
    "command_lengths",
    "tension_command_lengths",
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
      compliance_m_per_n: (n,) each mount's compliance along its cable (m/N,
        :mod:`cablecal.sim.rig`), or None: a rigid frame (static).
    """

    anchor_offset_m: jax.Array
    winch_scale: jax.Array
    winch_homing_m: jax.Array
    compliance_m_per_n: tuple[float, ...] | None = struct.field(pytree_node=False, default=None)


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
      cable_weight_n_per_m: () cable weight per unstretched metre (N/m); 0 = straight cables,
        > 0 = elastic catenaries (:mod:`cablecal.sim.catenary`).
      platform: the rigid platform (:mod:`cablecal.sim.platform`), or None: the point mass, whose
        cables all end at ``target + attach_offset_m``.
      tensions: a fully-constrained layout's tension limits and controller
        (:mod:`cablecal.sim.tension`, the ``[fully_constrained]`` section), or None.
      drum: the winches' drum layers (:data:`cablecal.sim.rig.DrumLayers`, the ``[drum]``
        section; static), or None: single-layer drums.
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
    cable_weight_n_per_m: jax.Array = 0.0
    platform: Platform | None = None
    tensions: CableTensions | None = None
    drum: tuple | None = struct.field(pytree_node=False, default=None)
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
    def has_sag(self) -> bool:
        """Whether the cables have weight (sag): the catenary law replaces straight cables."""
        return float(np.asarray(self.cable_weight_n_per_m)) > 0.0

    @property
    def config_hash(self) -> str:
        """SHA-256 of the canonical configuration (what model dirs and sidecars record)."""
        return sha256_bytes(self.config_json.encode())

    @property
    def config(self) -> dict[str, Any]:
        """The parsed configuration as a plain dict."""
        return json.loads(self.config_json)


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


def commands_orientation(robot: Robot) -> bool:
    """The robot commands its platform's orientation: 6 or more cables, the controller's IK
    on the attachment points (an underactuated platform's orientation follows the statics)."""
    plat = robot.platform
    return plat is not None and plat.controller_attachments and robot.n_cables >= 6


def command_lengths(
    robot: Robot, command_m: jax.Array, *, rotvec_rad: jax.Array | None = None
) -> jax.Array:
    """(..., n) cable lengths the controller sends for command positions (nominal robot).

    Uses the pulley geometry only when the config's ``controller.pulley_model`` is true; on a
    platform robot, the attachment points and the commanded orientation only where the
    platform's ``controller_attachments`` is true (else the point-mass lengths). A
    fully-constrained robot whose controller is ``lengths = "tension"`` commands the unstretched
    lengths of its tension distribution instead (:func:`tension_command_lengths`).
    ``rotvec_rad`` (..., 3): per-command orientations of a platform (None: its own).
    """
    if robot.tensions is not None and robot.tensions.lengths == "tension":
        return tension_command_lengths(robot, command_m, rotvec_rad=rotvec_rad)
    platform = robot.platform is not None and robot.platform.controller_attachments
    if rotvec_rad is None:
        return ik(robot, command_m, pulley=robot.controller_pulley, platform=platform)
    return ik(
        robot, command_m, pulley=robot.controller_pulley, platform=platform, rotvec_rad=rotvec_rad
    )


def tension_command_lengths(
    robot: Robot, command_m: jax.Array, *, rotvec_rad: jax.Array | None = None
) -> jax.Array:
    """(..., n) the tension controller's lengths: the nominal IK (pulleys where the controller
    models them), each shortened by its stretch under the controller's tension distribution
    (:func:`cablecal.sim.tension.controller_tensions`); needs a platform and ``tensions``."""
    plat = robot.platform
    r, rot = commanded_pose(plat, command_m, rotvec_rad)
    points = attachment_points_m(r, rot, jnp.asarray(plat.attachments_m, r.dtype))
    anchors = jnp.asarray(robot.anchors_m, r.dtype)
    if robot.controller_pulley:
        lengths, starts = pulley_geometry(anchors, points, robot.pulley_radius_m)
    else:
        lengths, starts = jnp.linalg.norm(points - anchors, axis=-1), anchors
    t, _ = controller_tensions(plat, robot.tensions, command_m, starts, rotvec_rad=rotvec_rad)
    return stretched_rest_lengths(lengths, t, robot.cable_ea_n)


def ik(
    robot: Robot,
    target_m: jax.Array,
    *,
    pulley: bool = True,
    anchors_m: jax.Array | None = None,
    platform: bool = True,
    rotvec_rad: jax.Array | None = None,
) -> jax.Array:
    """Inverse kinematics: cable lengths that put the target point at ``target_m``.

    On a platform robot (and ``platform`` true) the cables end at the attachment points
    ``r + R b_i`` of the pose that puts the tool point at the target with the commanded
    orientation (:func:`cablecal.sim.platform.commanded_pose`); else at
    ``target + attach_offset_m``.

    Pure and jit-able; vectorised over leading axes.

    Args:
      robot: the robot.
      target_m: (..., 3) target points, robot frame (m).
      pulley: include the pulley exit geometry (no effect when the radius is 0).
      anchors_m: (n, 3) anchors to use instead of the nominal ones (e.g. the true robot's).
      platform: use the platform's attachment points where the robot has a platform.
      rotvec_rad: (..., 3) commanded orientations (rad); None: the platform's own.

    Returns:
      (..., n) cable lengths (m).

    Example:
      >>> ik(robot, jnp.zeros(3)).shape
      (4,)
    """
    a = robot.anchors_m if anchors_m is None else anchors_m
    if platform and robot.platform is not None:
        r, rot = commanded_pose(robot.platform, target_m, rotvec_rad)
        p = attachment_points_m(r, rot, jnp.asarray(robot.platform.attachments_m, r.dtype))
    else:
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
