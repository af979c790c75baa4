"""Static-equilibrium oracle: where a point mass hangs from elastic, tension-only cables.

The rest position of the attachment point x (robot frame, m, z up) minimises the potential

    E(x) = sum_i 1/2 k_i max(0, len_i(x) - L_i)^2 + m g z

where ``len_i`` is the cable length from anchor (pulley entry point) i to x, ``L_i`` the
unstretched (rest) length paid out by winch i and ``k_i = EA / L_i``. With ``pulley=True`` the
length follows the swivelling-pulley law of :func:`cablecal.sim.robot.pulley_geometry` (arc on the
pulley plus free span); otherwise the cables are straight. E is convex for straight cables and
(for the radii and poses of a cable robot) for the pulley law too, so a damped Newton solve with a
line search on the directional derivative (never on E itself, which loses float32 precision)
converges in about ten iterations.

Everything here is pure JAX, jit-able and vmappable over leading axes via ``jax.vmap``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from cablecal.sim.robot import pulley_geometry

__all__ = [
    "GRAVITY_M_PER_S2",
    "cable_lengths",
    "energy",
    "net_force",
    "newton_step",
    "equilibrium",
]

GRAVITY_M_PER_S2 = 9.81
"""Gravity (m/s^2), the same value MuJoCo uses by default."""


def cable_lengths(
    x_m: jax.Array, anchors_m: jax.Array, *, radius_m: float | jax.Array = 0.0, pulley: bool
) -> jax.Array:
    """(n,) cable lengths from each anchor to the attachment point ``x_m`` (3,) (m)."""
    if pulley:
        return pulley_geometry(anchors_m, x_m[None, :], radius_m)[0]
    return jnp.sqrt(jnp.sum((x_m[None, :] - anchors_m) ** 2, axis=-1))


def energy(
    x_m: jax.Array,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    k_n_per_m: jax.Array,
    mass_kg: jax.Array,
    *,
    radius_m: float | jax.Array = 0.0,
    pulley: bool = False,
) -> jax.Array:
    """Potential energy E(x) (J) of the payload hanging at attachment point ``x_m``.

    Args:
      x_m: (3,) attachment point (m).
      anchors_m: (n, 3) anchors / pulley entry points (m).
      rest_m: (n,) rest lengths L_i (m).
      k_n_per_m: (n,) cable stiffnesses k_i = EA / L_i (N/m).
      mass_kg: () payload mass (kg).
      radius_m: pulley radius (m), used with ``pulley``.
      pulley: use the swivelling-pulley length law instead of straight cables.

    Returns:
      () the energy (J).
    """
    ell = cable_lengths(x_m, anchors_m, radius_m=radius_m, pulley=pulley)
    stretch = jnp.maximum(ell - rest_m, 0.0)
    return 0.5 * jnp.sum(k_n_per_m * stretch**2) + mass_kg * GRAVITY_M_PER_S2 * x_m[2]


def net_force(x_m: jax.Array, *args: jax.Array, **kwargs: object) -> jax.Array:
    """(3,) net force -grad E (N) on the payload at ``x_m``; zero at equilibrium.

    Takes the same arguments as :func:`energy`.
    """
    return -jax.grad(energy)(x_m, *args, **kwargs)


def newton_step(
    x_m: jax.Array,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    k_n_per_m: jax.Array,
    mass_kg: jax.Array,
    *,
    radius_m: float | jax.Array = 0.0,
    pulley: bool = False,
    line_search: int = 8,
    max_step_m: float = 0.25,
) -> jax.Array:
    """One damped Newton step on E from ``x_m`` (the linearised static predictor).

    The step length is the largest of 1, 1/2, ..., 2^-(line_search-1) whose directional
    derivative of E is still <= 0 (so E decreases); the Hessian gets a tiny ridge so that slack
    cables cannot make it singular; steps longer than ``max_step_m`` are shortened to it (a
    payload on slack cables falls at most that far per step).

    Args:
      x_m: (3,) start point (m). Other arguments as in :func:`energy`.
      line_search: number of step lengths tried.
      max_step_m: trust-region radius (m).

    Returns:
      (3,) the new point (m).
    """
    kw = {"radius_m": radius_m, "pulley": pulley}
    args = (anchors_m, rest_m, k_n_per_m, mass_kg)
    grad = jax.grad(energy)
    g = grad(x_m, *args, **kw)
    h = jax.hessian(energy)(x_m, *args, **kw)
    ridge = 1e-6 * jnp.trace(h) / 3.0 + 1e-3
    d = -jnp.linalg.solve(h + ridge * jnp.eye(3, dtype=h.dtype), g)
    d = d * jnp.minimum(1.0, max_step_m / (jnp.linalg.norm(d) + 1e-30))
    ts = 0.5 ** jnp.arange(line_search, dtype=x_m.dtype)
    slopes = jax.vmap(lambda t: jnp.dot(grad(x_m + t * d, *args, **kw), d))(ts)
    ok = slopes <= 0.0
    t = jnp.where(jnp.any(ok), ts[jnp.argmax(ok)], ts[-1])  # none: the shortest step
    return x_m + t * d


@partial(jax.jit, static_argnames=("pulley", "iterations"))
def equilibrium(
    x0_m: jax.Array,
    anchors_m: jax.Array,
    rest_m: jax.Array,
    k_n_per_m: jax.Array,
    mass_kg: jax.Array,
    *,
    radius_m: float | jax.Array = 0.0,
    pulley: bool = False,
    iterations: int = 12,
) -> jax.Array:
    """Static rest position of the attachment point (Newton with a line search).

    Vectorise with ``jax.vmap`` for a batch of worlds.

    Args:
      x0_m: (3,) start point (m), e.g. the commanded attachment point.
      anchors_m: (n, 3) anchors / pulley entry points (m).
      rest_m: (n,) rest lengths (m).
      k_n_per_m: (n,) stiffnesses (N/m).
      mass_kg: () payload mass (kg).
      radius_m: pulley radius (m), used with ``pulley``.
      pulley: use the swivelling-pulley length law.
      iterations: Newton iterations.

    Returns:
      (3,) the attachment point at rest (m).

    Example:
      >>> a = jnp.array([[-4., -1.5, 3], [4, -1.5, 3], [4, 1.5, 3], [-4, 1.5, 3]])
      >>> L = jnp.linalg.norm(a - jnp.array([0., 0, 1]), axis=1)
      >>> x = equilibrium(jnp.array([0., 0, 1]), a, L, 1e5 / L, jnp.float32(10.0))
      >>> bool(x[2] < 1.0)
      True
    """

    def body(x: jax.Array, _: None) -> tuple[jax.Array, None]:
        x = newton_step(x, anchors_m, rest_m, k_n_per_m, mass_kg, radius_m=radius_m, pulley=pulley)
        return x, None

    x, _ = jax.lax.scan(body, x0_m, None, length=iterations)
    return x
