"""Elastic catenary cables (Irvine): end tensions of a sagging cable over a swivelling pulley.

One cable: unstretched length ``L0``, weight ``w`` per unstretched metre (N/m), axial stiffness
``EA`` (N). Its free span runs from the payload end (origin) to the upper end, ``span`` metres
away horizontally and ``rise`` metres higher. ``H`` (N, > 0) is the horizontal tension
(constant along the cable) and ``V`` (N) the vertical tension component at the payload end
(positive: the cable pulls the payload up). Irvine's two equations (Irvine, *Cable Structures*,
1981, eqs. 2.38-2.39 with the origin at the lower end) give the shape in closed form::

    span = H L0 / EA + (H / w) [asinh((V + w L0) / H) - asinh(V / H)]
    rise = (V L0 + w L0^2 / 2) / EA + (H / w) [sqrt(1 + ((V + w L0) / H)^2) - sqrt(1 + (V / H)^2)]

:func:`irvine_span` evaluates them (rearranged so that ``w -> 0`` loses no precision and gives
the straight elastic cable); :func:`catenary_tensions` inverts them by Newton's method in
``(log T, theta)`` (tension and angle at the upper end), started from the straight elastic cable
or, for a slack one, Peyrot's inextensible estimate. A catenary cannot push: a slack cable (chord
shorter than ``L0``) hangs in a deep curve with a small ``H``; a weightless slack cable carries
nothing, as in the straight law. Valid while the payload is not under the pulley (horizontal
distance > 2 r) and slack stays within a few per cent (the robot's range).

Pulleys (``radius_m > 0``) follow :func:`cablecal.sim.robot.pulley_geometry`: the cable comes up
the swivel axis through the entry point, wraps over the pulley in the vertical plane holding the
payload and leaves it tangentially. With sag the exit point is where the *catenary's* tangent
meets the pulley, found in the same Newton solve; the cable on the pulley carries the exit
tension and stretches with it. With ``w = 0`` this is exactly the straight pulley law.

Derivatives come from the implicit function theorem (``jax.custom_jvp``), so Jacobians with
respect to every input are exact and cheap. Pure JAX, jit-able and vmappable; float32 (the
simulator) and float64 (identification). The payload's equilibrium on such cables is in
:mod:`cablecal.sim.catenary_oracle`.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.sim.robot import pulley_geometry

__all__ = [
    "H_FLOOR_N",
    "irvine_span",
    "catenary_tensions",
    "cable_tensions",
    "cable_force",
    "as_floats",
    "horizontal",
]

H_FLOOR_N = 1e-6
"""Smallest horizontal tension the solver returns (N): a weightless slack cable."""

_LOG_FLOOR = float(np.log(np.float32(H_FLOOR_N)))
"""float32 log(H_FLOOR_N), the value jnp.log gives, taken with numpy (no JAX backend starts at
import: the CLI must still be able to set the thread count)."""


def irvine_span(
    h_n: jax.Array, v_n: jax.Array, rest_m: jax.Array, weight_n_per_m: jax.Array, ea_n: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Irvine's closed form: span and rise of an elastic catenary from its end tensions.

    Args:
      h_n: horizontal tension H (N), > 0.
      v_n: vertical tension at the payload (lower) end V (N), positive upwards.
      rest_m: unstretched length L0 (m).
      weight_n_per_m: weight per unstretched metre w (N/m); 0 gives a straight cable.
      ea_n: axial stiffness EA (N).

    Returns:
      ``(span_m, rise_m)``: horizontal distance and height of the upper end above the payload
      end (m).

    Example:
      >>> float(irvine_span(3.0, 4.0, 5.0, 0.0, 1e12)[0])  # straight: 5 m at slope 3:4
      3.0
    """
    a = v_n / h_n
    b = a + weight_n_per_m * rest_m / h_n
    sa = jnp.sqrt(1.0 + a * a)
    sb = jnp.sqrt(1.0 + b * b)
    same = a * b > 0.0
    # asinh(b) - asinh(a) = asinh(d); for same signs d = (b^2 - a^2) / (b sa + a sb) with
    # (H / w)(b^2 - a^2) = L0 (a + b): no division by w, exact as w -> 0.
    den = jnp.where(same, b * sa + a * sb, 1.0)
    d = jnp.where(same, (b - a) * (a + b) / den, b * sa - a * sb)
    small = jnp.abs(d) < 1e-4
    d_safe = jnp.where(small, 1.0, d)
    asinhc = jnp.where(small, 1.0 - d * d / 6.0, jnp.arcsinh(d_safe) / d_safe)
    w_safe = jnp.where(weight_n_per_m == 0.0, 1e-30, weight_n_per_m)
    geo_x = jnp.where(same, rest_m * asinhc * (a + b) / den, h_n / w_safe * jnp.arcsinh(d))
    geo_z = rest_m * (a + b) / (sa + sb)
    span = h_n * rest_m / ea_n + geo_x
    rise = (v_n * rest_m + 0.5 * weight_n_per_m * rest_m**2) / ea_n + geo_z
    return span, rise


