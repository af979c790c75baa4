"""The vmapped MJX settle of rigid-platform worlds (6 DOF), checked against the float64 oracle.

One world is one platform on n cables: a body ``platform`` on a free joint, one site per
attachment point ``b_i`` in the body frame, and one spatial tendon per cable from its anchor
site (the pulley exit, frozen at the predicted pose as :func:`cablecal.sim.worlds.spans` does)
to its attachment site, a dead-band spring (``stiffness=k``, ``springlength="0 L"``) with
``k = EA / L`` of the whole rest length L and the free span's rest length ``L - arc``. Euler
integrator; contacts and constraints disabled, so MJX runs no solver.

:func:`platform_worlds` runs a float32 static predictor (:mod:`cablecal.sim.platform_predict`),
freezes the pulley exits there and writes the per-world fields into a batched MJX model; the
free joint starts at rest at the predicted pose (``qpos``: the body frame's origin, then its
quaternion wxyz; the inertial ``pos`` is the centre of mass in the body frame; linear ``qvel``
in the world frame, angular in the body frame). Each world's origin is put at its predicted
platform origin, so float32 ``qpos`` holds millimetres (platform4: 4.2 against 16.5 urad).

Damping per dof from each mode's own stiffness (a 4-cable platform's rotations are held by
gravity and geometry, far softer than its cables): :func:`mode_damping`. :func:`settle_platform`
steps ``mjx.step`` under ``jax.vmap`` in a ``lax.while_loop`` until the mean linear and angular
speeds over ``check_every`` steps are below their tolerances (or the budget is spent).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cablecal.rotation import matrix_to_quaternion, quaternion_to_matrix
from cablecal.sim import platform_predict
from cablecal.sim.oracle import GRAVITY_M_PER_S2
from cablecal.sim.platform import Platform, mass_properties
from cablecal.sim.platform_oracle import platform_statics, stiffness
from cablecal.sim.platform_predict import PREDICTOR_ITERATIONS, predict_pose
from cablecal.sim.platform_rounds import ROUNDS_FROM, StragglerRounds
from cablecal.sim.robot import Robot, pulley_geometry
from cablecal.sim.worlds import import_mjx

__all__ = ["PLATFORM_FIELDS", "PlatformRest", "platform_model_xml", "platform_model"]
__all__ += ["combined_inertia", "predict_pose", "frozen_spans", "mode_damping"]
__all__ += ["platform_worlds", "settle_platform", "platform_settle"]

PLATFORM_FIELDS = ("site_pos", "tendon_stiffness", "tendon_lengthspring", "body_mass")
PLATFORM_FIELDS += ("body_ipos", "body_inertia", "body_iquat", "dof_damping")
"""The MJX model fields :func:`platform_worlds` sets per world."""

ZETA = 0.7
"""Damping ratio of every mode: 0.7 settled both built-in platforms closest to the oracle at the
default speed tolerance (0.5-1.5 tried, ``docs/DESIGN.md``)."""
STIFFNESS_FLOOR = 1e-3
"""Floor of each dof's stiffness, relative to the largest of its kind (translation, rotation)."""


@struct.dataclass
class PlatformRest:
    """Where each platform world came to rest (leading axis B).

    Attributes: ``r_m`` (B, 3) platform origin (m), ``rot`` (B, 3, 3) orientation, ``settled``
    (B,) both speeds below their tolerances within the budget, ``steps`` (B,) int32 steps run;
    ``stiffness`` (B, 6, 6) the stiffness ``-dQ/dq`` at the predictor's pose
    (:func:`platform_settle`; the float64 finish's chord, :mod:`cablecal.sim.platform_finish`).
    """

    r_m: jax.Array
    rot: jax.Array
    settled: jax.Array
    steps: jax.Array
    stiffness: jax.Array | None = None


def _vec(v: Any) -> str:  # MJCF numbers
    return " ".join(f"{x:.9g}" for x in np.asarray(v, dtype=np.float64))


