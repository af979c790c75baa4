"""The tension controller of a fully-constrained platform: a tension distribution, then stretch.

With more cables than the platform's 6 degrees of freedom the lengths a controller commands
depend on the tensions it wants. The tension controller (``[controller] lengths = "tension"``)
solves, at each commanded pose, for tensions ``t`` with ``A t = f`` (:mod:`cablecal.sim.wrench`:
the structure matrix of the nominal geometry, the wrench that holds the nominal platform and
the controller's payload) inside the tension limits, and commands each cable's unstretched
length ``L_i = l_i / (1 + t_i / EA)``, so that the nominal robot, stretched by exactly those
tensions, sits at the commanded pose.

The distribution (``[fully_constrained] tension_method``):
- ``"qp"`` (default): the tensions nearest the mid tension ``t_m = (t_min + t_max) / 2`` in the
  2-norm, inside the limits: the quadratic programme ``min |t - t_m|^2`` s.t. ``A t = f``,
  ``t_min <= t <= t_max`` (the 2-norm force distribution of the CDPR literature, e.g. Verhoeven
  2004; its unconstrained solution is Pott's closed form), solved per pose by a semismooth
  Newton method on its 6-dimensional concave dual with an Armijo line search
  (:data:`QP_ITERATIONS` steps, pure JAX, vmapped). Unique and continuous in the pose wherever
  the pose is wrench-feasible, so the commanded lengths have no jumps.
- ``"improved-closed-form"``: Pott's improved closed-form method (A. Pott, "An improved force
  distribution algorithm for over-constrained cable-driven parallel robots", Computational
  Kinematics 2014): the closed form ``t = t_m + A^+ (f - A t_m)`` (Pott, Bruckmann, Mikelsons
  2009); while a cable leaves its limits (and more than 6 remain free) the one furthest outside
  is held at that limit and the rest solved again, at most ``m - 6`` times.
- ``"closed-form"``: the first pass alone.

Chosen by measurement on IPAnema 3 (``benchmarks/constrained_bench.py``, RESULTS): on 6,559
wrench-feasible poses of a box around its workspace, float32, the QP found tensions within the
limits on all of them, the improved closed form on 75 % (tensions down to -358 N elsewhere) and
the closed form on 61 %, at 61 against 4.6 and 3.6 us per pose on the 2-core CPU (the commanded
lengths of 10,000 samples then take ~0.6 s of a simulate). A pose the QP cannot
hold (outside the feasible set) gets the tensions its dual iterate gives (clipped to the limits).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from cablecal.sim.platform import Platform, attachment_points_m, commanded_pose, mass_properties

__all__ = ["CableTensions", "TENSION_METHODS", "distribute", "structure_matrix_jnp"]
__all__ += ["controller_tensions", "stretched_rest_lengths"]

TENSION_METHODS = ("qp", "improved-closed-form", "closed-form")
QP_ITERATIONS = 24
"""Semismooth Newton steps of the QP's dual."""
HALVINGS = 20
MU_REL = 1e-6
GRAVITY_M_PER_S2 = 9.81


@struct.dataclass
class CableTensions:
    """A fully-constrained layout's tension limits and its controller (``[fully_constrained]``).

    Attributes:
      tension_min_n: (n,) smallest tension each cable may carry (N), > 0.
      tension_max_n: (n,) largest (N).
      payload_kg: () the payload the controller's distribution holds beside the platform (kg).
      lengths: ``"straight"`` (the commanded lengths are the IK's) or ``"tension"``.
      method: the distribution (:data:`TENSION_METHODS`).
      check_grid: grid points per axis of the workspace's wrench-feasibility check.
      margin_n: the check accepts a pose whose tension margin is at least this (N).
    """

    tension_min_n: jax.Array
    tension_max_n: jax.Array
    payload_kg: jax.Array
    lengths: str = struct.field(pytree_node=False, default="straight")
    method: str = struct.field(pytree_node=False, default="qp")
    check_grid: int = struct.field(pytree_node=False, default=5)
    margin_n: float = struct.field(pytree_node=False, default=0.0)


def structure_matrix_jnp(starts_m: jax.Array, points_m: jax.Array, arms_m: jax.Array):
    """(..., 6, m) ``[u_i ; (R b_i) x u_i]`` in JAX (as
    :func:`cablecal.sim.wrench.structure_matrix`)."""
    d = starts_m - points_m
    u = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    return jnp.swapaxes(jnp.concatenate([u, jnp.cross(arms_m, u)], axis=-1), -1, -2)


def _least_norm(a, f, t_ref, free, held):
    """Tensions ``t_ref + D A^T (A D A^T)^-1 (f - A held - A D t_ref)`` (D the free cables)."""
    d = free.astype(a.dtype)
    ad = a * d
    rest = f - a @ (held * (1.0 - d)) - ad @ t_ref
    gram = ad @ a.T
    gram = gram + 1e-12 * jnp.trace(gram) * jnp.eye(6, dtype=a.dtype)
    t = t_ref + ad.T @ jnp.linalg.solve(gram, rest)
    return jnp.where(free, t, held)


