"""The fit plan: score the candidate strategies by k-fold CV, then fit the best one on all rows.

The candidates come from :func:`cablecal.learn.strategies.candidates`. Every score is the
out-of-fold per-axis MAE (mm) on the same folds of the training rows; ``auto`` takes the smallest.
All iterative candidates x L2 strengths x folds are trained in one :func:`run_loop` call (one
compiled program), with early stopping by the recorded out-of-fold error; closed-form candidates
are solved exactly per fold. Then the chosen strategy is fitted on all rows as an ensemble.

With a physics prior (:mod:`cablecal.models.prior`) every candidate is also scored on what the
physics leaves, beside "physics only", on the same folds. A candidate is a :class:`Candidate`
(a strategy, and whether it stands on the prior); its label (``physics+NAME``, ``physics``)
is only how ``model.json`` and the reports print it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from cablecal.errors import NumericalError
from cablecal.learn.blend import KernelBlend, choose_blend, eligible
from cablecal.learn.cvplan import cv_closed, cv_loops, defaults_without_cv, linear_cv
from cablecal.learn.gate import gate_prior
from cablecal.learn.members import FittedModel, fit_members
from cablecal.learn.options import FitOptions
from cablecal.learn.setup import Setup
from cablecal.learn.strategies import PHYSICS_ONLY, STRATEGY_TABLE, Candidate, candidates
from cablecal.models.ensemble import Network
from cablecal.models.inputs import reads_payload
from cablecal.models.mlp import n_post, output_layer, stack_states, state_of, with_output_layer
from cablecal.models.modeldir import Compensator
from cablecal.models.scaler import Scaler
from cablecal.progress import ProgressFn

__all__ = ["Candidate", "CvReport", "FitResult", "run_fit", "better_of", "PHYSICS_ONLY"]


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
      prior_gate: with a physics prior, the best candidate on it against the best plain one
        (:class:`cablecal.learn.gate.PriorGate` as a dict), or None.
    """

    method: str | None
    folds: int | None
    rows: int
    scores_mm: dict[str, float]
    candidates_mm: dict[str, float]
    chosen: str
    best_mm: float | None
    payload_folds_kg: list[float] = dataclasses.field(default_factory=list)
    prior_gate: dict[str, Any] | None = None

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
      on_prior: the model stands on the physics prior (its network fits the residual).
      blend: the kernel field blended with the chosen network (:mod:`cablecal.learn.blend`),
        or None.
    """

    model: FittedModel
    cv: CvReport
    train_pred_m: np.ndarray
    linear_cv_mm: float | None
    history: dict[str, Any]
    others: Mapping[str, FittedModel]
    on_prior: bool = False
    blend: KernelBlend | None = None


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


def _score(cands, s: Setup, prog: _Progress, loops, on_prior: bool) -> tuple[dict, ...]:
    """(best, scores, cv curves, CV networks, per-fold scores) of the candidates on the CV
    folds of ``s`` (defaults without CV), keyed by :class:`Candidate` (best, networks, per-fold
    scores) and by label (scores, curves); the CV networks of each iterative candidate at its
    chosen L2 (``cv_loops``); the best setting's MAE (mm) on every fold."""
    per_fold: dict[str, list[float]] = {}
    if s.folds is None:
        best, scores, curves, folds = defaults_without_cv(cands, s), {}, {}, {}
    else:
        best, scores, curves, folds = cv_loops(loops, s, prog.phase(s.loop_steps(loops)))
        per_fold = {k: v["fold_mae_mm"] for k, v in curves.items()}
        for c in cands:
            if c.closed_form:
                best[c.name], sc, per_fold[c.name] = cv_closed(c, s)
                scores.update(sc)

    def label(k: str) -> str:
        return f"{PHYSICS_ONLY}+{k}" if on_prior else k

    return (
        {Candidate(k, on_prior): v for k, v in best.items()},
        {label(k): v for k, v in scores.items()},
        {label(k): v for k, v in curves.items()},
        {Candidate(k, on_prior): v for k, v in folds.items()},
        {Candidate(k, on_prior): v for k, v in per_fold.items()},
    )