def platform_model_xml(robot: Robot) -> str:
    """MJCF text of a platform robot (nominal anchors, platform and payload-free mass; worlds
    override anchors, mass, centre of mass, inertia, springs and damping)."""
    plat = robot.platform
    if plat is None:
        raise ValueError("platform_model_xml needs a robot with a [platform] section")
    n = robot.n_cables
    inertia = np.asarray(plat.inertia_kg_m2, dtype=np.float64)
    full = [
        inertia[0, 0],
        inertia[1, 1],
        inertia[2, 2],
        inertia[0, 1],
        inertia[0, 2],
        inertia[1, 2],
    ]
    anchors = "\n".join(
        f'    <site name="anchor{i}" pos="{_vec(a)}" size="0.02"/>'
        for i, a in enumerate(np.asarray(robot.anchors_m))
    )
    attach = "\n".join(
        f'      <site name="attach{i}" pos="{_vec(b)}" size="0.01"/>'
        for i, b in enumerate(np.asarray(plat.attachments_m))
    )
    tendons = "\n".join(
        f'    <spatial name="cable{i}" stiffness="1" springlength="0 1">\n'
        f'      <site site="anchor{i}"/>\n      <site site="attach{i}"/>\n    </spatial>'
        for i in range(n)
    )
    mass = max(float(np.asarray(plat.mass_kg)), 1e-3)
    return f"""<mujoco model="cablecal-platform">
  <option timestep="{robot.sim.dt_s:.9g}" integrator="Euler" gravity="0 0 {-GRAVITY_M_PER_S2:.9g}">
    <flag contact="disable" constraint="disable"/>
  </option>
  <worldbody>
{anchors}
    <body name="platform" pos="0 0 0">
      <joint name="platform" type="free" damping="1"/>
      <inertial pos="{_vec(plat.com_m)}" mass="{mass:.9g}" fullinertia="{_vec(full)}"/>
{attach}
    </body>
  </worldbody>
  <tendon>
{tendons}
  </tendon>
</mujoco>
"""


def platform_model(robot: Robot, *, sparse: bool | None = None) -> Any:
    """The unbatched MJX model of :func:`platform_model_xml` (build once, reuse for every world).

    ``sparse`` (default: on the CPU) factorises the mass matrix with MJX's pure-JAX sparse LDL,
    as :func:`cablecal.sim.settle.settle_model` does (no batched LAPACK calls on the CPU).
    """
    mujoco, mjx = import_mjx()
    mj_model = mujoco.MjModel.from_xml_string(platform_model_xml(robot))
    if sparse if sparse is not None else jax.devices()[0].platform == "cpu":
        mj_model.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    return mjx.put_model(mj_model)


def combined_inertia(platform: Platform, payload_kg: jax.Array) -> jax.Array:
    """(3, 3) inertia (kg m^2) of platform + payload (a point mass at ``payload_com_m``) about
    their joint centre of mass (:func:`cablecal.sim.platform.mass_properties`), platform axes."""
    _, com = mass_properties(platform, payload_kg)
    eye = jnp.eye(3)

    def shift(m: jax.Array, d: jax.Array) -> jax.Array:
        return m * (jnp.dot(d, d) * eye - jnp.outer(d, d))

    m_p = jnp.asarray(platform.mass_kg)
    total = jnp.asarray(platform.inertia_kg_m2) + shift(m_p, jnp.asarray(platform.com_m) - com)
    return total + shift(jnp.asarray(payload_kg), jnp.asarray(platform.payload_com_m) - com)


def frozen_spans(
    anchors_m: jax.Array, rest_m: jax.Array, points_m: jax.Array, radius_m: float
) -> tuple[jax.Array, jax.Array]:
    """``(start (B, n, 3), free rest (B, n))``: where each straight span starts (the anchor, or
    the pulley exit for the attachment points ``points_m`` (B, n, 3)) and its rest length
    ``L - wrapped arc`` (m); exact at ``points_m``, second order away from them."""
    if radius_m <= 0.0:
        return anchors_m, rest_m
    total, exit_m = pulley_geometry(anchors_m, points_m, radius_m)
    arc = total - jnp.linalg.norm(points_m - exit_m, axis=-1)
    return exit_m, rest_m - arc


