"""What every step of one fit reads: the rows, the scalers, the folds and the budgets.

The budgets come from :mod:`cablecal.learn.schedule`; with the payloads of the rows (a
payload-aware fit) the folds also hold out interior payloads (:mod:`cablecal.learn.payload`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.learn.options import DEFAULT_HIDDEN, FitOptions
from cablecal.learn.payload import (
    budget_rows,
    fold_weights,
    input_scaler,
    payload_folds,
    payload_nodes,
)
from cablecal.learn.schedule import (
    CV_FULL_BUDGET_ROWS,
    CV_MAX_ITERATIONS,
    CV_MAX_ROWS,
    cv_folds,
    default_ensemble,
    iteration_budget,
)
from cablecal.learn.source import source_view
from cablecal.learn.strategies import STRATEGY_TABLE, SourceView, Strategy, cold_strategy
from cablecal.learn.trainloop import LoopSpec
from cablecal.models.folds import make_folds
from cablecal.models.inputs import reads_payload
from cablecal.models.mlp import ModelConfig, graphdef_of
from cablecal.models.modeldir import Compensator
from cablecal.models.scaler import Scaler

__all__ = ["CHUNK", "Setup"]


CHUNK = 50
"""Iterations per jitted call (validation and progress are recorded between calls)."""


@dataclasses.dataclass(frozen=True)
class Setup:
    """The data and choices shared by every step of one fit.

    Attributes:
      x_m: (N, C) training inputs: reached positions (m), then the commanded orientation
        (rad) when C = 6 or 7, then the payload (kg) when C = 4 or 7.
      e_m: (N, 3) errors (m).
      src: source model or None.  options: the fit options.
      config, graphdef: the architecture.
      cold: (input, output) scalers fitted on these rows.  warm: the source's (else ``cold``).
      idx: rows used by the CV (a seeded subset above ``CV_MAX_ROWS``).
      folds: (k, len(idx)) validation masks (row folds, then payload folds), or None with
        too few rows.
      fold_weight: (k,) weights of the fold scores in a CV score (sum 1).
      payload_folds_kg: the payloads held out as folds (after the row folds).
      budget, budget_warm, cv_budget: iteration budgets (final cold / final warm / CV cold).
      ensemble: members of the final model.  distinct: members that need no bootstrap.
      e_val_m: (N, 3) the errors the CV validates on (m), or None: ``e_m``. A physics prior
        fitted on these rows validates its residual candidates on the held-out residuals.
    """

    x_m: np.ndarray
    e_m: np.ndarray
    src: Compensator | None
    options: FitOptions
    config: ModelConfig
    graphdef: Any
    cold: tuple[Scaler, Scaler]
    warm: tuple[Scaler, Scaler]
    idx: np.ndarray
    folds: np.ndarray | None
    fold_weight: np.ndarray | None
    payload_folds_kg: list[float]
    budget: int
    budget_warm: int
    cv_budget: int
    ensemble: int
    distinct: int
    e_val_m: np.ndarray | None = None

    @classmethod
    def make(cls, x_m: np.ndarray, e_m: np.ndarray, src: Compensator | None, o: FitOptions):
        """Scalers, folds and budgets of a fit on ``(x_m, e_m)`` (see :mod:`schedule`); a
        4-column ``x_m`` (payload-aware) adds the payload folds of :mod:`learn.payload`."""
        n, n_in = x_m.shape
        warm = src is not None
        cold = (input_scaler(x_m), Scaler.fit(e_m, floor=1e-5))
        if warm:
            cfg = src.config
        else:
            cfg = ModelConfig(tuple(o.hidden or DEFAULT_HIDDEN), o.activation or "tanh", n_in)
            basis = cold_strategy(reads_payload(n_in)).payload_basis
            if basis:
                nodes = np.asarray(payload_nodes(x_m[:, -1])) / cold[0].std[-1]
                cfg = dataclasses.replace(cfg, payload_basis=basis, payload_nodes=tuple(nodes))
        k = min(o.folds or cv_folds(n), n)
        rng = np.random.default_rng([o.seed, 3])
        idx = np.sort(rng.choice(n, CV_MAX_ROWS, replace=False)) if n > CV_MAX_ROWS else None
        idx = np.arange(n) if idx is None else idx
        folds = make_folds(len(idx), k, o.seed) if n >= 4 and k >= 2 else None
        held, held_kg = payload_folds(x_m[idx, -1]) if reads_payload(n_in) else (None, [])
        if folds is not None and held_kg:
            folds = np.concatenate([folds, held])
        n_b = budget_rows(x_m)  # rows per payload for a payload-aware fit
        budget = iteration_budget(n_b, o.optimizer, o.epochs, warm=False)
        cv_budget = (
            budget
            if n <= CV_FULL_BUDGET_ROWS or o.epochs is not None
            else min(budget, CV_MAX_ITERATIONS)
        )
        kk = o.ensemble if o.ensemble is not None else default_ensemble(n_b, src and src.ensemble)
        return cls(
            x_m=x_m,
            e_m=e_m,
            src=src,
            options=o,
            config=cfg,
            graphdef=graphdef_of(cfg),
            cold=cold,
            warm=(src.in_scaler, src.out_scaler) if warm else cold,
            idx=idx,
            folds=folds,
            fold_weight=None if folds is None else fold_weights(folds, len(held_kg)),
            payload_folds_kg=held_kg if folds is not None else [],
            budget=budget,
            budget_warm=iteration_budget(n, o.optimizer, o.epochs, warm=True),
            cv_budget=cv_budget,
            ensemble=int(kk),
            distinct=min(src.ensemble, int(kk)) if warm else int(kk),
        )

    @property
    def cv_method(self) -> str | None:
        """E.g. "3-fold", "3-fold + leave-one-payload-out (17 kg)", None without CV."""
        if self.folds is None:
            return None
        k = len(self.folds) - len(self.payload_folds_kg)
        if not self.payload_folds_kg:
            return f"{k}-fold"
        kg = ", ".join(f"{v:g}" for v in self.payload_folds_kg)
        return f"{k}-fold + leave-one-payload-out ({kg} kg)"

    def scalers(self, s: Strategy) -> tuple[Scaler, Scaler]:
        return self.warm if s.warm else self.cold

    @property
    def validation_m(self) -> np.ndarray:
        """(N, 3) the errors held-out rows are scored on (m)."""
        return self.e_m if self.e_val_m is None else self.e_val_m

    def standardised(self, s: Strategy) -> tuple[np.ndarray, np.ndarray]:
        """(N, C) inputs and (N, 3) targets in the scalers of strategy ``s``."""
        sx, se = self.scalers(s)
        return sx.transform(self.x_m), se.transform(self.e_m)

    def fold_targets(self, s: Strategy) -> np.ndarray:
        """(k, len(idx), 3) standardised targets of each CV fold's network: the training errors,
        and on the fold's held-out rows the validation errors (:attr:`validation_m`)."""
        se = self.scalers(s)[1]
        yn = se.transform(self.e_m[self.idx])
        if self.e_val_m is None:
            return np.repeat(yn[None], len(self.folds), 0)
        yv = se.transform(self.e_val_m[self.idx])
        return np.where(self.folds[:, :, None], yv[None], yn[None])

    def loop_steps(self, loops: list[Strategy]) -> int:
        """Iterations of the batched CV run (0 without CV or iterative candidates)."""
        if self.folds is None or not loops:
            return 0
        return max(self.cv_steps(s) for s in loops)

    def cv_steps(self, s: Strategy) -> int:
        """Iteration budget of ``s``'s CV networks (warm: ``budget_warm``, cold: ``cv_budget``)."""
        return self.budget_warm if s.warm else self.cv_budget

    def final_steps(self, s: Strategy | str) -> int:
        """Iteration budget of the final fit of ``s`` (0 for closed-form strategies)."""
        st = STRATEGY_TABLE[s] if isinstance(s, str) else s
        return 0 if st.closed_form else (self.budget_warm if st.warm else self.budget)

    def source_view(self, i: int, rows: np.ndarray) -> SourceView:
        """What closed-form strategies see of source member ``i`` on ``rows`` (standardised
        in the source's scalers)."""
        return source_view(self.src, self.graphdef, self.warm[0].transform(self.x_m[rows]), i)

    def spec(self, steps: int) -> LoopSpec:
        o = self.options
        steps = max(int(steps), 1)
        return LoopSpec(
            optimizer=o.optimizer,
            loss=o.loss,
            steps=steps,
            chunk=min(CHUNK, steps),
            lr=o.lr,
            batch=o.batch,
        )
