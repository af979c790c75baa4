"""The float32 static predictor of the platform settle: Newton steps of the 6-DOF energy.

The settle (:func:`cablecal.sim.platform_settle.platform_worlds`) starts every world at this
predictor's pose; :func:`plan_for` picks the schedule by the batch size (a static shape):

- **small** (batches under :data:`FAST_FROM` worlds, the CPU's chunks of up to 2,048): the
  oracle's eigen-lifted step (a forward-mode 6x6 stiffness, a batched ``eigh`` whose
  eigenvalues are lifted to their absolute value, a 6-point line search): from 6 cables 8
  steps with the acceptance below (:data:`SMALL_PLANS`), below 6 cables 16 with the oracle's
  own (:func:`predict_pose`, :data:`PREDICTOR_ITERATIONS`; its CPU results to the byte).
- **fast** (batches from :data:`FAST_FROM` worlds, the GPU's): :func:`fast_plan`'s Newton
  steps whose 6x6 solve is an unrolled, Jacobi-scaled LDL^T with each pivot lifted to its
  absolute value (at least a ridge: the step descends where the stiffness is not positive
  definite, as the eigen-lift's) - plain elementwise arithmetic, no batched LAPACK call (the
  GPU's batched ``eigh`` was half the predictor's time) - and, for a platform on 6 or more
  cables, a 2-point line search in place of 6 and 8 steps with the acceptance below (16 with
  the oracle's acceptance below 6 cables).

The line search's acceptance (:attr:`PredictorPlan.accept`): the oracle's rule (the largest of
1, 1/2, ... whose directional derivative is still <= 0) refuses a full Newton step that passes
the minimum along the step by a third-order amount, so near rest 1/2 is taken and the error
only halves a step; accepting a slope of up to half the start's magnitude keeps Newton's
quadratic convergence (1,024 worlds on the CPU: `cogiro` at its float32 floor after 8 steps,
not 16; `benchmarks/RESULTS.md`). A 4-cable platform reaches the floor of its soft rotations
sooner too, but a noisier one (the full step taken at rest damps float32 rounding less), and
on the GPU its stragglers then cost more than the steps saved: it keeps the oracle's rule.

The rest pose is the same stable minimum either way (the settle's MJX steps finish it); what
changes is how close the start is and so how many MJX steps the settle then runs. Chord steps
(the last factorisation reused, one generalised force a step) reach the same float32 floor on
the CPU but a noisier one: on the GPU the settle then ran 26-29 MJX steps, not 10.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from cablecal.rotation import exp_rotvec
from cablecal.sim.platform_oracle import (
    MAX_STEP_M,
    MAX_STEP_RAD,
    PlatformStatics,
    generalized_force,
    newton_step,
    stiffness,
)

__all__ = ["PREDICTOR_ITERATIONS", "FAST_FROM", "PredictorPlan", "FAST_PLANS", "SMALL_PLANS"]
__all__ += ["fast_plan", "plan_for"]
__all__ += ["ldl_factor", "ldl_solve", "eigen_solve", "predict_pose", "predict_pose_fast"]

PREDICTOR_ITERATIONS = 16
"""Newton steps of the eigen schedule: 8 left some worlds 0.2-0.3 mm / 0.6 mrad from rest
(512 worlds), 16 within 3 um / 10 urad, and the settle then needs 10-60 steps, not 260."""
FAST_FROM = 4096
"""Batches of at least this many worlds use the fast schedule (the straggler rounds' bound,
:data:`cablecal.sim.platform_rounds.ROUNDS_FROM`)."""
PIVOT_FLOOR = 1e-6
"""Least pivot of the Jacobi-scaled LDL^T (its diagonal is 1): the eigen-lift's ridge."""


@dataclasses.dataclass(frozen=True)
class PredictorPlan:
    """The fast schedule: ``steps`` LDL^T Newton steps, each with a line search of
    ``line_search`` points (1, 1/2, ...; the smallest is the fallback where none descends); the
    last ``tail`` of them only for the ``tail_fraction`` of the worlds whose previous step moved
    them most (the others are at rest to float32 rounding by then). ``accept``: a step length is
    taken where E's directional derivative is at most ``accept`` times its magnitude at 0 (0:
    the oracle's rule, <= 0); ``solve``: ``"ldl"`` (:func:`ldl_solve`) or ``"eigen"``
    (:func:`eigen_solve`)."""

    steps: int = 16
    line_search: int = 2
    tail: int = 0
    tail_fraction: float = 0.125
    accept: float = 0.0
    solve: str = "ldl"


FAST_PLANS = {
    "taut": PredictorPlan(steps=8, line_search=2, accept=0.5),
    "underactuated": PredictorPlan(steps=16, line_search=6),
}
"""The schedules of batches from :data:`FAST_FROM` worlds (:func:`fast_plan`;
``benchmarks/RESULTS.md``, "The platform settle on one GPU")."""