def mode_damping(
    k: jax.Array,
    rot: jax.Array,
    mass_kg: jax.Array,
    com_m: jax.Array,
    inertia_kg_m2: jax.Array,
    *,
    zeta: float = ZETA,
    floor: float = STIFFNESS_FLOOR,
) -> jax.Array:
    """(6,) free-joint damping: ``2 zeta sqrt(K_ii M)`` (N s/m) on the origin's velocity and
    ``2 zeta sqrt(K'_ii I_ii)`` (N m s/rad) on the body-frame angular velocity; ``K`` (6, 6) the
    stiffness in (r, world rotation vector), ``K' = R^T K_ww R``, ``I`` the inertia about the
    body origin. Stiffnesses are floored at ``floor`` times the largest of their kind."""
    k = 0.5 * (k + k.T)
    kt = jnp.diag(k)[:3]
    kr = jnp.diag(rot.T @ k[3:, 3:] @ rot)
    kt = jnp.maximum(kt, floor * jnp.max(jnp.abs(kt)))
    kr = jnp.maximum(kr, floor * jnp.max(jnp.abs(kr)))
    c = com_m
    i_origin = inertia_kg_m2 + mass_kg * (jnp.dot(c, c) * jnp.eye(3) - jnp.outer(c, c))
    lin = 2.0 * zeta * jnp.sqrt(kt * mass_kg)
    ang = 2.0 * zeta * jnp.sqrt(kr * jnp.diag(i_origin))
    return jnp.concatenate([lin, ang])


