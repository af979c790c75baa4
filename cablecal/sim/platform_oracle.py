"""Static equilibrium of a rigid platform on elastic cables: force and torque balance (6 DOF).

The platform's rest pose ``(r, R)`` minimises the potential

    E(r, R) = sum_i U_i(r + R b_i) + M g z_com,    z_com = (r + R c)_z

with ``U_i`` cable i's elastic energy at its attachment point: the straight tension-only spring
``1/2 k_i max(0, len_i - L_i)^2`` (``k_i = EA / L_i``, the pulley law of
:func:`cablecal.sim.robot.pulley_geometry` for ``len_i``), or the elastic catenary
(:func:`cablecal.sim.catenary.cable_force`, whose force is the gradient of its potential).

The solve is Newton's method on the generalised force ``Q = -dE/dq`` in local coordinates
``q = (r, w)`` with ``R = exp(w) R0`` about the current orientation (re-centred after every step),
so ``Q = [sum f_i - M g e_z ; J_l(w)^T tau]`` with the world torque ``tau = sum (R b_i) x f_i +
(R c) x (-M g e_z)`` and SO(3)'s left Jacobian (the identity at w = 0). The stiffness
``K = -dQ/dq`` at ``w = 0`` is E's Hessian; where it is not positive definite (a start far from
rest, the soft rotations of an underactuated platform) its eigenvalues are lifted so the step
still descends, and the step length comes from a line search on the directional derivative
``-Q . d`` (never on E itself), as in the point-mass oracle. So the solve ends at a stable
equilibrium (a local minimum of E), and with fewer than 6 taut cables the orientation is
whatever that minimum is: an output, never assumed.

A platform whose attachment points, centre of mass and tool point all coincide is the point
mass, and this solve then gives the point-mass oracle's rest point (tested). Pure JAX,
jit-able, vmappable; float64 is the oracle, float32 the settle's predictor.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from flax import struct

from cablecal.rotation import exp_rotvec, left_jacobian
from cablecal.sim.catenary import cable_force
from cablecal.sim.oracle import GRAVITY_M_PER_S2
from cablecal.sim.robot import pulley_geometry

__all__ = [
    "PlatformStatics",
    "platform_statics",
    "generalized_force",
    "stiffness",
    "newton_step",
    "equilibrium",
]

MAX_STEP_M = 0.25
"""Trust region of one Newton step, translation (m)."""
MAX_STEP_RAD = 0.5
"""Trust region of one Newton step, rotation (rad)."""
STEP_TOL = 1e-13
""":func:`equilibrium` stops once a step moves the pose by less than this (m + rad, float64):
converged to rounding (Newton's steps shrink quadratically)."""
STEP_TOL_F32 = 1e-7
"""The same in float32."""


@struct.dataclass
class PlatformStatics:
    """Everything the balance needs besides the pose (arrays; a pytree, vmappable per world).

    Build it with :func:`platform_statics`.

    Attributes:
      anchors_m: (n, 3) pulley entry points, robot frame (m).
      rest_m: (n,) unstretched lengths L_i (m).
      ea_n: (n,) axial stiffnesses EA (N).
      attachments_m: (n, 3) attachment points, platform frame (m).
      com_m: (3,) centre of mass of platform and payload, platform frame (m).
      mass_kg: () total mass (kg).
      radius_m: () pulley radius (m).
      weight_n_per_m: () cable weight (N/m); used where ``sag`` is on.
    """

    anchors_m: jax.Array
    rest_m: jax.Array
    ea_n: jax.Array
    attachments_m: jax.Array
    com_m: jax.Array
    mass_kg: jax.Array
    radius_m: jax.Array
    weight_n_per_m: jax.Array


def platform_statics(
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array | float,
    attachments_m: jax.Array,
    com_m: jax.Array,
    mass_kg: jax.Array | float,
    radius_m: jax.Array | float = 0.0,
    weight_n_per_m: jax.Array | float = 0.0,
) -> PlatformStatics:
    """A :class:`PlatformStatics` in the anchors' float dtype (EA broadcast to every cable)."""
    dt = jnp.result_type(jnp.asarray(anchors_m).dtype, jnp.float32)
    rest = jnp.asarray(rest_m, dt)
    return PlatformStatics(
        anchors_m=jnp.asarray(anchors_m, dt),
        rest_m=rest,
        ea_n=jnp.broadcast_to(jnp.asarray(ea_n, dt), rest.shape),
        attachments_m=jnp.asarray(attachments_m, dt),
        com_m=jnp.asarray(com_m, dt),
        mass_kg=jnp.asarray(mass_kg, dt),
        radius_m=jnp.asarray(radius_m, dt),
        weight_n_per_m=jnp.asarray(weight_n_per_m, dt),
    )


def _straight_forces(points_m: jax.Array, s: PlatformStatics, pulley: bool) -> jax.Array:
    """(n, 3) forces of straight elastic tension-only cables at their attachment points (N)."""

    def energy(p: jax.Array) -> jax.Array:
        if pulley:
            ell = pulley_geometry(s.anchors_m, p, s.radius_m)[0]
        else:
            ell = jnp.sqrt(jnp.sum((p - s.anchors_m) ** 2, axis=-1))
        stretch = jnp.maximum(ell - s.rest_m, 0.0)
        return 0.5 * jnp.sum(s.ea_n / s.rest_m * stretch**2)

    return -jax.grad(energy)(points_m)


def _cable_forces(points_m: jax.Array, s: PlatformStatics, pulley: bool, sag: bool, iters: int):
    if not sag:
        return _straight_forces(points_m, s, pulley)
    radius = s.radius_m if pulley else jnp.zeros_like(s.radius_m)
    return jax.vmap(
        lambda p, a, L, k: cable_force(p, a, L, k, s.weight_n_per_m, radius, iterations=iters)
    )(points_m, s.anchors_m, s.rest_m, s.ea_n)


def generalized_force(
    r_m: jax.Array,
    w_rad: jax.Array,
    rot0: jax.Array,
    s: PlatformStatics,
    *,
    pulley: bool = False,
    sag: bool = False,
    cable_iterations: int = 8,
) -> jax.Array:
    """(6,) ``Q = -dE/d(r, w)`` (N, N m) at the pose ``(r, exp(w) rot0)``; zero at rest.

    Args:
      r_m: (3,) platform origin (m).
      w_rad: (3,) rotation vector applied in the world frame before ``rot0`` (rad).
      rot0: (3, 3) the orientation the local coordinates are taken about.
      s: the cables and the platform's mass properties.
      pulley: use the swivelling-pulley length law.
      sag: elastic catenary cables (``s.weight_n_per_m``) instead of straight ones.
      cable_iterations: Newton iterations of each catenary's tensions.
    """
    rot = exp_rotvec(w_rad) @ rot0
    arm = s.attachments_m @ rot.T  # (n, 3): R b_i
    f = _cable_forces(r_m + arm, s, pulley, sag, cable_iterations)
    weight = jnp.zeros(3, r_m.dtype).at[2].set(-s.mass_kg * GRAVITY_M_PER_S2)
    force = jnp.sum(f, axis=0) + weight
    torque = jnp.sum(jnp.cross(arm, f), axis=0) + jnp.cross(rot @ s.com_m, weight)
    return jnp.concatenate([force, left_jacobian(w_rad).T @ torque])


def stiffness(r_m: jax.Array, rot: jax.Array, s: PlatformStatics, **kw) -> tuple[jax.Array, ...]:
    """``(Q, K)`` at the pose ``(r, rot)``: the generalised force (6,) and the stiffness (6, 6)
    ``K = -dQ/dq`` (E's Hessian in the local coordinates). Keywords as in
    :func:`generalized_force`."""

    def q_of(x: jax.Array) -> jax.Array:
        return generalized_force(x[:3], x[3:], rot, s, **kw)

    x0 = jnp.concatenate([r_m, jnp.zeros(3, r_m.dtype)])
    return q_of(x0), -jax.jacfwd(q_of)(x0)


def newton_step(
    r_m: jax.Array, rot: jax.Array, s: PlatformStatics, *, line_search: int = 8, **kw
) -> tuple[jax.Array, jax.Array]:
    """One damped Newton step towards the stable rest pose; returns the new ``(r, rot)``.

    The stiffness is symmetrised and its eigenvalues lifted to at least a small ridge (so the
    step descends E even where E is not convex); the step is shortened to the trust region
    (:data:`MAX_STEP_M`, :data:`MAX_STEP_RAD`), then to the largest of 1, 1/2, ... whose
    directional derivative of E is still <= 0. Keywords as in :func:`generalized_force`.
    """
    q, k = stiffness(r_m, rot, s, **kw)
    k = 0.5 * (k + k.T)
    lam, vec = jnp.linalg.eigh(k)
    ridge = 1e-9 * jnp.max(jnp.abs(lam)) + 1e-6
    lam = jnp.maximum(jnp.abs(lam), ridge)  # a negative curvature is stepped down, not up
    d = vec @ ((vec.T @ q) / lam)
    scale = jnp.minimum(
        1.0,
        jnp.minimum(
            MAX_STEP_M / (jnp.linalg.norm(d[:3]) + 1e-30),
            MAX_STEP_RAD / (jnp.linalg.norm(d[3:]) + 1e-30),
        ),
    )
    d = d * scale
    ts = 0.5 ** jnp.arange(line_search, dtype=r_m.dtype)

    def slope(t: jax.Array) -> jax.Array:  # dE/dt along the step = -Q . d
        return -jnp.dot(generalized_force(r_m + t * d[:3], t * d[3:], rot, s, **kw), d)

    ok = jax.vmap(slope)(ts) <= 0.0
    t = jnp.where(jnp.any(ok), ts[jnp.argmax(ok)], ts[-1])
    return r_m + t * d[:3], exp_rotvec(t * d[3:]) @ rot


@partial(jax.jit, static_argnames=("pulley", "sag", "iterations", "cable_iterations"))
def equilibrium(
    r0_m: jax.Array,
    rot0: jax.Array,
    s: PlatformStatics,
    *,
    pulley: bool = False,
    sag: bool = False,
    iterations: int = 40,
    cable_iterations: int = 8,
) -> tuple[jax.Array, jax.Array]:
    """The platform's stable rest pose near ``(r0, rot0)`` (vmap it for a batch of worlds).

    Args:
      r0_m: (3,) start origin (m), e.g. the commanded pose's.
      rot0: (3, 3) start orientation.
      s: the cables and mass properties.
      pulley, sag, cable_iterations: as in :func:`generalized_force`.
      iterations: most Newton steps (fewer where a step moves the pose by less than
        :data:`STEP_TOL`; under ``vmap`` the batch runs as long as its slowest world).

    Returns:
      ``(r, rot)``: the rest origin (3,) (m) and orientation (3, 3).
    """
    kw = {"pulley": pulley, "sag": sag, "cable_iterations": cable_iterations}
    tol = STEP_TOL if r0_m.dtype == jnp.float64 else STEP_TOL_F32

    def more(state):
        i, _, _, step = state
        return (i < iterations) & (step > tol)

    def body(state):
        i, r, rot, _ = state
        r_new, rot_new = newton_step(r, rot, s, **kw)
        step = jnp.linalg.norm(r_new - r) + jnp.linalg.norm(rot_new - rot)
        return i + 1, r_new, rot_new, step

    start = (jnp.int32(0), r0_m, rot0, jnp.asarray(jnp.inf, r0_m.dtype))
    _, r, rot, _ = jax.lax.while_loop(more, body, start)
    return r, rot