SMALL_PLANS = {"taut": PredictorPlan(steps=8, line_search=6, accept=0.5, solve="eigen")}
"""The schedules of batches under :data:`FAST_FROM` worlds (the CPU's chunks); a kind left out
(``underactuated``: 10 steps of the new acceptance took as much CPU, 2.63 against 2.23 s a
2,048-world chunk) runs the eigen schedule of :func:`predict_pose`, :data:`PREDICTOR_ITERATIONS`
steps, its program and bytes of before."""


def plan_for(n_cables: int, worlds: int) -> PredictorPlan | None:
    """The predictor of a batch of ``worlds`` platforms on ``n_cables``: :func:`fast_plan`
    from :data:`FAST_FROM` worlds, else :data:`SMALL_PLANS`'s (None: :func:`predict_pose`)."""
    if worlds >= FAST_FROM:
        return fast_plan(n_cables)
    return SMALL_PLANS.get("taut" if n_cables >= 6 else "underactuated")


def fast_plan(n_cables: int) -> PredictorPlan:
    """The fast schedule of a platform on ``n_cables``: ``taut`` from 6 cables (a stiffness
    positive definite near rest: Newton converges in a few steps), ``underactuated`` below
    (rotations held by gravity, far softer than the cables, from tilts of up to 0.7 rad)."""
    return FAST_PLANS["taut" if n_cables >= 6 else "underactuated"]