# ----------------------------------------------------------------------------- implicit Newton


def _solve2(j: jax.Array, r: jax.Array) -> jax.Array:
    det = j[0, 0] * j[1, 1] - j[0, 1] * j[1, 0]
    det = jnp.where(jnp.abs(det) < 1e-30, 1e-30, det)
    return jnp.stack([j[1, 1] * r[0] - j[0, 1] * r[1], j[0, 0] * r[1] - j[1, 0] * r[0]]) / det


def _clamp(u: jax.Array) -> jax.Array:
    log_t = jnp.clip(u[..., 0], _LOG_FLOOR, 30.0)
    return jnp.stack([log_t, jnp.clip(u[..., 1], 1e-6, jnp.pi - 1e-6)], axis=-1)


def _newton(residual: Callable[..., jax.Array], u: jax.Array, args: tuple, iterations: int):
    """Newton in the unknowns ``(log T, theta)``, steps limited to 2 in log T and 0.5 rad."""

    def body(_: int, u: jax.Array) -> jax.Array:
        du = -_solve2(jax.jacfwd(residual)(u, *args), residual(u, *args))
        du = jnp.stack([jnp.clip(du[0], -2.0, 2.0), jnp.clip(du[1], -0.5, 0.5)])
        return _clamp(u + jnp.where(jnp.all(jnp.isfinite(du)), du, 0.0))

    return jax.lax.fori_loop(0, iterations, body, u)


@partial(jax.custom_jvp, nondiff_argnums=(0, 3))
def _root(residual: Callable[..., jax.Array], u0: jax.Array, args: tuple, iterations: int):
    return _newton(residual, u0, args, iterations)


@_root.defjvp
def _root_jvp(residual, iterations, primals, tangents):
    u0, args = primals
    _, dargs = tangents
    u = _newton(residual, jax.lax.stop_gradient(u0), args, iterations)
    _, dr = jax.jvp(lambda *a: residual(u, *a), args, dargs)
    du = -_solve2(jax.jacfwd(residual)(u, *args), dr)
    return u, jnp.where(u[0] <= _LOG_FLOOR, 0.0, du)  # floored (slack): no sensitivity


# ----------------------------------------------------------------------------- one cable


def as_floats(*xs: jax.Array | float) -> tuple[jax.Array, ...]:
    """The arguments as JAX arrays of their common float dtype."""
    dt = jnp.result_type(*xs, 0.0)
    return tuple(jnp.asarray(x, dt) for x in xs)


