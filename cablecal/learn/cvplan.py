"""Cross-validation of the candidate strategies: one batched training run for all iterative
candidates, exact per-fold solves for the closed-form ones, and the linear baseline's score.

Every step reads one :class:`cablecal.learn.setup.Setup` (rows, scalers, folds, budgets).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from cablecal.learn.problem import Problem
from cablecal.learn.schedule import (
    CV_PATIENCE,
)
from cablecal.learn.setup import Setup
from cablecal.learn.source import source_member
from cablecal.learn.strategies import SourceView, Strategy
from cablecal.learn.trainloop import run_loop
from cablecal.models.linear import fit_linear
from cablecal.models.mlp import stack_states, state_of
from cablecal.progress import ProgressFn

__all__ = ["cv_loops", "cv_closed", "defaults_without_cv", "linear_cv", "score_name"]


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
) -> tuple[dict[str, tuple[float, dict[str, Any]]], dict[str, float], dict[str, Any], dict]:
    """Score every iterative candidate x L2 strength x fold in one training run.

    Returns:
      (best, scores, history, fold_params): best[name] = (OOF MAE mm, {"l2", "steps"}); every
      score by :func:`score_name`; per-candidate OOF curves (L, C + 1) for ``history.json``;
      fold_params[name]: the (k, ...) stacked weights of the candidate's CV networks at its
      chosen L2 as they ended (fold j's network held out fold j's rows).
    """
    if not loops:
        return {}, {}, {}, {}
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
    params, hist = run_loop(
        s.graphdef,
        Problem(
            stack_states(p0),
            stack_states(anc),
            jax.tree.map(lambda a: np.float32(1.0), p0[0]),
            np.concatenate(xs),
            np.concatenate(ys),
            np.tile(~fm, (sum(sizes), 1)).astype(np.float64),
            np.concatenate(lams),
        ),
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
    best, scores, curves, fold_params, col = {}, {}, {}, {}, 0
    for st, size in zip(loops, sizes, strict=True):
        grid = (o.l2,) if o.l2 is not None else st.grid
        oof = _oof(v[:, col : col + size * k], s.fold_weight)
        first = col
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
        lo = first + list(map(float, grid)).index(lm) * k
        fold_params[st.name] = jax.tree.map(lambda a, lo=lo: np.asarray(a)[lo : lo + k], params)
        per_fold = v[res[lm][1] // spec.chunk, lo : lo + k]  # the chosen L2 at its best chunk
        curves[st.name] = {
            "l2": list(grid),
            "oof_mae_mm": oof.tolist(),
            "chunk": spec.chunk,
            "fold_mae_mm": np.where(np.isfinite(per_fold), per_fold, np.inf).tolist(),
        }
    return best, scores, curves, fold_params


def _rows(v: SourceView, mask: np.ndarray) -> SourceView:
    return SourceView(v.xn[mask], v.fn[mask], v.h[mask], v.b0)


def cv_closed(
    st: Strategy, s: Setup
) -> tuple[tuple[float, dict[str, Any]], dict[str, float], list[float]]:
    """Out-of-fold MAE (mm) of a closed-form candidate for every value of its grid.

    Returns:
      ((best MAE mm, {hyper: value}), scores by :func:`score_name`, the best value's MAE (mm)
      on each fold).
    """
    view = s.source_view(0, s.idx)
    yn = s.warm[1].transform(s.e_m[s.idx])
    yv = s.warm[1].transform(s.validation_m[s.idx])
    std = s.warm[1].std
    scores: dict[str, float] = {}
    per_fold: dict[str, list[float]] = {}
    for value in st.grid:
        total, per_fold[score_name(st, value)] = 0.0, []
        for va, fw in zip(s.folds, s.fold_weight, strict=True):
            coef = st.solve(_rows(view, ~va), yn[~va], value, None)
            err = st.predict(_rows(view, va), coef) - yv[va]
            mae = float((np.abs(err) * std).mean())
            total += fw * mae
            per_fold[score_name(st, value)].append(mae * 1e3)
        scores[score_name(st, value)] = total * 1e3
    value = min(st.grid, key=lambda q: scores[score_name(st, q)])
    hyper = {st.hyper: float(value)} if st.hyper else {}
    return (scores[score_name(st, value)], hyper), scores, per_fold[score_name(st, value)]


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
