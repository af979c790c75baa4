"""The fit plan: score the candidate strategies by k-fold CV, then fit the best one on all rows.

The candidates come from :func:`cablecal.learn.strategies.candidates`. Every score is the
out-of-fold per-axis MAE (mm) on the same folds of the training rows; ``auto`` takes the smallest.
All iterative candidates x L2 strengths x folds are trained in one :func:`run_loop` call (one
compiled program), with early stopping by the recorded out-of-fold error; closed-form candidates
are solved exactly per fold. Then the chosen strategy is fitted on all rows as an ensemble.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from cablecal.errors import NumericalError
from cablecal.learn.cvplan import Setup, cv_closed, cv_loops, defaults_without_cv, linear_cv
from cablecal.learn.members import FittedModel, fit_members
from cablecal.learn.modeldir import Compensator
from cablecal.learn.options import FitOptions
from cablecal.learn.strategies import STRATEGY_TABLE, candidates
from cablecal.progress import ProgressFn

__all__ = ["CvReport", "FitResult", "run_fit"]


@dataclasses.dataclass(frozen=True)
class CvReport:
    """How the strategy was chosen (``model.json["cv"]``).

    Attributes:
      method: e.g. "20-fold" or "3-fold + leave-one-payload-out (17 kg)", or None when there
        were too few rows to cross-validate.
      folds: number of folds (None without CV).  rows: rows used by the CV.
      scores_mm: out-of-fold MAE (mm) of every candidate x hyperparameter value.
      candidates_mm: the best score of every candidate.  chosen: the chosen strategy.
      best_mm: its score (None without CV).
      payload_folds_kg: payloads held out as whole folds (payload-aware fits of >= 4 payloads).
    """

    method: str | None
    folds: int | None
    rows: int
    scores_mm: dict[str, float]
    candidates_mm: dict[str, float]
    chosen: str
    best_mm: float | None
    payload_folds_kg: list[float] = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What :func:`run_fit` returns.

    Attributes:
      model: the chosen strategy fitted on all rows.
      cv: the choice.
      train_pred_m: (N, 3) the model's prediction on the training rows (m).
      linear_cv_mm: out-of-fold MAE (mm) of the linear baseline on the same folds, or None.
      history: {"cv": per-candidate OOF curves, "final": the final loop's losses}.
      others: every candidate fitted on all rows that was asked for (``also``), and the chosen.
    """

    model: FittedModel
    cv: CvReport
    train_pred_m: np.ndarray
    linear_cv_mm: float | None
    history: dict[str, Any]
    others: Mapping[str, FittedModel]


class _Progress:
    """Overall done/total across the CV and final phases."""

    def __init__(self, fn: ProgressFn | None, total: int) -> None:
        self.fn, self.total, self.offset = fn, total, 0

    def phase(self, steps: int) -> ProgressFn | None:
        if self.fn is None:
            return None
        off, self.offset = self.offset, self.offset + steps
        self.total = max(self.total, self.offset)

        def cb(done: int, total: int, info: dict[str, Any]) -> None:
            self.fn(off + done, self.total, info)  # type: ignore[misc]

        return cb


def run_fit(
    x_m: np.ndarray,
    e_m: np.ndarray,
    *,
    src: Compensator | None,
    options: FitOptions,
    progress: ProgressFn | None = None,
    also: tuple[str, ...] = (),
) -> FitResult:
    """Score the candidates by CV, fit the chosen one on all rows (see module docstring).

    Args:
      x_m: (N, C) inputs: reached positions (m), and for a payload-aware fit (C = 4) the
        payload (kg) of each row.  e_m: (N, 3) errors target - measured (m).
      src: the source model (warm start) or None (from scratch).
      options: the fit options (``transfer`` is used only with ``src``).
      progress: ``progress(done, total, info)``.
      also: further candidates to fit on all rows (learning curves), see ``FitResult.others``.

    Returns:
      The :class:`FitResult`.

    Raises:
      NumericalError: the fit diverged.
    """
    s = Setup.make(x_m, e_m, src, options)
    cands = candidates(options.transfer, src is not None, payload_aware=x_m.shape[1] == 4)
    loops = [c for c in cands if not c.closed_form]
    prog = _Progress(progress, s.loop_steps(loops) + s.final_steps(cands[0]))
    history: dict[str, Any] = {"cv": {}}
    scores: dict[str, float] = {}
    if s.folds is not None:
        best, sc, history["cv"] = cv_loops(loops, s, prog.phase(s.loop_steps(loops)))
        scores.update(sc)
        for c in cands:
            if c.closed_form:
                best[c.name], sc = cv_closed(c, s)
                scores.update(sc)
    else:
        best = defaults_without_cv(cands, s)
    order = [c.name for c in cands if c.name in best]
    chosen = min(order, key=lambda c: best[c][0] if np.isfinite(best[c][0]) else np.inf)
    model = fit_members(
        STRATEGY_TABLE[chosen], best[chosen][1], s, prog.phase(s.final_steps(chosen))
    )
    others = {c: fit_members(STRATEGY_TABLE[c], best[c][1], s, None) for c in also if c in best}
    others[chosen] = model
    train_pred = model.error_m(x_m)
    if not np.all(np.isfinite(train_pred)):
        raise NumericalError("fit diverged (NaN/inf weights); nothing was written")
    history["final"] = model.history
    cv = CvReport(
        method=s.cv_method,
        folds=len(s.folds) if s.folds is not None else None,
        rows=len(s.idx) if s.folds is not None else 0,
        scores_mm=scores,
        candidates_mm={c: best[c][0] for c in best},
        chosen=chosen,
        best_mm=best[chosen][0] if s.folds is not None else None,
        payload_folds_kg=list(s.payload_folds_kg),
    )
    lin = linear_cv(s) if s.folds is not None else None
    return FitResult(model, cv, train_pred, lin, history, others)
