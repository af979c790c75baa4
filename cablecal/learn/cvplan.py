"""Cross-validation of the candidate strategies: one batched training run for all iterative
candidates, exact per-fold solves for the closed-form ones, and the linear baseline's score.

:class:`Setup` holds what every step of a fit reads: the rows, the scalers, the folds and the
budgets chosen by :mod:`cablecal.learn.schedule`. With the payloads of the rows (a
payload-aware fit) the folds also hold out interior payloads (:mod:`cablecal.learn.payload`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from cablecal.learn.members import source_member, source_view
from cablecal.learn.model import (
    ModelConfig,
    Scaler,
    fit_linear,
    graphdef_of,
    stack_states,
    state_of,
)
from cablecal.learn.modeldir import Compensator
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
    CV_PATIENCE,
    cv_folds,
    default_ensemble,
    iteration_budget,
    make_folds,
)
from cablecal.learn.strategies import SourceView, Strategy, cold_strategy
from cablecal.learn.trainloop import LoopSpec, run_loop
from cablecal.progress import ProgressFn

__all__ = ["Setup", "cv_loops", "cv_closed", "defaults_without_cv", "linear_cv", "score_name"]

CHUNK = 50
"""Iterations per jitted call (validation and progress are recorded between calls)."""


@dataclasses.dataclass(frozen=True)
class Setup:
    """The data and choices shared by every step of one fit.

    Attributes:
      x_m: (N, C) training inputs: reached positions (m), then the payload (kg) when C = 4.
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
            basis = cold_strategy(n_in == 4).payload_basis
            if basis:
                nodes = np.asarray(payload_nodes(x_m[:, 3])) / cold[0].std[3]
                cfg = dataclasses.replace(cfg, payload_basis=basis, payload_nodes=tuple(nodes))
        k = min(o.folds or cv_folds(n), n)
        rng = np.random.default_rng([o.seed, 3])
        idx = np.sort(rng.choice(n, CV_MAX_ROWS, replace=False)) if n > CV_MAX_ROWS else None
        idx = np.arange(n) if idx is None else idx
        folds = make_folds(len(idx), k, o.seed) if n >= 4 and k >= 2 else None
        held, held_kg = payload_folds(x_m[idx, 3]) if n_in == 4 else (None, [])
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
        from cablecal.learn.strategies import STRATEGY_TABLE

        st = STRATEGY_TABLE[s] if isinstance(s, str) else s
        return 0 if st.closed_form else (self.budget_warm if st.warm else self.budget)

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


def score_name(s: Strategy, value: float) -> str:
    """Key of one CV score, e.g. ``scratch[l2=0.1]``, ``affine[ridge=10]``, ``offset``."""
    return s.name if not s.hyper else f"{s.name}[{s.hyper}={value:g}]"


def _oof(v: np.ndarray, fold_weight: np.ndarray) -> np.ndarray:
    """(C + 1, L * k) per-fold validation MAE -> (L, C + 1) CV score (folds weighted by
    ``fold_weight``: by their rows, the plain out-of-fold MAE, without payload folds)."""
    k = len(fold_weight)
    oof = np.einsum("clk,k->lc", v.reshape(v.shape[0], -1, k), fold_weight)
    return np.where(np.isfinite(oof), oof, np.inf)