def _physics_only_mm(s: Setup, cv_mm: float | None, fold_mae_m: list[float]) -> float:
    """The score of "physics only" on the CV rows of the residual setup ``s`` (mm): the fold-
    weighted MAE of what the physics leaves (``fold_mae_m``, :func:`_physics_fold_mae_m`), or
    the identification's own CV score."""
    if s.folds is None:
        return float("nan")
    if cv_mm is not None:
        return float(cv_mm)
    pairs = zip(fold_mae_m, s.fold_weight, strict=True)
    return float(sum(fw * mae for mae, fw in pairs)) * 1e3


def _physics_fold_mae_m(s: Setup) -> list[float]:
    """What the physics leaves on each CV fold of the residual setup ``s`` (MAE, m)."""
    r = s.validation_m[s.idx]
    return [float(np.abs(r[va]).mean()) for va in s.folds]


def _physics_only_model(s: Setup) -> FittedModel:
    """A network that outputs 0 (zero output layer and post, output scaler mean 0)."""
    params = state_of(s.config, s.options.seed)
    params = with_output_layer(params, np.zeros_like(output_layer(params)))
    sx, se = s.cold
    zero = Scaler(mean=np.zeros_like(se.mean), std=se.std)
    post = np.zeros((1, n_post(s.config.n_in), 3), np.float32)
    stacked = stack_states([params])
    network = Network(s.config, s.graphdef, stacked, post, sx, zero)
    return FittedModel(Candidate(None, on_prior=True), {}, network, {})


