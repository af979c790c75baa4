"""A few-row fit from scratch blended with a kernel ridge field, the weight chosen by CV.

On few rows a network and a kernel ridge regression (:mod:`cablecal.models.kernel`) make
different errors, and their average beats the network alone on most of the few-shot cases
measured (benchmarks/RESULTS.md, "Few-shot cases"). A cold fit whose network does not stand on
a physics prior, on positions only, with at most :data:`BLEND_MAX_ROWS` rows, all of them in
its CV, scores the blend ``(1 - w) network + w kernel`` for every ``w`` of
:data:`BLEND_WEIGHTS` on the fit's own folds: the network's held-out predictions come from the
CV networks of the chosen L2 (as they ended: fold j's network never saw fold j), the kernel's
from a kernel fitted on each fold's training rows (its length scale and ridge chosen inside
the fold). The weight with the lowest fold-weighted MAE is kept; ``w = 0`` (the network
alone) wins ties.

Both held-out sets favour the kernel a little (one CV network per fold against the final
ensemble of several), so the weights stop at 0.5.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.learn.setup import Setup
from cablecal.learn.strategies import Strategy
from cablecal.models.ensemble import Network
from cablecal.models.kernel import KernelField, fit_kernel
from cablecal.models.mlp import n_post

__all__ = ["BLEND_MAX_ROWS", "BLEND_WEIGHTS", "KernelBlend", "choose_blend", "eligible"]

BLEND_MAX_ROWS = 50
"""Largest number of rows a blend is scored on. Measured (benchmarks/RESULTS.md): from 10 to 50
rows the CV's choice improved every case on average; at 200 rows of the default robot it chose
w = 0.5 and the held-out error rose (0.679 -> 0.738 mm), the CV networks' held-out error being
too pessimistic a stand-in for the final ensemble there."""
BLEND_WEIGHTS = (0.0, 0.25, 0.5)
"""The kernel's candidate shares."""


@dataclasses.dataclass(frozen=True)
class KernelBlend:
    """The blend a fit keeps.

    Attributes:
      kernel: the field fitted on all training rows.
      weight: its share (> 0).
      scores_mm: fold-weighted held-out MAE (mm) of every weight, by weight.
    """

    kernel: KernelField
    weight: float
    scores_mm: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "weight": self.weight,
            "cv_mm": self.scores_mm,
            "kernel": self.kernel.to_dict(),
        }


def eligible(s: Setup, strategy: Strategy, on_prior: bool) -> bool:
    """Whether the fit's chosen candidate may be blended: cold, positions only, not on a
    physics prior (a ``fit --physics`` that chose the plain network may), CV on every row, at
    most :data:`BLEND_MAX_ROWS` rows."""
    return (
        not strategy.warm
        and strategy.payload_basis is None
        and not on_prior
        and s.src is None
        and s.folds is not None
        and s.x_m.shape[1] == 3
        and len(s.idx) == len(s.x_m) <= BLEND_MAX_ROWS
        and not s.payload_folds_kg
    )


def choose_blend(s: Setup, strategy: Strategy, fold_params: Any) -> KernelBlend | None:
    """Score the blend weights on the CV folds of ``s`` (module docstring).

    Args:
      s: the fit's setup (:func:`eligible`).
      strategy: the chosen (cold) strategy.
      fold_params: (k, ...) its CV networks at the chosen L2 (``cv_loops``).

    Returns:
      The blend, or None when the network alone scores best.
    """
    k = s.folds.shape[0]
    sx, se = s.scalers(strategy)
    x, e = s.x_m[s.idx], s.e_m[s.idx]
    post = np.zeros((k, n_post(s.config.n_in), 3), np.float32)
    net = Network(s.config, s.graphdef, fold_params, post, sx, se)
    per_fold = net.members_error_m(x)  # (k, N, 3)
    net_oof, ker_oof = np.zeros_like(e), np.zeros_like(e)
    for j, val in enumerate(s.folds):  # row folds only (eligible): each holds out some rows
        net_oof[val] = per_fold[j][val]
        ker_oof[val] = fit_kernel(x[~val], e[~val]).error_m(x[val])
    scores = {}
    for w in BLEND_WEIGHTS:
        blend = net_oof + w * (ker_oof - net_oof)
        per = [np.abs(e[val] - blend[val]).mean() for val in s.folds]
        scores[f"{w:g}"] = float(np.dot(s.fold_weight, per)) * 1e3
    w_best = min(BLEND_WEIGHTS, key=lambda w: (scores[f"{w:g}"], w))
    if w_best == 0.0:
        return None
    return KernelBlend(fit_kernel(s.x_m, s.e_m), float(w_best), scores)