def cv_loops(
    loops: list[Strategy], s: Setup, progress: ProgressFn | None
) -> tuple[dict[str, tuple[float, dict[str, Any]]], dict[str, float], dict[str, Any]]:
    """Score every iterative candidate x L2 strength x fold in one training run.

    Returns:
      (best, scores, history): best[name] = (OOF MAE mm, {"l2", "steps"}); every score by
      :func:`score_name`; per-candidate OOF curves (L, C + 1) for ``history.json``.
    """
    if not loops:
        return {}, {}, {}
    o, fm = s.options, s.folds
    k = fm.shape[0]
    steps = s.loop_steps(loops)
    spec = s.spec(steps)
    p0, anc, xs, ys, stds, lams, sizes, budgets, family = [], [], [], [], [], [], [], [], []
    for i, st in enumerate(loops):
        grid = (o.l2,) if o.l2 is not None else st.grid
        start = source_member(s.src, 0) if st.from_source else state_of(s.config, o.seed)
        xn, _ = s.standardised(st)
        m = len(grid) * k
        p0 += [start] * m
        anc += [start if st.from_source else jax.tree.map(np.zeros_like, start)] * m
        xs.append(np.repeat(xn[s.idx][None], m, 0))
        ys.append(np.tile(s.fold_targets(st), (len(grid), 1, 1)))  # networks: L2 x fold
        stds.append(np.repeat(s.scalers(st)[1].std[None], m, 0))
        lams.append(np.repeat(np.asarray(grid, np.float64), k))
        sizes.append(len(grid))
        budgets.append(np.full(m, s.cv_steps(st)))
        family.append(np.full(m, i))
    nm = sum(sizes) * k
    _, hist = run_loop(
        s.graphdef,
        stack_states(p0),
        stack_states(anc),
        jax.tree.map(lambda a: np.float32(1.0), p0[0]),
        np.concatenate(xs),
        np.concatenate(ys),
        np.tile(~fm, (sum(sizes), 1)).astype(np.float64),
        np.concatenate(lams),
        spec,
        seed=o.seed,
        w_val=np.tile(fm, (sum(sizes), 1)).astype(np.float64),
        out_std=np.concatenate(stds),
        progress=progress,
        phase="cv",
        patience=CV_PATIENCE,
        group=k,  # one group per candidate x L2 value: each stops on its own
        budget=np.concatenate(budgets),
        rivals=np.concatenate(family),  # an L2 value behind a weaker one stops (Rivals)
        score_weight=np.tile(s.fold_weight, sum(sizes)),
    )
    v = hist["val_mae_mm"]
    assert v.shape[1] == nm
    best, scores, curves, col = {}, {}, {}, 0
    for st, size in zip(loops, sizes, strict=True):
        grid = (o.l2,) if o.l2 is not None else st.grid
        oof = _oof(v[:, col : col + size * k], s.fold_weight)
        col += size * k
        own = s.cv_steps(st) // spec.chunk
        oof[:, own + 1 :] = np.inf  # a candidate is judged within its own budget
        if not st.from_source:
            oof[:, 0] = np.inf  # an untrained random network is not a candidate
        res = {
            float(lm): (float(oof[i].min()), int(np.argmin(oof[i])) * spec.chunk)
            for i, lm in enumerate(grid)
        }
        for lm, (mm, _) in res.items():
            scores[score_name(st, lm)] = mm
        lm = min(res, key=lambda q: res[q][0])
        mm, at = res[lm]
        if o.epochs is None and not st.warm and at >= s.cv_budget and s.cv_budget < s.budget:
            at = s.budget  # still improving at the end of the CV budget
        if o.epochs is not None:
            at = int(o.epochs)
        best[st.name] = (mm, {"l2": lm, "steps": int(at)})
        curves[st.name] = {"l2": list(grid), "oof_mae_mm": oof.tolist(), "chunk": spec.chunk}
    return best, scores, curves


def _rows(v: SourceView, mask: np.ndarray) -> SourceView:
    return SourceView(v.xn[mask], v.fn[mask], v.h[mask], v.b0)


def cv_closed(st: Strategy, s: Setup) -> tuple[tuple[float, dict[str, Any]], dict[str, float]]:
    """Out-of-fold MAE (mm) of a closed-form candidate for every value of its grid.

    Returns:
      ((best MAE mm, {hyper: value}), scores by :func:`score_name`).
    """
    view = source_view(s, 0, s.idx)
    yn = s.warm[1].transform(s.e_m[s.idx])
    yv = s.warm[1].transform(s.validation_m[s.idx])
    std = s.warm[1].std
    scores: dict[str, float] = {}
    for value in st.grid:
        total = 0.0
        for va, fw in zip(s.folds, s.fold_weight, strict=True):
            coef = st.solve(_rows(view, ~va), yn[~va], value, None)
            err = st.predict(_rows(view, va), coef) - yv[va]
            total += fw * float((np.abs(err) * std).mean())
        scores[score_name(st, value)] = total * 1e3
    value = min(st.grid, key=lambda q: scores[score_name(st, q)])
    return (scores[score_name(st, value)], {st.hyper: float(value)} if st.hyper else {}), scores


def defaults_without_cv(
    cands: tuple[Strategy, ...], s: Setup
) -> dict[str, tuple[float, dict[str, Any]]]:
    """Too few rows to cross-validate: each candidate's default; ``auto`` keeps only the first."""
    best = {}
    for st in cands:
        hyper: dict[str, Any] = {st.hyper: st.default} if st.hyper else {}
        if st.hyper == "l2" and s.options.l2 is not None:
            hyper["l2"] = s.options.l2
        if not st.closed_form:
            hyper["steps"] = s.final_steps(st)
        best[st.name] = (float("nan"), hyper)
    if len(cands) > 1:  # auto: the safest candidate
        best = {cands[0].name: best[cands[0].name]}
    return best


def linear_cv(s: Setup) -> float:
    """CV per-axis MAE (mm) of the linear baseline on the CV folds (weighted as the others)."""
    x, e = s.x_m[s.idx], s.e_m[s.idx]
    tot = 0.0
    for va, fw in zip(s.folds, s.fold_weight, strict=True):
        lin = fit_linear(x[~va], e[~va])
        tot += fw * float(np.abs(e[va] - lin.error_m(x[va])).mean())
    return tot * 1e3
