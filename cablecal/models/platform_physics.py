"""The physics of a platform robot being identified: where its tool point comes to rest, and back.

The platform counterpart of the point mass's forward map and inverse in
:mod:`cablecal.models.physics` (which dispatches here where ``robot.platform`` is not None). The
controller commands the nominal robot's lengths (the platform IK of the target, or the lengths a
dataset recorded); the true winches pay out :func:`~cablecal.models.physics_values.paid_out_m`;
the true platform (nominal attachment points, centre of mass and tool point plus the deviation
groups ``attachment_m`` (n, 3), ``com_m`` (3,) and ``tool_m`` (3,), platform frame, m) comes to
rest on the true anchors, EA and pulleys where the float64 platform oracle puts it
(:func:`cablecal.sim.platform_oracle.equilibrium`, started at the commanded pose). The tracker
reads the tool point ``r + R t``.

Derivatives (the LM solve's Jacobian, the inverse's Newton) are the implicit ones of the
equilibrium: at rest the generalised force ``Q(q, theta)`` is zero, so ``dq/dtheta = K^-1
dQ/dtheta`` with ``K = -dQ/dq`` (the oracle's stiffness in local coordinates about the rest
orientation). The solve itself runs on stopped gradients and the result is ``q* + (d - sg(d))``
with ``d = sg(K)^-1 Q(q*, theta)``: its value is the oracle's rest pose to the bit, its first
derivative the implicit one, at the cost of one force and stiffness evaluation per row (jacfwd
through the Newton loop would differentiate up to 40 steps with their eigenvalue lifting and
line search, which are not differentiable at the solution's switches).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cablecal.models.physics_values import (
    Nominal,
    damped_newton,
    in_blocks,
    paid_out_m,
    true_values,
)
from cablecal.rotation import exp_rotvec, log_rotation
from cablecal.sim.platform import Platform
from cablecal.sim.platform_oracle import (
    STEP_TOL,
    generalized_force,
    newton_step,
    platform_statics,
    stiffness,
)
from cablecal.sim.robot import Robot, command_lengths

__all__ = [
    "PLATFORM_GROUPS",
    "PlatformNominal",
    "platform_deviations",
    "gauge_projector",
    "rest_pose",
    "reached_pose",
    "reached_rotation",
    "platform_commands_for",
    "platform_orientation_for",
]

PLATFORM_GROUPS = ("attachment_m", "com_m", "tool_m")
"""The platform's deviation groups (platform frame, m): attachment points (n, 3), the platform's
centre of mass (3,), the tool point (3,)."""

PLAIN_STEPS = 16
"""Most undamped Newton steps of one rest pose (:func:`rest_pose`): the 4-cable platform, tilting
up to 0.7 rad, needs up to 13 from its commanded pose, CoGiRo 6."""
EQUILIBRIUM_ITERATIONS = 40
"""Most damped steps after them, for the rows the undamped steps did not settle."""


@struct.dataclass
class PlatformNominal:
    """The nominal values of a platform robot (the point mass's :class:`Nominal` fields and the
    platform's); a pytree. Build it with :meth:`of` (outside ``jit``: ``sag`` and ``gauge`` are
    computed from concrete values).

    Attributes:
      anchors_m, attach_offset_m, pulley_radius_m, ea_n, weight_n_per_m, winch_reference_m:
        as :class:`cablecal.models.physics_values.Nominal`.
      attachments_m: (n, 3) attachment points, platform frame (m).
      com_m: (3,) the platform's own centre of mass (m).  tool_m: (3,) the tool point (m).
      mass_kg: () the platform's mass (kg).  payload_com_m: (3,) the payload's centre of mass.
      command_rotvec_rad: (3,) the commanded orientation (the start pose's).
      gauge: (3n + 3, 3n + 3) the projector that removes the rigid motion of the attachment
        offsets from ``(attachment_m, tool_m)`` (:func:`gauge_projector`).
      sag: catenary cables (the nominal cable weight is > 0); static.
      pulley: the pulley law (the nominal pulley radius is > 0, as the simulator); static.
    """

    anchors_m: jax.Array
    attach_offset_m: jax.Array
    pulley_radius_m: jax.Array
    ea_n: jax.Array
    weight_n_per_m: jax.Array
    winch_reference_m: jax.Array
    attachments_m: jax.Array
    com_m: jax.Array
    tool_m: jax.Array
    mass_kg: jax.Array
    payload_com_m: jax.Array
    command_rotvec_rad: jax.Array
    gauge: jax.Array
    sag: bool = struct.field(pytree_node=False, default=False)
    pulley: bool = struct.field(pytree_node=False, default=True)

    @classmethod
    def of(cls, robot: Robot) -> PlatformNominal:
        """The nominal values of a platform robot config (no ``[errors]``, no platform
        offsets)."""
        p = robot.platform
        base = Nominal.of(robot)  # the point mass's fields, built as there
        return cls(
            **{f.name: getattr(base, f.name) for f in dataclasses.fields(base)},
            attachments_m=jnp.asarray(p.attachments_m),
            com_m=jnp.asarray(p.com_m),
            tool_m=jnp.asarray(p.tool_m),
            mass_kg=jnp.asarray(p.mass_kg),
            payload_com_m=jnp.asarray(p.payload_com_m),
            command_rotvec_rad=jnp.asarray(p.command_rotvec_rad),
            gauge=jnp.asarray(gauge_projector(np.asarray(p.attachments_m), np.asarray(p.tool_m))),
            sag=robot.has_sag,
            pulley=float(np.asarray(robot.pulley_radius_m)) > 0.0,
        )


def platform_deviations(platform: Platform) -> dict[str, np.ndarray]:
    """The platform groups' deviations of a config's true platform (its offsets), NumPy."""
    e = platform.errors
    return {
        "attachment_m": np.asarray(e.attachment_offset_m, np.float64).reshape(-1, 3),
        "com_m": np.asarray(e.com_offset_m, np.float64).reshape(3),
        "tool_m": np.asarray(e.tool_offset_m, np.float64).reshape(3),
    }


def gauge_projector(
    attachments_m: np.ndarray, tool_m: np.ndarray, rotation: bool = True
) -> np.ndarray:
    """(3n + 3, 3n + 3) the linear map of ``(attachment offsets (n, 3), tool offset (3,))``
    flattened that takes away the rigid motion ``v + w x b_i`` fitted (least squares) to the
    attachment offsets, from them and from the tool offset (``v + w x t``).

    A rigid motion of every platform point together (attachment points, tool point, centre of
    mass) is the same body in another platform frame: the rest pose moves by its inverse and
    nothing measured changes. So the identification fixes the platform frame by the attachment
    points (their offsets carry no net translation or rotation) and estimates the tool point
    relative to them (the centre of mass is free: it absorbs its part of the motion).

    ``rotation=False``: the net translation only. Where the platform's orientation is measured
    (its reflectors fix the platform frame's orientation) a rotation of every platform point
    turns the rest pose the other way and the measured orientation with it: no longer the same
    measurements, so only a translation remains a gauge."""
    b = np.asarray(attachments_m, np.float64).reshape(-1, 3)
    n = len(b)
    pts = np.concatenate([b, np.asarray(tool_m, np.float64).reshape(1, 3)])

    def motion(p: np.ndarray) -> np.ndarray:  # (3, 6): v + w x p = [I, -hat(p)] (v, w)
        hat = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
        return np.concatenate([np.eye(3), -hat], axis=1)

    a_all = np.concatenate([motion(p) for p in pts])  # (3n + 3, 6)
    if not rotation:
        a_all = a_all[:, :3]
    fit = np.linalg.pinv(a_all[: 3 * n])  # (6, 3n): the rigid motion of the attachments
    sel = np.concatenate([np.eye(3 * n), np.zeros((3 * n, 3))], axis=1)
    return np.eye(3 * n + 3) - a_all @ fit @ sel


def rest_pose(r0_m, rot0, s, **kw) -> tuple[jax.Array, jax.Array]:
    """The oracle's stable rest pose from ``(r0, rot0)`` (vmap it), faster: first at most
    :data:`PLAIN_STEPS` of the oracle's Newton steps taken whole (no line search: the
    eigenvalue-lifted step descends and converges quadratically), then, for a row whose step is
    still above the oracle's tolerance, the oracle's damped steps with its line search
    (:func:`cablecal.sim.platform_oracle.equilibrium`'s loop) from there: under ``vmap`` that
    loop runs no step once every row has settled. Keywords as
    :func:`cablecal.sim.platform_oracle.generalized_force`.
    """

    def loop(state, most, line_search):
        def more(st):
            return (st[0] < most) & (st[3] > STEP_TOL)

        def body(st):
            i, r, rot, _ = st
            r_new, rot_new = newton_step(r, rot, s, line_search=line_search, **kw)
            return (
                i + 1,
                r_new,
                rot_new,
                jnp.linalg.norm(r_new - r) + jnp.linalg.norm(rot_new - rot),
            )

        return jax.lax.while_loop(more, body, state)

    start = (jnp.int32(0), r0_m, rot0, jnp.asarray(jnp.inf, r0_m.dtype))
    _, r, rot, step = loop(start, PLAIN_STEPS, 1)
    _, r, rot, _ = loop((jnp.int32(0), r, rot, step), EQUILIBRIUM_ITERATIONS, 8)
    return r, rot


def _row_pose(nom, tv, dev, x, rest, payload, cable_iterations, w0=None):
    """One row's rest ``(tool point (3,), rotation (3, 3))`` with the implicit derivative,
    started at the commanded pose of ``x`` at the orientation ``w0`` (3,) (None: the
    platform's own)."""
    att = nom.attachments_m + dev["attachment_m"]
    tool = nom.tool_m + dev["tool_m"]
    total = nom.mass_kg + payload
    com = (nom.mass_kg * (nom.com_m + dev["com_m"]) + payload * nom.payload_com_m) / total
    s = platform_statics(
        tv["anchors_m"], rest, tv["ea_n"], att, com, total, tv["pulley_radius_m"],
        tv["weight_n_per_m"],
    )  # fmt: skip
    kw = {"pulley": nom.pulley, "sag": nom.sag, "cable_iterations": cable_iterations}
    s0 = jax.lax.stop_gradient(s)
    w_cmd = nom.command_rotvec_rad if w0 is None else w0
    rot_cmd = exp_rotvec(jax.lax.stop_gradient(w_cmd))
    r0 = jax.lax.stop_gradient(x - rot_cmd @ nom.tool_m)
    r, rot = rest_pose(r0, rot_cmd, s0, **kw)
    q = generalized_force(r, jnp.zeros(3, r.dtype), rot, s, **kw)
    k = stiffness(r, rot, s0, **kw)[1]
    d = jnp.linalg.solve(0.5 * (k + k.T), q)
    d = d - jax.lax.stop_gradient(d)  # value 0, derivative K^-1 dQ/dtheta
    rot_out = exp_rotvec(d[3:]) @ rot
    return r + d[:3] + rot_out @ tool, rot_out


def reached_pose(
    nom: PlatformNominal,
    dev: dict[str, jax.Array],
    target_m: jax.Array,
    lengths_m: jax.Array,
    payload_kg: jax.Array,
    cable_iterations: int = 8,
    rotvec_rad: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Where the true platform's tool point comes to rest, and its orientation.

    Args:
      nom: nominal values (:meth:`PlatformNominal.of`).
      dev: deviations by group (the point mass's and :data:`PLATFORM_GROUPS`).
      target_m: (N, 3) commanded tool-point targets (m): the platform starts at their
        commanded pose.
      lengths_m: (N, n) commanded cable lengths (m).
      payload_kg: (N,) payloads (kg).
      cable_iterations: Newton iterations of each catenary's tensions (with sag).
      rotvec_rad: (N, 3) each row's commanded orientation (rad), where the rest starts (the
        lengths are the caller's); None: the platform's own for every row.

    Returns:
      ``(tool point (N, 3) m, orientation (N, 3) rotation vector rad)``, robot frame.
    """
    args = (nom, dev, target_m, lengths_m, payload_kg, cable_iterations, rotvec_rad)
    tool, rot = reached_rotation(*args)
    return tool, log_rotation(rot)


def reached_rotation(
    nom: PlatformNominal,
    dev: dict[str, jax.Array],
    target_m: jax.Array,
    lengths_m: jax.Array,
    payload_kg: jax.Array,
    cable_iterations: int = 8,
    rotvec_rad: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """:func:`reached_pose` with the orientation as rotation matrices ``(N, 3, 3)``: its
    derivative is smooth at any angle (a rotation vector's is not at the identity, where a
    fully-constrained platform rests)."""
    tv = true_values(nom, dev)
    rest = paid_out_m(tv, nom.winch_reference_m, lengths_m)

    def one(x, L, m, *w0):
        return _row_pose(nom, tv, dev, x, L, m, cable_iterations, *w0)

    posed = () if rotvec_rad is None else (rotvec_rad,)
    return jax.vmap(one)(target_m, rest, payload_kg, *posed)


@partial(jax.jit, static_argnames=("iterations",))
def _invert(robot, nom, dev, p, m, iterations):
    """(N, 3) the commands that reach ``p``; ``m`` (N,) the payloads, or (N, 4) the payload and
    each row's commanded orientation (rad) beside it."""
    tv = true_values(nom, dev)

    def tool_of(c: jax.Array, mm: jax.Array, w0: jax.Array | None) -> jax.Array:
        kw = {} if w0 is None else {"rotvec_rad": w0[None]}  # the lengths at w0, or as before
        rest = paid_out_m(tv, nom.winch_reference_m, command_lengths(robot, c[None], **kw)[0])
        return _row_pose(nom, tv, dev, c, rest, mm, 8, w0)[0]

    def one(pp: jax.Array, mw: jax.Array) -> jax.Array:
        mm, w0 = (mw, None) if mw.ndim == 0 else (mw[0], mw[1:])

        def reached_and_jacobian(c: jax.Array) -> tuple[jax.Array, jax.Array]:
            j, x = jax.jacfwd(lambda cc: (tool_of(cc, mm, w0),) * 2, has_aux=True)(c)
            return x, j

        return damped_newton(pp, reached_and_jacobian, iterations)

    return jax.vmap(one)(p, m)


@functools.cache
def _inverter(iterations: int) -> Callable[..., jax.Array]:
    """``f(robot, nom, dev, p, m)``: :func:`_invert` with ``iterations`` bound (one function
    object per count, so the compiled program is reused)."""
    return lambda r, n, d, pp, mm: _invert(r, n, d, pp, mm, iterations)


def platform_commands_for(
    physics,
    reached_m: np.ndarray,
    payload_kg: np.ndarray,
    *,
    iterations: int = 8,
    rotvec_rad: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 3) tool-point commands that make a platform physics reach ``reached_m`` (m).

    Newton on ``tool(c) = p`` from ``c = p`` with the implicit Jacobian of the rest pose
    chained with the nominal IK's and the winches' (steps of at most 5 cm), at most
    ``iterations`` steps; float64, in blocks
    (:func:`cablecal.models.physics_values.in_blocks`).

    Args:
      physics: a :class:`cablecal.models.physics.Physics` whose robot has a platform.
      reached_m: (N, 3) tool points to reach, robot frame (m).
      payload_kg: (N,) payloads (kg).
      rotvec_rad: (N, 3) each row's commanded orientation (rad): the controller's lengths
        at it and the rest started from it; None: the platform's own (the program of before).
    """
    name = f"platform_commands_for/{iterations}"
    return _in_float64_blocks(
        name, _inverter(iterations), physics, reached_m, payload_kg, rotvec_rad
    )


def _in_float64_blocks(name, fn, physics, reached_m, payload_kg, rotvec_rad=None) -> np.ndarray:
    """``fn(robot, nominal, deviations, p, m)`` of a platform physics in float64, over the rows
    of ``reached_m`` / ``payload_kg`` in blocks (:func:`physics_values.in_blocks`); with
    ``rotvec_rad`` (N, 3) ``m`` is (N, 4), payload and commanded orientation (``name/posed``)."""
    if rotvec_rad is not None:
        n = np.asarray(reached_m).reshape(-1, 3).shape[0]
        kg = np.broadcast_to(np.asarray(payload_kg, np.float64).reshape(-1), (n,))
        rot = np.asarray(rotvec_rad, np.float64).reshape(n, 3)
        name, payload_kg = f"{name}/posed", np.concatenate([kg[:, None], rot], axis=1)
    kg = np.asarray(payload_kg, np.float64)  # (N,), or (N, 4): the orientations beside them
    with jax.enable_x64(True):
        robot, dev = physics.in_float64()
        return in_blocks(
            name,
            fn,
            (robot, PlatformNominal.of(robot), dev),
            np.asarray(reached_m, np.float64).reshape(-1, 3),
            kg if kg.ndim == 2 else kg.reshape(-1),
        )


@partial(jax.jit, static_argnames=("iterations",))
def _orient(robot, nom, dev, p, m, iterations):
    """(N, 3) the rest orientation (rotation vector) at the commands that reach ``p``; ``m``
    as :func:`_invert`'s (the payloads, or each row's commanded orientation beside them)."""
    c = _invert(robot, nom, dev, p, m, iterations)
    tv = true_values(nom, dev)

    def one(cc: jax.Array, mw: jax.Array) -> jax.Array:
        mm, w0 = (mw, None) if mw.ndim == 0 else (mw[0], mw[1:])
        kw = {} if w0 is None else {"rotvec_rad": w0[None]}
        rest = paid_out_m(tv, nom.winch_reference_m, command_lengths(robot, cc[None], **kw)[0])
        return log_rotation(_row_pose(nom, tv, dev, cc, rest, mm, 8, w0)[1])

    return jax.vmap(one)(c, m)


@functools.cache
def _orienter(iterations: int) -> Callable[..., jax.Array]:
    return lambda r, n, d, pp, mm: _orient(r, n, d, pp, mm, iterations)


def platform_orientation_for(
    physics, reached_m: np.ndarray, payload_kg: np.ndarray, *, iterations: int = 8, rotvec_rad=None
) -> np.ndarray:
    """(N, 3) the orientation (rotation vector, rad, robot frame) a platform physics rests at
    when commanded to reach ``reached_m``: :func:`platform_commands_for`'s commands, then the
    rest pose they give (float64, in blocks).

    Args:
      physics: a :class:`cablecal.models.physics.Physics` whose robot has a platform.
      reached_m: (N, 3) tool points to reach, robot frame (m).
      payload_kg: (N,) payloads (kg).
      rotvec_rad: (N, 3) each row's commanded orientation (rad), or None: the platform's own.
    """
    name = f"platform_orientation_for/{iterations}"
    return _in_float64_blocks(
        name, _orienter(iterations), physics, reached_m, payload_kg, rotvec_rad
    )
