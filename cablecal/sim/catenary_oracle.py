"""Static equilibrium of a payload hanging from elastic catenary cables (the sag oracle).

The rest position of the attachment point balances the catenary cables' forces
(:func:`cablecal.sim.catenary.cable_force`, pulleys included) and the payload's weight. The
system is conservative (the elastic catenary has a potential whose Hessian is the stiffness
``K = -dF/dx``), so :func:`equilibrium` is the straight oracle's damped Newton with a line search
on the directional derivative, started at the straight elastic cables' rest point
(:func:`cablecal.sim.oracle.equilibrium`). Its derivatives with respect to every robot parameter
come from the implicit function theorem (``dx = K^-1 dF``), exact and cheap: the identification's
Jacobians go through here. Pure JAX, jit-able, vmappable, float32 or float64.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from cablecal.sim import oracle
from cablecal.sim.catenary import as_floats, cable_force
from cablecal.sim.oracle import GRAVITY_M_PER_S2

__all__ = ["net_force", "newton_step", "equilibrium", "equilibrium_rest_jacobian", "rest_position"]

_STRAIGHT_START = 10
"""Newton iterations of the straight-cable oracle that starts :func:`equilibrium`."""
STEP_TOL_M = 1e-12
"""The Newton iterations stop once a step moves the point less than this (m, float64): the
point is then converged to rounding (steps shrink quadratically), and a row whose cables are
all taut needs 2-3 iterations instead of the budget."""
STEP_TOL_M_F32 = 1e-7
"""The same in float32 (m)."""
FULL_STEP_M = 1e-10
"""A Newton step no longer than this (m, float64) is taken whole, without the line search. Such
a step comes from a force at its rounding floor (about 1e-11 N against cable forces of hundreds
of newtons), where the line search's test compares rounding noise: on 1,200 rows of a sagging
robot, half the rows failed it on every trial from the fourth iteration on, and the batch ran
all 8 trials (8 force-and-stiffness evaluations) per iteration while one row did. float32 (the
settle's predictor) keeps the line search throughout, so the simulated data stay as they were."""


def _forces(x_m: jax.Array, params: tuple[jax.Array, ...], iterations: int) -> jax.Array:
    anchors, rest, ea, w, mass, r = params
    f = jax.vmap(lambda a, L, k: cable_force(x_m, a, L, k, w, r, iterations=iterations))(
        anchors, rest, ea
    )
    g = jnp.zeros(3, x_m.dtype).at[2].set(mass * GRAVITY_M_PER_S2)
    return jnp.sum(f, axis=0) - g


def net_force(
    x_m: jax.Array,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    weight_n_per_m: jax.Array,
    mass_kg: jax.Array,
    radius_m: jax.Array | float = 0.0,
    *,
    iterations: int = 20,
) -> jax.Array:
    """(3,) net force (N) on the payload at attachment point ``x_m``: cables plus weight.

    Args:
      x_m: (3,) attachment point (m).
      anchors_m: (n, 3) pulley entry points (m).
      rest_m: (n,) unstretched lengths (m).
      ea_n: () or (n,) axial stiffness (N).
      weight_n_per_m: () cable weight per unstretched metre (N/m).
      mass_kg: () payload mass (kg).
      radius_m: () pulley radius (m).
      iterations: Newton iterations of each cable.

    Returns:
      (3,) the force (N); zero at equilibrium.
    """
    return _forces(
        *_params(x_m, anchors_m, rest_m, ea_n, weight_n_per_m, mass_kg, radius_m), iterations
    )


def _params(x_m, anchors_m, rest_m, ea_n, weight_n_per_m, mass_kg, radius_m):
    x, a, rest, ea, w, m, r = as_floats(
        x_m, anchors_m, rest_m, ea_n, weight_n_per_m, mass_kg, radius_m
    )
    return x, (a, rest, jnp.broadcast_to(ea, rest.shape), w, m, r)


def _stiffness(x_m: jax.Array, params: tuple, iterations: int) -> tuple[jax.Array, jax.Array]:
    """``(F, K)``: net force (3,) and stiffness ``K = -dF/dx`` (3, 3, symmetrised)."""

    def force(x: jax.Array) -> tuple[jax.Array, jax.Array]:
        f = _forces(x, params, iterations)
        return f, f

    k, f = jax.jacfwd(force, has_aux=True)(x_m)
    return f, -0.5 * (k + k.T)


def newton_step(
    x_m: jax.Array,
    params: tuple[jax.Array, ...],
    *,
    iterations: int = 8,
    line_search: int = 8,
    max_step_m: float = 0.25,
    state: tuple[jax.Array, jax.Array] | None = None,
    full_step_m: float = 0.0,
) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """One damped Newton step towards force balance (the catenary static predictor).

    The stiffness ``K = -dF/dx`` (the potential's Hessian) gets a tiny ridge; the step is the
    largest of 1, 1/2, ... (tried in turn) at which the potential's directional derivative
    ``-F(x + t d) . d`` has not climbed above half its size at the start (``F(x) . d``): no
    overshoot past the minimum along ``d``, and full steps near the solution (where it is ~0).
    Steps are at most ``max_step_m`` long; a step no longer than ``full_step_m`` (every
    component, m) is taken whole. Each trial point's force comes with its stiffness, so the
    accepted one starts the next step.

    Args:
      x_m: (3,) start point (m).
      params: ``(anchors_m, rest_m, ea_n (n,), weight_n_per_m, mass_kg, radius_m)`` arrays of
        one dtype.
      iterations: Newton iterations of each cable.
      line_search: most step lengths tried.
      max_step_m: trust-region radius (m).
      state: ``(F, K)`` at ``x_m`` from the previous step (None: computed here).
      full_step_m: steps up to this long skip the line search (0: none does; a zero step
        passes the test anyway).

    Returns:
      ``(x, (F, K))``: the new point (m) with its force and stiffness.
    """
    f, k = _stiffness(x_m, params, iterations) if state is None else state
    ridge = 1e-6 * jnp.trace(k) / 3.0 + 1e-3
    d = jnp.linalg.solve(k + ridge * jnp.eye(3, dtype=k.dtype), f)
    d = d * jnp.minimum(1.0, max_step_m / (jnp.linalg.norm(d) + 1e-30))
    descent = jnp.dot(f, d)  # = -(directional derivative of the potential) at t = 0, >= 0
    whole = jnp.max(jnp.abs(d)) <= full_step_m  # at the rounding floor: no test to make

    def cond(c: tuple) -> jax.Array:
        return (~c[0]) & (c[4] < line_search)

    def body(c: tuple) -> tuple:
        t = 0.5 * c[3]  # 1, 1/2, 1/4, ...: one traced copy of the force and stiffness
        ft, kt = _stiffness(x_m + t * d, params, iterations)
        return (-jnp.dot(ft, d) <= 0.5 * descent) | whole, ft, kt, t, c[4] + 1

    two = jnp.full((), 2.0, x_m.dtype)
    init = (jnp.zeros((), bool), f, k, two, jnp.int32(0))
    _, ft, kt, t, _ = jax.lax.while_loop(cond, body, init)
    return x_m + t * d, (ft, kt)


def _solve_x(x0, params, iterations, cable_iterations):
    anchors, rest, ea, _, mass, r = params
    # Start at the straight elastic cables' rest point (cheap; within the sag of the answer).
    x0 = oracle.equilibrium(
        x0, anchors, rest, ea / rest, mass, radius_m=r, pulley=True, iterations=_STRAIGHT_START
    )
    # A zero first step (F = 0, K = I) only evaluates F and K at the start: one traced copy.
    state = (jnp.zeros(3, x0.dtype), jnp.eye(3, dtype=x0.dtype))

    f64 = x0.dtype == jnp.float64
    tol, full_step_m = (STEP_TOL_M, FULL_STEP_M) if f64 else (STEP_TOL_M_F32, 0.0)

    def going(c: tuple) -> jax.Array:  # the first step only evaluates the start
        return (c[0] <= iterations) & ((c[0] < 2) | (c[3] > tol))

    def body(c: tuple) -> tuple:
        k, x, st, _ = c
        xn, st = newton_step(
            x, params, iterations=cable_iterations, state=st, full_step_m=full_step_m
        )
        return k + 1, xn, st, jnp.max(jnp.abs(xn - x))

    start = (jnp.int32(0), x0, state, jnp.asarray(jnp.inf, x0.dtype))
    return jax.lax.while_loop(going, body, start)[1]


@partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def _equilibrium(x0, params, iterations, cable_iterations):
    return _solve_x(x0, params, iterations, cable_iterations)


@_equilibrium.defjvp
def _equilibrium_jvp(iterations, cable_iterations, primals, tangents):
    x0, params = primals
    _, dparams = tangents
    x = _solve_x(jax.lax.stop_gradient(x0), params, iterations, cable_iterations)

    def force(xx: jax.Array, p: tuple) -> jax.Array:
        return _forces(xx, p, cable_iterations)

    _, df = jax.jvp(lambda p: force(x, p), (params,), (dparams,))
    k = -jax.jacfwd(force)(x, params)
    return x, jnp.linalg.solve(k, df)


@partial(jax.jit, static_argnames=("iterations", "cable_iterations"))
def equilibrium(
    x0_m: jax.Array,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    weight_n_per_m: jax.Array,
    mass_kg: jax.Array,
    radius_m: jax.Array | float = 0.0,
    *,
    iterations: int = 8,
    cable_iterations: int = 8,
) -> jax.Array:
    """Static rest position of the attachment point hanging from elastic catenaries.

    Differentiable in every argument but ``x0_m`` (implicit function theorem); vectorise with
    ``jax.vmap``.

    Args:
      x0_m: (3,) start point (m), e.g. the commanded attachment point.
      anchors_m: (n, 3) pulley entry points (m).
      rest_m: (n,) unstretched cable lengths paid out (m).
      ea_n: () or (n,) axial stiffness EA (N).
      weight_n_per_m: () cable weight per unstretched metre (N/m).
      mass_kg: () payload mass (kg).
      radius_m: () pulley radius (m); 0 for point anchors.
      iterations: most Newton iterations on the payload position, after a start at the
        straight elastic cables' rest point (:func:`cablecal.sim.oracle.equilibrium`); they
        stop once a step is below :data:`STEP_TOL_M` (float32: :data:`STEP_TOL_M_F32`).
      cable_iterations: Newton iterations of each cable's tensions (from the straight cable).

    Returns:
      (3,) the attachment point at rest (m).
    """
    x0, params = _params(x0_m, anchors_m, rest_m, ea_n, weight_n_per_m, mass_kg, radius_m)
    return _equilibrium(x0, params, iterations, cable_iterations)


def rest_position(
    x0_m: jax.Array,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    weight_n_per_m: jax.Array,
    mass_kg: jax.Array,
    radius_m: jax.Array | float,
    *,
    iterations: int | jax.Array,
    cable_iterations: int = 8,
) -> jax.Array:
    """:func:`equilibrium`'s value (not differentiable) with a step budget that may be traced:
    one compiled program serves every ``iterations``. Same arguments as :func:`equilibrium`.

    Returns:
      (3,) the attachment point at rest (m).
    """
    x0, params = _params(x0_m, anchors_m, rest_m, ea_n, weight_n_per_m, mass_kg, radius_m)
    return _solve_x(x0, params, iterations, cable_iterations)


def equilibrium_rest_jacobian(
    x0_m: jax.Array,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    weight_n_per_m: jax.Array,
    mass_kg: jax.Array,
    radius_m: jax.Array | float = 0.0,
    *,
    iterations: int = 8,
    cable_iterations: int = 8,
) -> tuple[jax.Array, jax.Array]:
    """:func:`equilibrium` and its derivative with respect to the unstretched lengths.

    The implicit function theorem written out (``dx/drest = K^-1 dF/drest`` at the rest point),
    what ``jax.jacfwd`` of :func:`equilibrium` in ``rest_m`` computes through its custom JVP,
    at a fraction of the tracing: a command inversion traced 4.0 s through ``jacfwd`` of the
    solver. Same arguments as :func:`equilibrium`.

    Returns:
      ``(x, dx_drest)``: the rest point (3,) (m) and its (3, n) derivative.
    """
    x0, params = _params(x0_m, anchors_m, rest_m, ea_n, weight_n_per_m, mass_kg, radius_m)
    x = _solve_x(jax.lax.stop_gradient(x0), params, iterations, cable_iterations)
    a, rest, ea, w, m, r = params

    def force(xx: jax.Array, rr: jax.Array) -> jax.Array:
        return _forces(xx, (a, rr, ea, w, m, r), cable_iterations)

    df_dx, df_drest = jax.jacfwd(force, argnums=(0, 1))(x, rest)
    return x, jnp.linalg.solve(-df_dx, df_drest)
