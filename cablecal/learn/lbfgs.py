"""L-BFGS with a fixed-cost line search, for many small networks trained at once under ``vmap``.

optax's L-BFGS line searches are ``while_loop``s: under ``vmap`` a batched ``while_loop`` runs
until its slowest member is done, and its two-loop recursion gathers one memory slot per network
per pair. With 80 networks (20 CV folds x 4 L2 strengths) that made an iteration about 4x
costlier per network than with 8. Here every iteration costs the same for every network:

1. direction ``d = -H g`` by the compact L-BFGS form (Byrd, Nocedal and Schnabel 1994): two
   (MEMORY, P) x (P,) products, a (MEMORY, MEMORY) triangular solve and two products back; the
   small matrices ``S^T Y`` and ``Y^T Y`` are kept up to date one row and column per iteration.
   Without curvature pairs (start, or after a failed step) ``d`` is ``-g`` scaled to an
   inf-norm of ``FIRST_STEP``;
2. the objective at ``len(TRIAL_STEPS)`` step sizes at once (forward passes only); the largest
   step meeting the Armijo condition is taken, else the best trial if it lowers the objective,
   else none (and the memory is cleared);
3. one value-and-gradient at the new point; the pair ``(s, y)`` is kept when ``s . y > 0``.

The pair of iteration ``k`` goes to slot ``k % MEMORY`` whether it is kept or not (``rho = 0``
marks a rejected or empty slot, which the compact form then ignores exactly), so the slot index
is the same for every network under ``vmap`` and the memory is updated in place.

Pure functions of flat parameter vectors ``(P,)``; :func:`init` and :func:`step` are ``vmap``-
and ``lax.scan``-able.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "MEMORY",
    "TRIAL_STEPS",
    "LbfgsState",
    "armijo_ok",
    "choose",
    "finish",
    "init",
    "prepare",
    "step",
    "step_group",
    "update",
]

MEMORY = 10
"""Curvature pairs kept (``init``'s ``memory``, ``LoopSpec.memory``). Measured with the accuracy
ledger (benchmarks/RESULTS.md): 10 pairs instead of 5 took the 1,200-row fit of the ledger's wide
robot from 0.052 to 0.050 mm, the paper's real 33 kg (711 rows, 3 splits) from 0.979 to 0.960
mm and 10 rows of the default robot from 5.64 to 5.28 mm; the better 17 kg source model moved
the real 17 -> 33 kg warm start at 20 rows from 1.555 to 1.42 mm."""
TRIAL_STEPS = (1.0, 0.4, 0.1, 0.01)
"""Step sizes along the direction tried at every iteration (the largest Armijo step wins)."""
ARMIJO_C1 = 1e-4
FIRST_STEP = 1e-2
"""Inf-norm of a steepest-descent step (standardised parameter units)."""


class LbfgsState(NamedTuple):
    """State of one network's L-BFGS.

    Attributes:
      value: objective at the current point.  grad: (P,) its gradient.
      s: (MEMORY, P) parameter steps.  y: (MEMORY, P) gradient changes (zero where invalid).
      sy: (MEMORY, MEMORY) ``s_i . y_j``.  yy: (MEMORY, MEMORY) ``y_i . y_j`` (slot order).
      valid: (MEMORY,) 1 for a kept pair, 0 for an empty or rejected slot.
      gamma: initial inverse-Hessian scale ``s.y / y.y`` of the newest kept pair (0: none).
    """

    value: jax.Array
    grad: jax.Array
    s: jax.Array
    y: jax.Array
    sy: jax.Array
    yy: jax.Array
    valid: jax.Array
    gamma: jax.Array


def init(fun: Callable[[jax.Array], jax.Array], p: jax.Array, memory: int = MEMORY) -> LbfgsState:
    """State at the starting point ``p`` (P,): value, gradient and an empty memory of
    ``memory`` curvature pairs (every later step keeps that size)."""
    v, g = jax.value_and_grad(fun)(p)
    z = jnp.zeros((memory, p.shape[0]), p.dtype)
    zz = jnp.zeros((memory, memory), p.dtype)
    return LbfgsState(v, g, z, z, zz, zz, jnp.zeros((memory,), p.dtype), jnp.zeros((), p.dtype))


def _steepest(g: jax.Array) -> jax.Array:
    return -g * (FIRST_STEP / jnp.maximum(jnp.max(jnp.abs(g)), 1e-30))


def _solve_upper(r: jax.Array, b: jax.Array, *, transpose: bool = False) -> jax.Array:
    """``r^{-1} b`` (or ``r^{-T} b``) for the small upper-triangular ``r`` by substitution.

    Unrolled element operations: under ``vmap`` a LAPACK ``trsm`` is a batched custom call,
    slower for MEMORY x MEMORY systems and a source of XLA:CPU thread-pool stalls when several
    programs run at once.
    """
    k = r.shape[0]
    x: list[jax.Array | None] = [None] * k
    order = range(k) if transpose else reversed(range(k))
    for i in order:
        done = [j for j in range(k) if x[j] is not None]
        acc = b[i]
        for j in done:
            acc = acc - (r[j, i] if transpose else r[i, j]) * x[j]
        x[i] = acc / r[i, i]
    return jnp.stack(x)


def _direction(st: LbfgsState, k: jax.Array) -> jax.Array:
    """``-H g``: ``H = gamma I + [S, gamma Y] W [S, gamma Y]^T``, pairs oldest to newest."""
    mem = st.valid.shape[0]
    order = (k + jnp.arange(mem)) % mem  # slot k is the oldest (next to be overwritten)
    v = st.valid[order]
    sg, yg = (st.s @ st.grad)[order], (st.y @ st.grad)[order]
    sy = st.sy[order][:, order]
    yy = st.yy[order][:, order]
    r = jnp.triu(sy) * (v[:, None] * v[None, :]) + jnp.diag(1.0 - v)
    d = jnp.diag(sy) * v
    gamma = st.gamma
    r_sg = _solve_upper(r, sg * v)
    p = _solve_upper(r, d * r_sg + gamma * (yy @ r_sg) - gamma * yg, transpose=True)
    q = -r_sg
    inv = jnp.argsort(order)
    hg = gamma * st.grad + (p * v)[inv] @ st.s + gamma * ((q * v)[inv] @ st.y)
    return jnp.where(gamma > 0, -hg, _steepest(st.grad))


def prepare(st: LbfgsState, k: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(direction, slope): the L-BFGS direction at the current point (steepest descent when it
    is not a descent direction) and the directional derivative ``g . d``."""
    d = _direction(st, k)
    slope = jnp.dot(st.grad, d)
    descent = slope < 0
    d = jnp.where(descent, d, _steepest(st.grad))
    slope = jnp.where(descent, slope, jnp.dot(st.grad, d))
    return d, slope


def armijo_ok(st: LbfgsState, slope: jax.Array, value: jax.Array, t) -> jax.Array:
    """Whether the objective ``value`` at step ``t`` (scalars, or matching arrays of trial
    values and steps) meets the Armijo condition."""
    return jnp.isfinite(value) & (value <= st.value + ARMIJO_C1 * t * slope)


def choose(st: LbfgsState, slope: jax.Array, vals: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(step size, moved) chosen from the trial values ``vals`` (one per ``TRIAL_STEPS``;
    ``inf`` for a trial not evaluated): the largest Armijo step, else the best trial if it
    lowers the objective, else no step (``moved`` false, step 0)."""
    ts = jnp.asarray(TRIAL_STEPS, vals.dtype)
    vals = jnp.where(jnp.isfinite(vals), vals, jnp.inf)
    armijo = armijo_ok(st, slope, vals, ts)
    i_best = jnp.argmin(vals)
    ok_arm = jnp.any(armijo)
    i = jnp.where(ok_arm, jnp.argmax(armijo), i_best)
    moved = ok_arm | (vals[i_best] < st.value)
    return jnp.where(moved, ts[i], 0.0), moved


def update(
    p: jax.Array,
    st: LbfgsState,
    k: jax.Array,
    d: jax.Array,
    t: jax.Array,
    moved: jax.Array,
    new: tuple[jax.Array, jax.Array],
) -> tuple[jax.Array, LbfgsState]:
    """Take the step ``t`` along ``d`` (from :func:`choose`) and update the memory with the
    value and gradient ``new`` at the new point."""
    p_new = p + t * d
    v_new, g_new = new
    s_k, y_k = t * d, g_new - st.grad
    sy_k, yy_k = jnp.dot(s_k, y_k), jnp.dot(y_k, y_k)
    keep = moved & (sy_k > 1e-10 * jnp.maximum(yy_k, 1e-30))
    keepf = keep.astype(p.dtype)
    s_k, y_k = s_k * keepf, y_k * keepf
    slot = k % st.valid.shape[0]
    s = jax.lax.dynamic_update_index_in_dim(st.s, s_k, slot, 0)
    y = jax.lax.dynamic_update_index_in_dim(st.y, y_k, slot, 0)
    row_sy = s @ y_k  # s_i . y_new  (column ``slot``)
    col_sy = y @ s_k  # s_new . y_j  (row ``slot``)
    row_yy = y @ y_k
    sy = st.sy.at[:, slot].set(row_sy).at[slot, :].set(col_sy)
    yy = st.yy.at[:, slot].set(row_yy).at[slot, :].set(row_yy)
    valid = st.valid.at[slot].set(keepf)
    movedf = moved.astype(p.dtype)  # a failed step clears the memory
    valid = valid * movedf
    gamma = jnp.where(keep, sy_k / jnp.maximum(yy_k, 1e-30), st.gamma * movedf)
    return p_new, LbfgsState(v_new, g_new, s, y, sy, yy, valid, gamma)


def finish(
    fun: Callable[[jax.Array], jax.Array],
    p: jax.Array,
    st: LbfgsState,
    k: jax.Array,
    d: jax.Array,
    slope: jax.Array,
    vals: jax.Array,
) -> tuple[jax.Array, LbfgsState]:
    """Take the step chosen from the trial values ``vals`` and update the memory: the second
    half of :func:`step` (:func:`choose`, a value-and-gradient, :func:`update`)."""
    t, moved = choose(st, slope, vals)
    return update(p, st, k, d, t, moved, jax.value_and_grad(fun)(p + t * d))


def step(
    fun: Callable[[jax.Array], jax.Array], p: jax.Array, st: LbfgsState, k: jax.Array
) -> tuple[jax.Array, LbfgsState]:
    """One iteration (see module docstring).

    Args:
      fun: objective of flat parameters (P,) -> scalar.
      p: (P,) current parameters.  st: the state at ``p``.
      k: iteration index (int32), the same for every network under ``vmap`` (do not batch it).

    Returns:
      ``(p_new, state_new)``.
    """
    d, slope = prepare(st, k)
    ts = jnp.asarray(TRIAL_STEPS, p.dtype)
    vals = jax.vmap(lambda t: fun(p + t * d))(ts)
    return finish(fun, p, st, k, d, slope, vals)


def step_group(
    fun: Callable[..., jax.Array],
    p: jax.Array,
    st: LbfgsState,
    k: jax.Array,
    data: tuple[jax.Array, ...],
) -> tuple[jax.Array, LbfgsState]:
    """One iteration of G networks at once, the same result as ``vmap(step)``, cheaper.

    The largest trial step wins whenever it meets the Armijo condition, so the group first
    takes the value *and gradient* at the full step; when every network's full step meets it
    (most iterations after the first few), that is the whole iteration: one value-and-gradient
    per network. Otherwise the shorter trials are evaluated (for the whole group) and the
    chosen point's value and gradient computed as in :func:`step`. Only that choice is a
    branch; the memory update follows it (a branch that returned the (G, MEMORY, P) memory
    made XLA copy it every iteration).

    Args:
      fun: ``fun(q, *data_i)`` the objective of one network.
      p: (G, P) parameters.  st: (G, ...) their states.  k: iteration index (not batched).
      data: per-network arguments of ``fun``, each with a leading G axis.
    """
    d, slope = jax.vmap(prepare, in_axes=(0, None))(st, k)
    t0, rest = TRIAL_STEPS[0], jnp.asarray(TRIAL_STEPS[1:], p.dtype)
    v0, g0 = jax.vmap(lambda q, dd, *a: jax.value_and_grad(fun)(q + t0 * dd, *a))(p, d, *data)
    all_ok = jnp.all(jax.vmap(armijo_ok, in_axes=(0, 0, 0, None))(st, slope, v0, t0))
    skipped = jnp.full((p.shape[0], len(TRIAL_STEPS) - 1), jnp.inf, p.dtype)
    pick = jax.vmap(choose)

    def full_steps(_):
        return jnp.concatenate([v0[:, None], skipped], axis=1), v0, g0

    def shorter(_):
        one = lambda q, dd, *a: jax.vmap(lambda t: fun(q + t * dd, *a))(rest)  # noqa: E731
        vals = jnp.concatenate([v0[:, None], jax.vmap(one)(p, d, *data)], 1)
        t, _ = pick(st, slope, vals)
        at = lambda q, dd, tt, *a: jax.value_and_grad(fun)(q + tt * dd, *a)  # noqa: E731
        return (vals, *jax.vmap(at)(p, d, t, *data))

    vals, v_new, g_new = jax.lax.cond(all_ok, full_steps, shorter, None)
    t, moved = pick(st, slope, vals)
    return jax.vmap(update, in_axes=(0, 0, None, 0, 0, 0, 0))(p, st, k, d, t, moved, (v_new, g_new))