def _qp(a, f, t_ref, t_min, t_max, iterations: int):
    """``argmin |t - t_ref|^2`` s.t. ``A t = f``, ``t_min <= t <= t_max``: semismooth Newton on
    the concave dual ``q(lam) = 1/2 |t(lam) - t_ref|^2 - lam . (A t(lam) - f)``,
    ``t(lam) = clip(t_ref + A^T lam)``, ``grad q = f - A t(lam)``, with an Armijo search."""
    eye = jnp.eye(6, dtype=a.dtype)

    def parts(lam):
        y = t_ref + a.T @ lam
        t = jnp.clip(y, t_min, t_max)
        q = 0.5 * jnp.sum((t - t_ref) ** 2) - lam @ (a @ t - f)
        return t, q, f - a @ t, ((y > t_min) & (y < t_max)).astype(a.dtype)

    def step(_, lam):
        _, q, g, free = parts(lam)
        h = (a * free) @ a.T
        h = h + (MU_REL * jnp.trace(a @ a.T) + 1e-12) * eye
        d = jnp.linalg.solve(h, g)
        ss = 0.5 ** jnp.arange(HALVINGS, dtype=a.dtype)
        qs = jax.vmap(lambda s: parts(lam + s * d)[1])(ss)
        ok = qs >= q + 1e-4 * ss * (g @ d)
        s = jnp.where(jnp.any(ok), ss[jnp.argmax(ok)], 0.0)
        return lam + s * d

    lam = jax.lax.fori_loop(0, iterations, step, jnp.zeros(6, a.dtype))
    return parts(lam)[0]


def distribute(
    a: jax.Array, f: jax.Array, t_min: jax.Array, t_max: jax.Array, method: str
) -> tuple[jax.Array, jax.Array]:
    """Tensions for one pose: ``(t (m,) N, within the limits ()) ``; vmap it for a batch.

    Args:
      a: (6, m) structure matrix.
      f: (6,) the wrench the cables must apply.
      t_min, t_max: (m,) limits (N).
      method: one of :data:`TENSION_METHODS` (module docstring).
    """
    m = a.shape[-1]
    t_ref = 0.5 * (t_min + t_max)
    if method == "qp":
        t = _qp(a, f, t_ref, t_min, t_max, QP_ITERATIONS)
        return t, _within(a, f, t, t_min, t_max)
    free = jnp.ones(m, dtype=bool)
    held = jnp.zeros(m, dtype=a.dtype)
    t = _least_norm(a, f, t_ref, free, held)
    passes = max(m - 6, 0) if method == "improved-closed-form" else 0
    for _ in range(passes):
        over = jnp.where(free, jnp.maximum(t_min - t, t - t_max), 0.0)
        worst = jnp.argmax(over)
        hold = over[worst] > 0.0
        held = held.at[worst].set(
            jnp.where(hold, jnp.clip(t[worst], t_min[worst], t_max[worst]), 0.0)
        )
        free = free.at[worst].set(~hold)
        t = _least_norm(a, f, t_ref, free, held)
    return t, _within(a, f, t, t_min, t_max)


def _within(a, f, t, t_min, t_max) -> jax.Array:
    """Whether ``t`` is inside the limits and balances ``f`` (to 1e-6 of the largest limit; 1e-4
    in float32)."""
    tol = (1e-6 if t.dtype == jnp.float64 else 1e-4) * jnp.max(t_max)
    inside = jnp.all((t >= t_min - tol) & (t <= t_max + tol))
    return inside & (jnp.max(jnp.abs(a @ t - f)) <= tol)


def controller_tensions(
    platform: Platform,
    tensions: CableTensions,
    target_m: jax.Array,
    starts_m: jax.Array,
    *,
    rotvec_rad: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """The controller's distribution at commanded targets: ``(t (..., n) N, ok (...,))``.

    Args:
      platform: the nominal platform (attachment points, mass properties, commanded pose).
      tensions: the limits, the controller's payload and method.
      target_m: (..., 3) tool-point targets (m).
      starts_m: (..., n, 3) or (n, 3): where each cable leaves the frame in the controller's
        model (the anchors, or the pulley exits it computes).
      rotvec_rad: (..., 3) commanded orientations (rad); None: the platform's own.
    """
    r, rot = commanded_pose(platform, target_m, rotvec_rad)
    dt = r.dtype
    b = jnp.asarray(platform.attachments_m, dt)
    points = attachment_points_m(r, rot, b)
    arms = points - r[..., None, :]
    a = structure_matrix_jnp(
        jnp.broadcast_to(jnp.asarray(starts_m, dt), points.shape), points, arms
    )
    total, com = mass_properties(platform, jnp.asarray(tensions.payload_kg, dt))
    lift = jnp.asarray(total, dt) * GRAVITY_M_PER_S2
    com_arm = jnp.einsum("...ij,j->...i", rot, jnp.asarray(com, dt))
    force = jnp.broadcast_to(jnp.stack([0.0, 0.0, lift]).astype(dt), r.shape)
    f = jnp.concatenate([force, jnp.cross(com_arm, force)], axis=-1)
    lo = jnp.asarray(tensions.tension_min_n, dt)
    hi = jnp.asarray(tensions.tension_max_n, dt)
    flat_a = a.reshape(-1, *a.shape[-2:])
    flat_f = f.reshape(-1, 6)
    t, ok = jax.vmap(lambda aa, ff: distribute(aa, ff, lo, hi, tensions.method))(flat_a, flat_f)
    return t.reshape(*r.shape[:-1], -1), ok.reshape(r.shape[:-1])


def stretched_rest_lengths(
    lengths_m: jax.Array, tension_n: jax.Array, ea_n: jax.Array
) -> jax.Array:
    """(..., n) unstretched lengths ``l / (1 + t / EA)`` that a cable of axial stiffness EA
    stretches to ``l`` under the tension ``t`` (``k = EA / L`` of the whole rest length)."""
    return lengths_m / (1.0 + tension_n / jnp.asarray(ea_n, lengths_m.dtype))