def _principal(inertia: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(3,) principal moments and (4,) wxyz quaternion of their axes (MuJoCo's body_iquat)."""
    vals, vecs = jnp.linalg.eigh(0.5 * (inertia + inertia.T))
    vecs = vecs.at[:, 2].multiply(jnp.sign(jnp.linalg.det(vecs)))
    return vals, matrix_to_quaternion(vecs, order="wxyz")


def platform_worlds(
    mjx_model: Any,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    mass_kg: jax.Array,
    com_m: jax.Array,
    *,
    attachments_m: jax.Array,
    r0_m: jax.Array,
    rot0: jax.Array,
    radius_m: float,
    inertia_kg_m2: jax.Array,
    predictor_iterations: int = PREDICTOR_ITERATIONS,
    zeta: float = ZETA,
    recentre: bool = True,
) -> tuple[Any, Any, jax.Array, jax.Array]:
    """Per-world MJX models of platform worlds, started at the float32 static predictor.

    Args:
      mjx_model: the unbatched model of :func:`platform_model`.
      anchors_m: (B, n, 3) pulley entry points (m).
      rest_m: (B, n) rest lengths L (m); k = EA / L of the whole length.
      ea_n: (B,) axial stiffness EA (N).
      mass_kg: (B,) total mass, platform + payload (kg).
      com_m: (B, 3) their centre of mass, platform frame (m).
      attachments_m: (n, 3) attachment points, platform frame (m).
      r0_m, rot0: (B, 3), (B, 3, 3) the predictor's start pose (e.g. the commanded one).
      radius_m: pulley radius (m); 0: point anchors.
      inertia_kg_m2: (3, 3) or (B, 3, 3) inertia about the centre of mass, platform axes.
      predictor_iterations: Newton steps of the eigen schedule (:data:`PREDICTOR_ITERATIONS`)
        where :func:`cablecal.sim.platform_predict.plan_for` gives no plan (chunks under
        :data:`cablecal.sim.platform_predict.FAST_FROM` worlds on fewer than 6 cables).
      zeta: damping ratio of every mode (:func:`mode_damping`).
      recentre: put each world's origin at its predicted platform origin (the anchors move;
        gravity is uniform), so float32 ``qpos`` holds millimetres, not metres.

    Returns:
      ``(batched_model, in_axes, qpos0 (B, 7), origin (B, 3), stiffness (B, 6, 6))``: the world
      origin in the robot frame is ``origin``; the platform origin is ``origin + qpos[:3]``;
      ``stiffness`` is ``-dQ/dq`` at the predicted pose (what sets the damping).
    """
    f32 = jnp.float32
    anchors, rest = jnp.asarray(anchors_m, f32), jnp.asarray(rest_m, f32)
    b, n = rest.shape
    ea, mass = jnp.asarray(ea_n, f32), jnp.asarray(mass_kg, f32)
    com, att = jnp.asarray(com_m, f32), jnp.asarray(attachments_m, f32)
    inertia = jnp.broadcast_to(jnp.asarray(inertia_kg_m2, f32), (b, 3, 3))
    pulley = radius_m > 0.0
    statics = jax.vmap(lambda a, L, e, c, m: platform_statics(a, L, e, att, c, m, radius_m))(
        anchors, rest, ea, com, mass
    )
    r0 = jnp.broadcast_to(jnp.asarray(r0_m, f32), (b, 3))
    rot0 = jnp.broadcast_to(jnp.asarray(rot0, f32), (b, 3, 3))
    fast = b >= platform_predict.FAST_FROM  # GPU-sized chunks
    plan = platform_predict.plan_for(n, b)
    if plan is not None:
        r, rot = platform_predict.predict_pose_fast(statics, r0, rot0, pulley, plan)
    else:
        r, rot = predict_pose(statics, r0, rot0, predictor_iterations, pulley)
    points = r[:, None, :] + jnp.einsum("bij,nj->bni", rot, att)
    start, free = frozen_spans(anchors, rest, points, radius_m)
    k = jax.vmap(lambda rr, q, s: stiffness(rr, q, s, pulley=pulley)[1])(r, rot, statics)
    damping = jax.vmap(lambda kk, q, m, c, i: mode_damping(kk, q, m, c, i, zeta=zeta))(
        k, rot, mass, com, inertia
    )
    origin = r if recentre else jnp.zeros_like(r)
    if fast and np.ndim(inertia_kg_m2) == 2:  # one inertia for the chunk: one eigh
        moments, iquat = (jnp.broadcast_to(v, (b, *v.shape)) for v in _principal(inertia[0]))
    else:
        moments, iquat = jax.vmap(_principal)(inertia)

    def per_body(field: Any, value: jax.Array) -> jax.Array:
        full = jnp.broadcast_to(jnp.asarray(field, f32), (b, *np.shape(field)))
        return full.at[:, 1].set(value)

    site_pos = jnp.concatenate(
        [start - origin[:, None, :], jnp.broadcast_to(att, (b, n, 3))], axis=1
    )
    fields = {
        "site_pos": site_pos,
        "tendon_stiffness": ea[:, None] / rest,
        "tendon_lengthspring": jnp.stack([jnp.zeros_like(free), free], axis=-1),
        "body_mass": per_body(mjx_model.body_mass, mass),
        "body_ipos": per_body(mjx_model.body_ipos, com),
        "body_inertia": per_body(mjx_model.body_inertia, moments),
        "body_iquat": per_body(mjx_model.body_iquat, iquat),
        "dof_damping": damping,
    }
    assert set(fields) == set(PLATFORM_FIELDS)
    in_axes = jax.tree_util.tree_map(lambda _: None, mjx_model)
    in_axes = in_axes.tree_replace(dict.fromkeys(fields, 0))
    qpos0 = jnp.concatenate([r - origin, matrix_to_quaternion(rot, order="wxyz")], axis=-1)
    return mjx_model.tree_replace(fields), in_axes, qpos0, origin, k


def settle_platform(
    batched_model: Any,
    in_axes: Any,
    qpos0: jax.Array,
    origin_m: jax.Array,
    *,
    dt_s: float,
    max_steps: int | jax.Array,
    check_every: int = 10,
    speed_m_per_s: float = 1e-5,
    speed_rad_per_s: float = 1e-5,
    tail_fraction: float = 0.125,
) -> PlatformRest:
    """Step every world from rest at ``qpos0`` until it settles or ``max_steps`` is spent.

    Every ``check_every`` steps a world is tested: settled when its mean linear speed (origin
    displacement / time, m/s) and mean angular speed (rotation angle / time, rad/s) over the
    last ``check_every`` steps are below ``speed_m_per_s`` and ``speed_rad_per_s`` and its
    instantaneous speeds below 10x those. Settled worlds stop (``lax.while_loop`` under
    ``vmap``: finished worlds are frozen). Returns the rest poses in the robot frame. From
    ``ROUNDS_FROM`` worlds the stragglers run in rounds (:mod:`cablecal.sim.platform_rounds`).
    """
    _, mjx = import_mjx()
    span_s = check_every * dt_s

    def init(model: Any, q0: jax.Array) -> Any:
        data = mjx.make_data(model)
        return data.replace(qpos=q0.astype(data.qpos.dtype), qvel=jnp.zeros_like(data.qvel))

    def run(model: Any, data: Any, done0: Any = False, steps0: Any = 0, limit: Any = max_steps):
        def cond(c: tuple[Any, jax.Array, jax.Array]) -> jax.Array:
            return jnp.logical_and(~c[1], c[2] < limit)

        def body(c: tuple[Any, jax.Array, jax.Array]) -> tuple[Any, jax.Array, jax.Array]:
            d0, _, steps = c
            d = jax.lax.fori_loop(0, check_every, lambda _, dd: mjx.step(model, dd), d0)
            lin = jnp.linalg.norm(d.qpos[:3] - d0.qpos[:3]) / span_s
            dq = d.qpos[3:7] * jnp.sign(jnp.dot(d.qpos[3:7], d0.qpos[3:7])) - d0.qpos[3:7]
            ang = 2.0 * jnp.linalg.norm(dq) / span_s
            done = (lin < speed_m_per_s) & (ang < speed_rad_per_s)
            done &= jnp.linalg.norm(d.qvel[:3]) < 10.0 * speed_m_per_s
            done &= jnp.linalg.norm(d.qvel[3:]) < 10.0 * speed_rad_per_s
            return d, done, steps + check_every

        return jax.lax.while_loop(cond, body, (data, jnp.bool_(done0), jnp.int32(steps0)))

    data = jax.vmap(init, in_axes=(in_axes, 0))(batched_model, qpos0)
    if qpos0.shape[0] < ROUNDS_FROM:
        data, done, steps = jax.vmap(run, in_axes=(in_axes, 0))(batched_model, data)
    else:
        rounds = StragglerRounds(run, in_axes, PLATFORM_FIELDS, check_every, tail_fraction)
        data, done, steps = rounds(batched_model, data, max_steps)
    rot = quaternion_to_matrix(data.qpos[:, 3:7], order="wxyz")
    return PlatformRest(r_m=origin_m + data.qpos[:, :3], rot=rot, settled=done, steps=steps)


def platform_settle(
    robot: Robot,
    mjx_model: Any,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    mass_kg: jax.Array,
    com_m: jax.Array,
    *,
    attachments_m: jax.Array,
    r0_m: jax.Array,
    rot0: jax.Array,
    inertia_kg_m2: jax.Array,
    predictor_iterations: int = PREDICTOR_ITERATIONS,
    max_steps: int | None = None,
    zeta: float = ZETA,
    speed_rad_per_s: float = 1e-5,
) -> PlatformRest:
    """The rest poses of B platform worlds: :func:`platform_worlds` then
    :func:`settle_platform` (jit it; arguments as there, ``robot`` gives the pulley radius,
    ``dt_s``, ``check_every``, ``settle_speed_m_per_s`` and the default ``max_steps``)."""
    s = robot.sim
    model_b, in_axes, qpos0, origin, k = platform_worlds(
        mjx_model,
        anchors_m,
        rest_m,
        ea_n,
        mass_kg,
        com_m,
        attachments_m=attachments_m,
        r0_m=r0_m,
        rot0=rot0,
        radius_m=float(np.asarray(robot.pulley_radius_m)),
        inertia_kg_m2=inertia_kg_m2,
        predictor_iterations=predictor_iterations,
        zeta=zeta,
    )
    budget = s.max_steps if max_steps is None else max_steps
    kw = {"dt_s": s.dt_s, "check_every": s.check_every, "speed_m_per_s": s.settle_speed_m_per_s}
    rest = settle_platform(
        model_b, in_axes, qpos0, origin, max_steps=budget, speed_rad_per_s=speed_rad_per_s, **kw
    )
    return rest.replace(stiffness=k)
