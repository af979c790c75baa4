"""A kernel ridge error field: the smooth model a few-row fit blends with its network.

On standardised positions ``q = (p - center) / scale`` the field is::

    e(p) = mean + sum_i k(q, q_i) alpha_i,   k(a, b) = exp(-|a - b|^2 / (2 l^2)) + c (1 + a . b)

(an RBF of length scale ``l`` plus a small linear kernel of weight ``c``), the coefficients
``alpha = (K + ridge I)^-1 (e_i - mean)`` of the N training rows. The length scale and the ridge
are chosen by exact leave-one-out (a linear smoother's held-out residuals are
``(y - H y) / (1 - H_ii)``, ``H = K (K + ridge I)^-1``), so a fit costs a few N x N solves:
meant for the small row counts where it is used (``cablecal.learn.blend``). Everything in
metres, robot frame; positions only (no payload input).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["LENGTH_SCALES", "RIDGES", "LINEAR_WEIGHT", "KernelField", "fit_kernel", "loo_mae"]

LENGTH_SCALES = (0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0)
"""Candidate RBF length scales (in standard deviations of the training positions)."""
RIDGES = (1e-3, 1e-2, 0.1, 0.3, 1.0)
"""Candidate ridge values (in units of the kernel, whose diagonal is 1 + c (1 + |q|^2))."""
LINEAR_WEIGHT = 0.1
"""Weight c of the linear kernel beside the RBF."""


def _gram(a: np.ndarray, b: np.ndarray, length_scale: float, linear_weight: float) -> np.ndarray:
    d2 = (((a[:, None, :] - b[None, :, :]) / length_scale) ** 2).sum(-1)
    return np.exp(-0.5 * d2) + linear_weight * (1.0 + a @ b.T)


def loo_mae(k: np.ndarray, y: np.ndarray, ridge: float) -> float:
    """Exact leave-one-out MAE (units of ``y``) of kernel ridge with Gram matrix ``k`` (N, N)
    on centred targets ``y`` (N, 3); the centring itself is not left out."""
    h = k @ np.linalg.inv(k + ridge * np.eye(len(k)))
    held_out = (y - h @ y) / (1.0 - np.diag(h))[:, None]
    return float(np.abs(held_out).mean())


@dataclasses.dataclass(frozen=True)
class KernelField:
    """A fitted kernel ridge field (module docstring).

    Attributes:
      center_m, scale_m: (3,) position standardisation (m).
      support: (N, 3) the training rows' standardised positions.
      alpha: (N, 3) coefficients (m).
      mean_m: (3,) the training errors' mean (m).
      length_scale, ridge, linear_weight: the kernel's settings.
    """

    center_m: np.ndarray
    scale_m: np.ndarray
    support: np.ndarray
    alpha: np.ndarray
    mean_m: np.ndarray
    length_scale: float
    ridge: float
    linear_weight: float = LINEAR_WEIGHT

    KIND = "kernel"

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) positions (m) -> (N, 3) error (m); the payload, station and orientation are
        not read."""
        p = np.asarray(position_m, np.float64).reshape(len(position_m), -1)[:, :3]
        q = (p - self.center_m) / self.scale_m
        k = _gram(q, self.support, self.length_scale, self.linear_weight)
        return self.mean_m + k @ self.alpha

    def spread_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray | None:
        """None: one deterministic field."""
        return None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.KIND,
            "center_m": self.center_m.tolist(),
            "scale_m": self.scale_m.tolist(),
            "support": self.support.tolist(),
            "alpha_m": self.alpha.tolist(),
            "mean_m": self.mean_m.tolist(),
            "length_scale": self.length_scale,
            "ridge": self.ridge,
            "linear_weight": self.linear_weight,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> KernelField:
        support = np.asarray(d["support"], np.float64).reshape(-1, 3)
        alpha = np.asarray(d["alpha_m"], np.float64).reshape(-1, 3)
        if len(support) != len(alpha) or len(support) == 0:
            raise ValueError("kernel support and coefficients differ in length")
        return cls(
            np.asarray(d["center_m"], np.float64).reshape(3),
            np.asarray(d["scale_m"], np.float64).reshape(3),
            support,
            alpha,
            np.asarray(d["mean_m"], np.float64).reshape(3),
            float(d["length_scale"]),
            float(d["ridge"]),
            float(d.get("linear_weight", LINEAR_WEIGHT)),
        )


def fit_kernel(position_m: np.ndarray, error_m: np.ndarray) -> KernelField:
    """Fit the field on (N, 3) positions and errors (m), length scale and ridge by exact
    leave-one-out over :data:`LENGTH_SCALES` x :data:`RIDGES` (ties: the first).

    Example: ``fit_kernel(p, e).error_m(p)`` is close to ``e`` where the rows are smooth.
    """
    p = np.asarray(position_m, np.float64)[:, :3]
    e = np.asarray(error_m, np.float64)
    center, scale = p.mean(0), np.maximum(p.std(0), 1e-9)
    q, mean = (p - center) / scale, e.mean(0)
    y = e - mean
    best = None
    for ell in LENGTH_SCALES:
        k = _gram(q, q, ell, LINEAR_WEIGHT)
        for ridge in RIDGES:
            score = loo_mae(k, y, ridge)
            if best is None or score < best[0]:
                best = (score, ell, ridge)
    _, ell, ridge = best
    k = _gram(q, q, ell, LINEAR_WEIGHT)
    alpha = np.linalg.solve(k + ridge * np.eye(len(q)), y)
    return KernelField(center, scale, q, alpha, mean, float(ell), float(ridge))