def horizontal(anchor_m: jax.Array, point_m: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(rho, drop, e)``: horizontal distance (m), height of the anchor above the point (m) and
    the (2,) horizontal unit vector from the point towards the anchor's vertical axis."""
    dx = anchor_m[0] - point_m[0]
    dy = anchor_m[1] - point_m[1]
    rho = jnp.sqrt(dx * dx + dy * dy + 1e-24)
    return rho, anchor_m[2] - point_m[2], jnp.stack([dx / rho, dy / rho])


def _pulley_residual(u, anchor_m, point_m, rest_m, ea_n, w, radius_m):
    """Closure of the free span for unknowns ``u = (log T, theta)``: the tension where the
    cable leaves the pulley and its exit angle from the horizontal (the cable's direction
    there is (sin theta, -cos theta) in the swivel plane: ``H = T sin``, ``V_exit = T cos``)."""
    t = jnp.exp(u[0])
    sin, cos = jnp.sin(u[1]), jnp.cos(u[1])
    rho, drop, _ = horizontal(anchor_m, point_m)
    free = rest_m - radius_m * (jnp.pi - u[1]) / (1.0 + t / ea_n)
    span, rise = irvine_span(t * sin, t * cos - w * free, free, w, ea_n)
    return jnp.stack([span - (rho - radius_m - radius_m * cos), rise - (drop + radius_m * sin)])


def _guess(anchor_m, point_m, rest_m, ea_n, w, radius_m):
    """Start of the cable solve: the straight elastic cable over the pulley, or Peyrot's
    inextensible-catenary estimate where that has the larger horizontal tension (slack)."""
    ell, exit_m = pulley_geometry(anchor_m, point_m, radius_m)
    rho, drop, _ = horizontal(exit_m.astype(point_m.dtype), point_m)
    d = jnp.sqrt(rho * rho + drop * drop)
    t0 = ea_n * jnp.maximum(ell / rest_m - 1.0, 1e-7)
    hs, vts = t0 * rho / d, t0 * drop / d + 0.5 * w * rest_m
    lam = jnp.sqrt(jnp.maximum(3.0 * ((rest_m**2 - drop**2) / rho**2 - 1.0), 0.04))
    hp = w * rho / (2.0 * lam)
    vtp = 0.5 * w * (drop / jnp.tanh(lam) - rest_m) + w * rest_m
    use_s = hs >= hp
    h0 = jnp.maximum(jnp.where(use_s, hs, hp), H_FLOOR_N)
    vt0 = jnp.where(use_s, vts, vtp)
    return _clamp(jnp.stack([jnp.log(jnp.sqrt(h0 * h0 + vt0 * vt0)), jnp.arctan2(h0, vt0)]))


def _tensions(u, anchor_m, point_m, rest_m, ea_n, w, radius_m):
    """``(H, V)`` at the payload end from the solve's unknowns ``(log T, theta)``."""
    t = jnp.exp(u[0])
    h = t * jnp.sin(u[1])
    free = rest_m - radius_m * (jnp.pi - u[1]) / (1.0 + t / ea_n)
    v = t * jnp.cos(u[1]) - w * free
    # A weightless slack cable has no catenary: it carries nothing (the straight law).
    slack = (w == 0.0) & (pulley_geometry(anchor_m, point_m, radius_m)[0] <= rest_m)
    return jnp.where(slack, 0.0, h), jnp.where(slack, 0.0, v)


def _solve_cable(anchor_m, point_m, rest_m, ea_n, w, radius_m, iterations):
    args = (anchor_m, point_m, rest_m, ea_n, w, radius_m)
    return _root(_pulley_residual, _guess(*args), args, iterations)


@partial(jax.jit, static_argnames=("iterations",))
def cable_tensions(
    anchor_m: jax.Array,
    point_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    weight_n_per_m: jax.Array,
    radius_m: jax.Array | float = 0.0,
    *,
    iterations: int = 20,
) -> tuple[jax.Array, jax.Array]:
    """Tensions of one elastic catenary from its anchor (pulley) to the payload.

    Args:
      anchor_m: (3,) pulley entry point (on the swivel axis), or the anchor when r = 0 (m).
      point_m: (3,) attachment point on the payload (m).
      rest_m: () unstretched length paid out from the entry point (m).
      ea_n: () axial stiffness EA (N).
      weight_n_per_m: () weight per unstretched metre (N/m), >= 0.
      radius_m: () pulley radius (m); 0 for a point anchor.
      iterations: Newton iterations.

    Returns:
      ``(H, V)``: horizontal tension (N) and vertical tension at the payload end (N, up).
    """
    args = as_floats(anchor_m, point_m, rest_m, ea_n, weight_n_per_m, radius_m)
    u = _solve_cable(*args, iterations)
    return _tensions(u, *args)


def catenary_tensions(
    span_m: jax.Array,
    rise_m: jax.Array,
    rest_m: jax.Array,
    weight_n_per_m: jax.Array,
    ea_n: jax.Array,
    *,
    iterations: int = 20,
) -> tuple[jax.Array, jax.Array]:
    """Invert :func:`irvine_span`: end tensions ``(H, V)`` (N) of a span (no pulley).

    Args:
      span_m: horizontal distance between the ends (m), > 0.
      rise_m: height of the upper end above the payload end (m).
      rest_m: unstretched length (m).
      weight_n_per_m: weight per unstretched metre (N/m).
      ea_n: axial stiffness (N).
      iterations: Newton iterations.

    Returns:
      ``(H, V)`` as in :func:`irvine_span`.
    """
    span_m, rise_m = as_floats(span_m, rise_m)
    anchor = jnp.stack([span_m, jnp.zeros_like(span_m), rise_m])
    point = jnp.zeros(3, span_m.dtype)
    return cable_tensions(anchor, point, rest_m, ea_n, weight_n_per_m, 0.0, iterations=iterations)


def cable_force(
    point_m: jax.Array,
    anchor_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    weight_n_per_m: jax.Array,
    radius_m: jax.Array | float = 0.0,
    *,
    iterations: int = 20,
) -> jax.Array:
    """(3,) force (N) one catenary cable exerts on the payload at ``point_m``.

    Arguments as in :func:`cable_tensions`: ``H`` towards the swivel axis, ``V`` upwards.
    """
    h, v = cable_tensions(
        anchor_m, point_m, rest_m, ea_n, weight_n_per_m, radius_m, iterations=iterations
    )
    _, _, e = horizontal(anchor_m, point_m)
    return jnp.stack([h * e[0], h * e[1], v])