def run_fit(
    x_m: np.ndarray,
    e_m: np.ndarray,
    *,
    src: Compensator | None,
    options: FitOptions,
    progress: ProgressFn | None = None,
    also: tuple[str, ...] = (),
    prior_m: np.ndarray | None = None,
    prior_cv_mm: float | None = None,
    prior_val_m: np.ndarray | None = None,
) -> FitResult:
    """Score the candidates by CV, fit the chosen one on all rows (see module docstring).

    Args:
      x_m: (N, C) inputs: reached positions (m), and for a payload-aware fit (C = 4) the
        payload (kg) of each row.  e_m: (N, 3) errors target - measured (m).
      src: the source model (warm start) or None (from scratch).
      options: the fit options (``transfer`` is used only with ``src``).
      progress: ``progress(done, total, info)``.
      also: further candidates to fit on all rows (learning curves), see ``FitResult.others``.
      prior_m: (N, 3) a physics prior's error on the rows (m), or None. With it the candidates
        are scored twice, on ``e_m`` and on the residual ``e_m - prior_m`` (named
        ``physics+NAME``), and "physics only" (``physics``) joins them; the chosen model's
        ``prior`` says whether it stands on the prior (:mod:`cablecal.learn.prior`).
      prior_cv_mm: the score of "physics only" when the physics was identified on these rows
        (its own CV); None: scored on the CV rows.
      prior_val_m: (N, 3) what the physics leaves on each row when that row was held out of
        the physics' own fit (m), or None: the ``physics+NAME`` candidates are validated on it
        (and trained on ``e_m - prior_m``), so a physics fitted on these rows does not flatter
        them.

    Returns:
      The :class:`FitResult`.

    Raises:
      NumericalError: the fit diverged.
    """
    s = Setup.make(x_m, e_m, src, options)
    cands = candidates(options.transfer, src is not None, payload_aware=reads_payload(x_m.shape[1]))
    loops = [c for c in cands if not c.closed_form]
    runs = 1 if prior_m is None else 2
    prog = _Progress(progress, runs * s.loop_steps(loops) + s.final_steps(cands[0]))
    best, scores, curves, fold_nets, per_fold = _score(cands, s, prog, loops, on_prior=False)
    history: dict[str, Any] = {"cv": curves}
    setups = {c: s for c in best}
    if prior_m is not None:
        sr = Setup.make(x_m, e_m - prior_m, src, options)
        if prior_val_m is not None:
            sr = dataclasses.replace(sr, e_val_m=np.asarray(prior_val_m, np.float64))
        b2, sc2, cu2, _, pf2 = _score(cands, sr, prog, loops, on_prior=True)
        scores.update(sc2)
        history["cv"].update(cu2)
        setups.update({c: sr for c in b2})
        if s.folds is not None:
            best.update(b2)
            per_fold.update(pf2)
            alone = Candidate(None, on_prior=True)
            fold_mae_m = _physics_fold_mae_m(sr)
            best[alone] = (_physics_only_mm(sr, prior_cv_mm, fold_mae_m), {})
            per_fold[alone] = [mae * 1e3 for mae in fold_mae_m]
            scores[alone.label] = best[alone][0]
            setups[alone] = sr
        else:  # too few rows to choose: the physics with the safest residual
            best = b2
    chosen = min(best, key=lambda c: best[c][0] if np.isfinite(best[c][0]) else np.inf)
    gate = None  # a candidate on the prior must beat the best plain one beyond the CV's noise
    if prior_m is not None and s.folds is not None:
        chosen, gate = gate_prior(
            chosen, {c: v[0] for c, v in best.items()}, per_fold, s.fold_weight
        )

    def fit(c: Candidate, prog_fn: ProgressFn | None) -> FittedModel:
        if c.strategy is None:
            return _physics_only_model(setups[c])
        fm = fit_members(STRATEGY_TABLE[c.strategy], best[c][1], setups[c], prog_fn)
        return dataclasses.replace(fm, candidate=c)

    steps = 0 if chosen.strategy is None else s.final_steps(chosen.strategy)
    model = fit(chosen, prog.phase(steps))
    others = {c.label: fit(c, None) for c in best if c.label in also and c != chosen}
    others[chosen.label] = model
    train_pred = model.error_m(x_m) + (prior_m if chosen.on_prior else 0.0)
    blend = None  # fold_nets holds the iterative candidates of the run without the prior
    if chosen in fold_nets and eligible(s, STRATEGY_TABLE[chosen.strategy], chosen.on_prior):
        blend = choose_blend(s, STRATEGY_TABLE[chosen.strategy], fold_nets[chosen])
    if blend is not None:
        train_pred = train_pred + blend.weight * (blend.kernel.error_m(x_m) - train_pred)
    if not np.all(np.isfinite(train_pred)):
        raise NumericalError("fit diverged (NaN/inf weights); nothing was written")
    history["final"] = model.history
    cv = CvReport(
        method=s.cv_method,
        folds=len(s.folds) if s.folds is not None else None,
        rows=len(s.idx) if s.folds is not None else 0,
        scores_mm=scores,
        candidates_mm={c.label: best[c][0] for c in best},
        chosen=chosen.label,
        best_mm=best[chosen][0] if s.folds is not None else None,
        payload_folds_kg=list(s.payload_folds_kg),
        prior_gate=None if gate is None else gate.to_dict(),
    )
    lin = linear_cv(s) if s.folds is not None else None
    return FitResult(model, cv, train_pred, lin, history, others, chosen.on_prior, blend)


def better_of(a: FitResult, b: FitResult, prefix: str) -> tuple[FitResult, bool]:
    """The result with the lower CV score (``a`` on a tie or without CV), its CV report
    holding both sets of scores (``b``'s keys prefixed), and whether it is ``b``."""
    take_b = a.cv.best_mm is not None and b.cv.best_mm is not None and b.cv.best_mm < a.cv.best_mm
    keep, other = (b, a) if take_b else (a, b)
    tag = (lambda k: prefix + k) if take_b else (lambda k: k)
    tag_other = (lambda k: k) if take_b else (lambda k: prefix + k)
    cv = dataclasses.replace(
        keep.cv,
        scores_mm={
            **{tag_other(k): v for k, v in other.cv.scores_mm.items()},
            **{tag(k): v for k, v in keep.cv.scores_mm.items()},
        },
        candidates_mm={
            **{tag_other(k): v for k, v in other.cv.candidates_mm.items()},
            **{tag(k): v for k, v in keep.cv.candidates_mm.items()},
        },
        chosen=tag(keep.cv.chosen),
    )
    return dataclasses.replace(keep, cv=cv), take_b