def ldl_factor(k: jax.Array, floor: float = PIVOT_FLOOR) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(scale (n,), L (n, n) unit lower, pivots (n,))`` of the symmetric ``k`` (n, n):
    ``S k S = L diag(pivots) L^T`` with ``S = diag(scale)``, ``scale = 1 / sqrt(|k_ii|)``, each
    pivot lifted to ``max(|pivot|, floor)`` (so the factors are positive definite, and equal to
    ``S k S``'s where that is positive definite with pivots above ``floor``). Unrolled: n is 6."""
    n = k.shape[-1]
    scale = 1.0 / jnp.sqrt(jnp.maximum(jnp.abs(jnp.diag(k)), 1e-30))
    a = k * scale[:, None] * scale[None, :]
    low = [[jnp.zeros((), k.dtype)] * n for _ in range(n)]
    piv = []
    for j in range(n):
        dj = a[j, j] - sum((low[j][m] ** 2 * piv[m] for m in range(j)), jnp.zeros((), k.dtype))
        dj = jnp.maximum(jnp.abs(dj), floor)
        piv.append(dj)
        for i in range(j + 1, n):
            acc = sum((low[i][m] * low[j][m] * piv[m] for m in range(j)), jnp.zeros((), k.dtype))
            low[i][j] = (a[i, j] - acc) / dj
    eye = jnp.eye(n, dtype=k.dtype)
    lower = jnp.stack([jnp.stack(row) for row in low]) + eye
    return scale, lower, jnp.stack(piv)


def ldl_solve(factors: tuple[jax.Array, jax.Array, jax.Array], q: jax.Array) -> jax.Array:
    """``x`` with ``k x = q`` for the factors of :func:`ldl_factor` (unrolled substitutions)."""
    scale, lower, piv = factors
    n = q.shape[-1]
    b = q * scale
    y: list[jax.Array] = []
    for i in range(n):
        y.append(b[i] - sum((lower[i, m] * y[m] for m in range(i)), jnp.zeros((), q.dtype)))
    z = [y[i] / piv[i] for i in range(n)]
    x: list[jax.Array] = [jnp.zeros((), q.dtype)] * n
    for i in reversed(range(n)):
        x[i] = z[i] - sum((lower[m, i] * x[m] for m in range(i + 1, n)), jnp.zeros((), q.dtype))
    return jnp.stack(x) * scale


def _trust(d: jax.Array) -> jax.Array:
    """``d`` shortened to the oracle's trust region (:data:`MAX_STEP_M`, :data:`MAX_STEP_RAD`)."""
    scale = jnp.minimum(
        1.0,
        jnp.minimum(
            MAX_STEP_M / (jnp.linalg.norm(d[:3]) + 1e-30),
            MAX_STEP_RAD / (jnp.linalg.norm(d[3:]) + 1e-30),
        ),
    )
    return d * scale


def _line_step(r, rot, s: PlatformStatics, d: jax.Array, bound, points: int, pulley: bool):
    """The pose at the largest of 1, 1/2, ... (``points`` of them) whose directional derivative
    of E along ``d`` is still <= ``bound`` (the smallest if none; 1 untested where ``points``
    is 1)."""
    if points > 1:
        ts = 0.5 ** jnp.arange(points, dtype=r.dtype)

        def slope(t: jax.Array) -> jax.Array:  # dE/dt along the step = -Q . d
            return -jnp.dot(generalized_force(r + t * d[:3], t * d[3:], rot, s, pulley=pulley), d)

        ok = jax.vmap(slope)(ts) <= bound
        d = d * jnp.where(jnp.any(ok), ts[jnp.argmax(ok)], ts[-1])
    return r + d[:3], exp_rotvec(d[3:]) @ rot


def eigen_solve(k: jax.Array, q: jax.Array) -> jax.Array:
    """``x`` with ``|k| x = q``: the oracle's eigen-lifted solve (each eigenvalue of the
    symmetric ``k`` lifted to its absolute value, at least a ridge; a batched ``eigh``)."""
    lam, vec = jnp.linalg.eigh(k)
    lam = jnp.maximum(jnp.abs(lam), 1e-9 * jnp.max(jnp.abs(lam)) + 1e-6)
    return vec @ ((vec.T @ q) / lam)


def _full_step(r: jax.Array, rot: jax.Array, s: PlatformStatics, plan: PredictorPlan, pulley):
    """One Newton step of ``plan`` (its solve, line search and acceptance); returns ``(r, rot)``.

    The acceptance: a step length ``t`` is taken where E's directional derivative there is at
    most ``plan.accept`` times its magnitude at 0 (``Q . d``). With 0 (the oracle's rule) a full
    step that overshoots the minimum along ``d`` by a rounding's worth is refused: near rest
    the slope at 1 is of third order and of either sign, and where it is positive 1/2 is taken,
    so the error only halves a step; 0.5 keeps Newton's quadratic convergence (a curvature
    test, as Wolfe's, one-sided: any descent still passes)."""
    q, k = stiffness(r, rot, s, pulley=pulley)
    k = 0.5 * (k + k.T)
    d = eigen_solve(k, q) if plan.solve == "eigen" else ldl_solve(ldl_factor(k), q)
    d = _trust(d)
    bound = plan.accept * jnp.dot(q, d) if plan.accept else 0.0
    return _line_step(r, rot, s, d, bound, plan.line_search, pulley)


def predict_pose(
    statics: PlatformStatics, r0_m: jax.Array, rot0: jax.Array, iterations: int, pulley: bool
) -> tuple[jax.Array, jax.Array]:
    """(B, 3), (B, 3, 3): ``iterations`` eigen-lifted Newton steps of the 6-DOF energy from
    ``(r0, rot0)`` per world (``statics`` batched over B); float32 in, float32 out."""

    def one(s: PlatformStatics, r: jax.Array, rot: jax.Array) -> tuple[jax.Array, jax.Array]:
        def step(_: int, pose: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
            return newton_step(pose[0], pose[1], s, line_search=6, pulley=pulley)

        return jax.lax.fori_loop(0, iterations, step, (r, rot))

    return jax.vmap(one)(statics, r0_m, rot0)


def predict_pose_fast(
    statics: PlatformStatics,
    r0_m: jax.Array,
    rot0: jax.Array,
    pulley: bool,
    plan: PredictorPlan | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(B, 3), (B, 3, 3): the fast schedule (``plan``, default :func:`fast_plan` of the
    statics' cable count) from ``(r0, rot0)`` per world; float32 in, float32 out."""
    p = fast_plan(statics.rest_m.shape[-1]) if plan is None else plan

    def run(count: int, st: PlatformStatics, r: jax.Array, rot: jax.Array) -> tuple:
        def one(s: PlatformStatics, r: jax.Array, rot: jax.Array) -> tuple:
            def step(_: int, c: tuple) -> tuple:
                r_new, rot_new = _full_step(c[0], c[1], s, p, pulley)
                moved = jnp.linalg.norm(r_new - c[0]) + jnp.linalg.norm(rot_new - c[1])
                return r_new, rot_new, moved

            return jax.lax.fori_loop(0, count, step, (r, rot, jnp.zeros((), r.dtype)))

        return jax.vmap(one)(st, r, rot)

    tail = min(p.tail, p.steps)
    r, rot, moved = run(p.steps - tail, statics, r0_m, rot0)
    cap = max(1, int(r.shape[0] * p.tail_fraction))
    if tail == 0 or cap >= r.shape[0]:
        return (r, rot) if tail == 0 else run(tail, statics, r, rot)[:2]
    idx = jax.lax.top_k(moved, cap)[1]
    sub = jax.tree_util.tree_map(lambda x: x[idx], statics)
    r_t, rot_t, _ = run(tail, sub, r[idx], rot[idx])
    return r.at[idx].set(r_t), rot.at[idx].set(rot_t)
