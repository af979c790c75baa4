"""The covariance of identify's estimate that a plan's rows predict, under the tracker's noise
as it is: each row's own ``noise_base_m + noise_per_m * distance`` and identify's one fitted
noise level and loss.

``identify`` weighs every row alike at one level ``s`` fitted to its residuals; with the Huber
loss (its default) a residual beyond ``HUBER_K s`` counts at that clip, and ``s`` comes from
the weighted residuals, so it settles below the rows' RMS noise (on CoGiRo's planned rows
0.056 mm against 0.065) and clips the far rows, whose noise is largest, the most. The
linearised estimate is an M-estimator: its covariance is ``A^-1 B A^-1`` with ``A = P0 + sum
E[psi'_i] J_i^T J_i / s^2`` and ``B = P0 + sum E[psi_i^2] J_i^T J_i / s^4`` (``P0`` the
prior's information, ``J_i`` the row's Jacobian, ``psi`` the clip), which for one noise level
and least squares is the information's inverse that
:func:`cablecal.identify.design.standard_errors` reports.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from cablecal.identify.design import Candidates, information
from cablecal.identify.solve import HUBER_K

__all__ = [
    "LOSSES",
    "NOISE_MODELS",
    "covariance",
    "fitted_level_m",
    "huber_moments",
    "largest_error_mm",
]

NOISE_MODELS = ("rms", "per_row")
"""How :func:`covariance` takes the tracker's noise: ``rms``, one level for every row (the
information ``A``'s inverse); ``per_row``, each row's own ``noise_base_m + noise_per_m *
distance`` under identify's one fitted level and its loss: ``A^-1 B A^-1``."""
LOSSES = ("l2", "huber")
"""identify's losses (its ``loss``)."""


def huber_moments(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For a unit Gaussian residual ``u`` and the Huber clip at ``c`` (array): ``E[w u^2]`` (``w
    = min(1, c / |u|)``: what identify's noise level sums), ``E[psi(u)^2]`` and ``E[psi'(u)]``
    (``psi(u) = clip(u, -c, c)``)."""
    c = np.asarray(c, np.float64)
    inside = 2.0 * ndtr(c) - 1.0
    pdf = np.exp(-0.5 * c * c) / np.sqrt(2.0 * np.pi)
    inner = inside - 2.0 * c * pdf  # E[u^2; |u| < c]
    return inner + 2.0 * c * pdf, inner + c * c * (1.0 - inside), inside


def fitted_level_m(sig: np.ndarray, loss: str) -> float:
    """identify's one noise level on rows of noise ``sig``: the RMS for ``l2``; for ``huber``
    the fixed point of ``s^2 = mean(E[w r^2])`` (its weighted residuals, below the rows' RMS)."""
    s = max(float(np.sqrt(np.mean(sig**2))), 1e-9)
    if loss == "l2":
        return s
    for _ in range(100):
        new = float(np.sqrt(np.mean(huber_moments(HUBER_K * s / sig)[0] * sig**2)))
        if abs(new / s - 1.0) < 1e-10:
            return new
        s = new
    return s


def covariance(
    pool: Candidates, index: np.ndarray, *, noise: str = "rms", loss: str = "l2"
) -> np.ndarray:
    """(P, P) the predicted covariance of identify's free unknowns (physical units) from the
    rows ``index``. ``noise`` (:data:`NOISE_MODELS`): ``rms``, ``A^-1`` (every row at the
    pool's one level); ``per_row``, identify's estimate with each row's own noise ``sigma_i``
    under its one fitted level ``s`` and its ``loss`` (``l2``: ``s`` the rows' RMS; ``huber``:
    the clip at ``HUBER_K s``, ``s`` its fixed point): the M-estimator's ``A^-1 B A^-1``, ``A =
    P0 + sum E[psi'_i] J_i^T J_i / s^2``, ``B = P0 + sum E[psi_i^2] J_i^T J_i / s^4``.

    Raises:
      ValueError: an unknown noise model or loss (no command takes them).
    """
    if noise not in NOISE_MODELS:
        raise ValueError(f"unknown noise model {noise!r}; use one of {NOISE_MODELS}")
    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}; use one of {LOSSES}")
    index = np.asarray(index, np.int64)
    if noise == "rms":
        a = information(pool, index)
        return np.linalg.inv(a) * np.outer(pool.scale, pool.scale)
    rows = np.full(len(pool.jacobian), pool.sigma_m)
    sig = (rows if pool.sigma_row_m is None else pool.sigma_row_m)[index]
    s = fitted_level_m(sig, loss)
    if loss == "huber":
        _, psi2, slope = huber_moments(HUBER_K * s / sig)
        psi2 = psi2 * sig**2 / s**2
    else:
        psi2, slope = (sig / s) ** 2, np.ones_like(sig)
    jj = (pool.jacobian[index] * (pool.sigma_m / s)).reshape(len(index), -1, len(pool.prior))
    a = np.diag(pool.prior) + np.einsum("ikp,i,ikq->pq", jj, slope, jj)
    b = np.diag(pool.prior) + np.einsum("ikp,i,ikq->pq", jj, psi2, jj)
    a_inv = np.linalg.inv(a)
    cov = a_inv @ b @ a_inv
    return 0.5 * (cov + cov.T) * np.outer(pool.scale, pool.scale)


def largest_error_mm(
    cov_m2: np.ndarray, *, limit_mm: float = 0.5, draws: int = 4000, seed: int = 0
) -> dict[str, float]:
    """The largest 3-D point error over the points of ``cov_m2`` (3n, 3n; m^2, point by point,
    x y z) from ``draws`` seeded Gaussian draws: its median and 90th percentile (mm) and the
    share of draws with every point within ``limit_mm``."""
    w, v = np.linalg.eigh(0.5 * (cov_m2 + cov_m2.T))
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((draws, len(w))) * np.sqrt(np.maximum(w, 0.0)) @ v.T
    largest = np.linalg.norm(e.reshape(draws, -1, 3), axis=2).max(axis=1) * 1e3
    return {
        "largest_p50_mm": float(np.median(largest)),
        "largest_p90_mm": float(np.percentile(largest, 90)),
        f"within_{limit_mm:g}mm": float(np.mean(largest <= limit_mm)),
    }
