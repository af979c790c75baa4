"""Levenberg-Marquardt with Gaussian priors, a robust loss and the data's noise level.

The objective in scaled unknowns ``z`` (:mod:`cablecal.identify.params`) is

    sum_i w_i (r_i(z) / sigma)^2 + sum_j z_j^2        (j: free entries with a finite prior)

with ``r`` the data residuals (m, 3 per row), ``w`` the robust weights (1 for least squares;
Huber: ``min(1, k sigma / |r_i|)`` with k = 1.345, refreshed every iteration, IRLS) and
``sigma`` the data's noise level (so the priors weigh against the data as they should), starting
from the RMS of the start's residuals and re-estimated from the residuals after every accepted
step while the estimate moves by :data:`SIGMA_SETTLED` or more, then held for the rest of the
round; a round that ends with the estimate moved by that much again starts another. (Holding
sigma for a whole round, then re-estimating it, took 3-4 rounds of 3-10 iterations each:
34 -> 18 iterations on the paper's real 33 kg rows, ``benchmarks/RESULTS.md``.) Steps
solve ``(A + lambda diag A) dz = -g`` with ``A = J^T W J + P`` (Marquardt); bounds (radius,
weight >= 0) are kept by projection, and an unknown at its bound that the gradient pushes further
down is held out of the step (the others' step is solved without it). A round ends when a step
lowers the cost, and the model predicted it to lower it, by at most :data:`FTOL` of the cost
(MINPACK's ``ftol`` test), when the cost creeps (:data:`STALL_CHI2`) or when the robust
weights cycle (:func:`_cycling`). The data residuals and their Jacobian are computed by the caller's
jitted JAX functions (float64); the small dense algebra is NumPy.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from cablecal.errors import NumericalError
from cablecal.progress import ProgressFn

__all__ = ["HUBER_K", "FitResult", "iteration_budget", "last_value", "solve"]

HUBER_K = 1.345
"""Huber threshold in units of sigma (95 % efficiency for Gaussian noise)."""


FTOL = 1e-6
"""A round has converged when a step lowers the cost, and the Gauss-Newton model predicted
it to lower the cost, by at most this fraction (MINPACK's ``ftol`` test). Once sigma has
settled the cost is about the number of residuals M, so the step changed chi^2 by at most
1e-6 M (1 is a one-standard-error move). Straight cables that go slack make the cost kinked,
and a stricter test would keep the solve creeping for many iterations without meaningful gain."""


STALL_WINDOW = 10
"""Accepted iterations over which the cost's fall is measured for the two tests below."""
STALL_CHI2 = 0.01
"""A round has also converged when the cost (chi^2 units: 1 is a one-standard-error move) fell by
less than this over the last :data:`STALL_WINDOW` accepted steps: a solve creeping along a
direction that the data hardly determine, whose per-step fall stays just above :data:`FTOL`."""
BUDGET_FALL_CHI2 = 1.0
"""At the iteration budget, a solve whose cost fell by less than this (chi^2) over its last
:data:`STALL_WINDOW` steps returns its last iterate with a note (the estimates move by a fraction
of their standard errors per window); a faster fall there is refused as not converged."""


SIGMA_SETTLED = 0.05
"""The noise level has settled once a re-estimate moves it by less than this fraction."""


CYCLE_WINDOW = 3
"""Accepted iterations over which :func:`_cycling` looks for a new low of the cost."""


def _cycling(history: list[float]) -> bool:
    """Whether the robust weights have started to cycle: the cost before each of the last
    :data:`CYCLE_WINDOW` accepted steps (each with the weights refreshed at its start) rose at
    least once and came no lower than :data:`STALL_CHI2` below the lowest before them. Each step
    lowers the reweighted cost; the refreshed weights of residuals that cross the Huber
    threshold back and forth then raise it again. (On the paper's real 33 kg rows a solve went
    on like that for its last ~10 iterations, 2347.2-2347.5, until the creeping test ended it.)
    Least squares has no such rise: its cost falls at every accepted step."""
    if len(history) <= CYCLE_WINDOW:
        return False
    last, before = history[-CYCLE_WINDOW - 1 :], history[:-CYCLE_WINDOW]
    rose = any(b > a for a, b in zip(last[:-1], last[1:], strict=False))
    return rose and min(last[1:]) >= min(before) - STALL_CHI2


def iteration_budget(n_free: int) -> int:
    """Levenberg-Marquardt iterations per round for ``n_free`` unknowns: 100, or 3 per unknown
    where there are more (one frame per station adds 7)."""
    return max(100, 3 * int(n_free))


LAMBDA_MAX = 1e10
"""Levenberg-Marquardt damping (relative to the normal matrix's diagonal) at which a rejected
step is given up: the step is then a negligible steepest-descent one."""
LAMBDA_MIN_REJECTED = 1e-6
"""After a rejected step the damping is at least this (then x4 per rejection), so that a solve
whose damping had shrunk to nearly Gauss-Newton reaches a short step in a few trials."""


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The solver's answer.

    Attributes:
      z: (P,) scaled free unknowns at the optimum.
      residual_m: (N, 3) data residuals (m) at the optimum (masked rows zero).
      sigma_m: the data noise level the fit settled on (m, per coordinate).
      weights: (N, 3) robust weights at the optimum (all 1 for least squares).
      normal: (P, P) ``A = J^T W J / sigma^2 + P`` at the optimum (inverse: covariance of z).
      data_jacobian: (M, P) ``sqrt(W) J / sigma`` at the optimum (rows of fitted data).
      cost: final objective.
      iterations: LM iterations over all rounds.
      converged: whether the last round met the tolerances.
      note: why a solve that did not converge was still returned (the budget ran out while
        the cost hardly fell, :data:`BUDGET_FALL_CHI2`), else None.
    """

    z: np.ndarray
    residual_m: np.ndarray
    sigma_m: float
    weights: np.ndarray
    normal: np.ndarray
    data_jacobian: np.ndarray
    cost: float
    iterations: int
    converged: bool
    note: str | None = None


def _weights(r: np.ndarray, sigma: float, loss: str) -> np.ndarray:
    if loss == "huber":
        a = np.abs(r) / sigma
        return np.where(a <= HUBER_K, 1.0, HUBER_K / np.maximum(a, 1e-300))
    return np.ones_like(r)


def _round(
    data_fn: Callable[[np.ndarray], np.ndarray],
    jac_fn: Callable[[np.ndarray], np.ndarray],
    z: np.ndarray,
    *,
    mask: np.ndarray,
    prior: np.ndarray,
    lower: np.ndarray,
    sigma: float,
    loss: str,
    max_iterations: int,
    progress: ProgressFn | None,
    done: int,
    follow: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, int, bool, float, float]:
    lam = 1e-3
    r = data_fn(z)
    converged = False
    it = 0
    m_eff = 3.0 * float(mask.sum())
    history: list[float] = []  # the cost before each accepted step (at the sigma in use)
    for it in range(1, max_iterations + 1):
        w = _weights(r, sigma, loss) * mask[:, None]
        sw = np.sqrt(w).reshape(-1) / sigma
        jw = sw[:, None] * jac_fn(z)
        if follow and it > 1:  # sigma follows each accepted step's residuals till it settles
            new = _noise_level(r, w, jw, prior, m_eff)
            if abs(new / sigma - 1.0) >= SIGMA_SETTLED:
                sigma, history = new, []  # costs at another sigma do not compare
                w = _weights(r, sigma, loss) * mask[:, None]
                sw = np.sqrt(w).reshape(-1) / sigma
                jw = sw[:, None] * jac_fn(z)
        cost = float(np.sum((sw * r.reshape(-1)) ** 2) + np.sum(prior * z * z))
        a = jw.T @ jw + np.diag(prior)
        g = jw.T @ (sw * r.reshape(-1)) + prior * z
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(g))):
            raise NumericalError(f"identify: non-finite Jacobian at iteration {it}")
        diag = np.maximum(np.diag(a), 1e-12 * max(float(np.max(np.diag(a))), 1.0))
        # A bound that the step would push further down is held for this step (projected
        # Levenberg-Marquardt): the other unknowns' step is solved without it.
        held = (z <= lower) & (g > 0.0)
        g_free = np.where(held, 0.0, g)
        accepted = False
        while True:
            m = a + lam * np.diag(diag)
            m[held, :] = 0.0
            m[:, held] = 0.0
            m[held, held] = 1.0
            dz = np.linalg.solve(m, -g_free)
            zn = np.maximum(z + dz, lower)
            dz = zn - z
            pred = -float(2.0 * g @ dz + dz @ a @ dz)  # the Gauss-Newton model's decrease
            rn = data_fn(zn)
            cn = float(np.sum((sw * rn.reshape(-1)) ** 2) + np.sum(prior * zn * zn))
            if np.isfinite(cn) and cn <= cost:
                accepted = True
                break
            if lam >= LAMBDA_MAX:
                break
            lam = max(4.0 * lam, LAMBDA_MIN_REJECTED)
        if progress is not None:
            progress(done + it, done + max_iterations, {"cost": cost, "lambda": lam})
        if not accepted:  # no step lowers the cost, down to a negligible steepest-descent one:
            # a minimum (to rounding), smooth or at a kink (a cable going slack)
            tiny = np.max(np.abs(dz)) <= 1e-9 * (1.0 + np.max(np.abs(z)))
            converged = bool(tiny or np.max(np.abs(g_free)) < 1e-6 * (1.0 + cost))
            break
        z, r = zn, rn
        lam = max(lam / 3.0, 1e-12)
        history.append(cost)
        if cost - cn <= FTOL * cost and pred <= FTOL * cost:
            converged = True
            break
        if len(history) >= STALL_WINDOW and history[-STALL_WINDOW] - cn < STALL_CHI2:
            converged = True  # creeping: the last steps together moved chi^2 by < 0.01
            break
        if _cycling(history):
            converged = True
            break
    w = _weights(r, sigma, loss) * mask[:, None]
    sw = np.sqrt(w).reshape(-1) / sigma
    jw = sw[:, None] * jac_fn(z)
    a = jw.T @ jw + np.diag(prior)
    cost = float(np.sum((sw * r.reshape(-1)) ** 2) + np.sum(prior * z * z))
    fall = history[-STALL_WINDOW] - cost if len(history) >= STALL_WINDOW else np.inf
    ok = converged and bool(np.all(np.isfinite(a)))
    return z, r, w, jw, cost, it, ok, float(fall), sigma


def _noise_level(r: np.ndarray, w: np.ndarray, jw: np.ndarray, prior: np.ndarray, m_eff: float):
    """The data noise level (m) from the weighted residuals ``r`` (N, 3) over the degrees of
    freedom the fit leaves (the residual count less the trace of the hat matrix)."""
    a = jw.T @ jw + np.diag(prior)
    dof = max(m_eff - float(np.trace(np.linalg.solve(a, jw.T @ jw))), 1.0)
    return max(float(np.sqrt(np.sum(w * r * r) / dof)), 1e-9)


def solve(
    data_fn: Callable[[np.ndarray], np.ndarray],
    jac_fn: Callable[[np.ndarray], np.ndarray],
    z0: np.ndarray,
    *,
    mask: np.ndarray,
    prior: np.ndarray,
    lower: np.ndarray,
    loss: str = "l2",
    sigma0_m: float | None = None,
    max_iterations: int | None = None,
    rounds: int = 4,
    progress: ProgressFn | None = None,
    strict: bool = True,
) -> FitResult:
    """Minimise the prior-regularised, optionally robust least squares of the data residuals.

    Args:
      data_fn: ``z (P,) -> residuals (N, 3)`` (m), measured minus predicted.
      jac_fn: ``z -> (N * 3, P)`` Jacobian of ``data_fn`` (flattened row-major).
      z0: (P,) start.
      mask: (N,) 1 for rows in the fit, 0 for rows left out (cross-validation).
      prior: (P,) 1 where the entry has a finite prior (its residual is z), else 0.
      lower: (P,) lower bounds on z (``-inf`` for none).
      loss: ``"l2"`` or ``"huber"``.
      sigma0_m: first guess of the data noise (m); None: the RMS of the start's residuals
        (rows in the fit, per coordinate).
      max_iterations: LM iterations per round (None: :func:`iteration_budget`).
      rounds: most rounds of the noise level's re-estimation (1: sigma is held at its start
        throughout and re-estimated once at the end).
      progress: ``progress(done, total, info)`` after each iteration.
      strict: refuse a solve that does not converge; False: return the last iterate with
        ``converged=False`` (cross-validation folds, which only estimate the error).

    Returns:
      The fit.

    Raises:
      NumericalError: non-finite residuals at the start, a non-finite Jacobian, no step that
        lowers the cost where the gradient is not zero, or a cost still falling fast at the
        end of ``max_iterations`` (a diverging or ill-posed solve).
    """
    z = np.maximum(np.asarray(z0, np.float64), lower)
    if max_iterations is None:
        max_iterations = iteration_budget(z.size)
    r0 = data_fn(z)
    bad = ~np.all(np.isfinite(r0), axis=1) & (mask > 0)
    if bad.any():
        raise NumericalError(
            f"identify: the static oracle gives non-finite positions for {int(bad.sum())} rows "
            f"at the start (first: row {int(np.argmax(bad)) + 1})"
        )
    m_eff = 3.0 * float(mask.sum())
    # The first round weighs the priors against the start's residuals: a noise level below the
    # misfit left after the fit would make it a nearly unregularised solve that wanders along
    # the directions only the priors determine; sigma then follows the residuals down.
    sigma = (
        float(sigma0_m)
        if sigma0_m is not None
        else float(np.sqrt(np.sum(r0[mask > 0] ** 2) / m_eff))
    )
    sigma = max(sigma, 1e-9)
    total_it = 0
    note = None
    for _ in range(rounds):
        z, r, w, jw, cost, it, converged, fall, sigma = _round(
            data_fn,
            jac_fn,
            z,
            mask=mask,
            prior=prior,
            lower=lower,
            sigma=sigma,
            loss=loss,
            max_iterations=max_iterations,
            progress=progress,
            done=total_it,
            follow=rounds > 1,
        )
        total_it += it
        if not converged and not strict:
            break
        if not converged and it >= max_iterations and fall < BUDGET_FALL_CHI2:
            note = (
                f"the solve stopped at its budget of {max_iterations} iterations, its cost "
                f"falling by {fall:.2g} (chi^2) over the last {STALL_WINDOW}; the estimates are "
                "its last iterate (more iterations per round finish the solve)"
            )
        elif not converged:
            why = (
                f"in {max_iterations} iterations"
                if it >= max_iterations
                else f"(no step lowers the cost at iteration {it}, the gradient is not zero)"
            )
            raise NumericalError(
                f"identify: the solve did not converge {why} (cost {cost:.4g}); fix poorly "
                "determined parameter groups or check the data"
            )
        new = _noise_level(r, w, jw, prior, m_eff)
        if note is not None or abs(new / sigma - 1.0) < SIGMA_SETTLED:
            sigma = new
            break
        sigma = new
    w = _weights(r, sigma, loss) * mask[:, None]
    sw = np.sqrt(w).reshape(-1) / sigma
    jw = sw[:, None] * jac_fn(z)
    normal = jw.T @ jw + np.diag(prior)
    keep = np.repeat(mask > 0, 3)
    return FitResult(
        z=z,
        residual_m=r * mask[:, None],
        sigma_m=sigma,
        weights=w,
        normal=normal,
        data_jacobian=jw[keep],
        cost=float(np.sum((sw * r.reshape(-1)) ** 2) + np.sum(prior * z * z)),
        iterations=total_it,
        converged=bool(converged),
        note=note,
    )


def last_value(fn: Callable[[np.ndarray], Any]) -> Callable[[np.ndarray], Any]:
    """``fn`` that returns its last result again for the same ``z`` (bytes equal): the solver
    asks for the residual at a trial point, then for the Jacobian there once the trial is
    accepted, and for both again at the start of a round and at the end of the solve (the
    result is not modified)."""
    last: dict[str, Any] = {}

    def call(z: np.ndarray) -> Any:
        key = np.asarray(z, np.float64).tobytes()
        if last.get("key") != key:
            last["key"], last["value"] = key, fn(z)
        return last["value"]

    return call
