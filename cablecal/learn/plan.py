"""The numerical core of ``fit``: candidates scored by k-fold CV, then one final (ensemble) fit.

Candidates: ``scratch`` (an L2 prior strength grid; early stopping by CV), and with a source
model ``offset``, ``affine`` (ridge grid), ``head`` and ``full`` (grid of prior strengths pulling
towards the source weights; early stopping by CV). Every score is the out-of-fold per-axis MAE
(mm) on the same folds of the training rows; ``auto`` takes the smallest.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import NumericalError
from cablecal.learn.closedform import (
    compose_post,
    cv_closed_form,
    fit_affine,
    fit_offset,
    make_folds,
)
from cablecal.learn.model import N_POST, ModelConfig, Scaler, create_model, fit_linear
from cablecal.learn.modeldir import Compensator, _predict
from cablecal.learn.schedule import (
    CV_MAX_ROWS,
    SCRATCH_L2_GRID,
    TRANSFER_L2_GRID,
    cv_folds,
    default_ensemble,
    iteration_budget,
    member_row_weights,
)
from cablecal.learn.trainloop import LoopSpec, run_loop

__all__ = ["DEFAULT_HIDDEN", "graphdef_of", "run_fit"]

DEFAULT_HIDDEN = (64, 64)
CHUNK = 50
LINESEARCH = "backtracking"
ProgressFn = Callable[[int, int, dict[str, Any]], None]


def _stack_state(states: list[Any]) -> Any:
    return jax.tree.map(lambda *a: jnp.stack(a), *states)


def _member(params: Any, i: int) -> Any:
    return jax.tree.map(lambda a: a[i], params)


def _tree_mask(one: Any, head_only: bool) -> Any:
    """Per-leaf 0/1 trainable mask: all ones, or the last layer only."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(one)
    layer = [int(getattr(p[1], "key", 0)) for p, _ in leaves]
    last = max(layer)
    flags = [1.0 if (not head_only or li == last) else 0.0 for li in layer]
    return jax.tree_util.tree_unflatten(treedef, [jnp.float32(f) for f in flags])


class _Progress:
    """Overall done/total across the CV and final phases."""

    def __init__(self, fn: ProgressFn | None, total: int) -> None:
        self.fn, self.total, self.offset = fn, total, 0

    def phase(self, steps: int) -> ProgressFn | None:
        if self.fn is None:
            return None
        off = self.offset
        self.offset += steps

        def cb(done: int, total: int, info: dict[str, Any]) -> None:
            self.fn(off + done, max(self.total, off + total), info)  # type: ignore[misc]

        return cb


def _loop_cv(kind, cfg, p_start, xn, yn, fmask, lams, spec, seed, out_std, prog):
    """CV of a loop candidate: returns {lam: (mm, steps)} and the OOF curve (L, C+1)."""
    k = fmask.shape[0]
    m = len(lams) * k
    params0 = _stack_state([p_start] * m)
    anchor = params0 if kind != "scratch" else jax.tree.map(jnp.zeros_like, params0)
    tmask = _tree_mask(p_start, head_only=(kind == "head"))
    w = np.tile(~fmask, (len(lams), 1)).astype(np.float64)
    wv = np.tile(fmask, (len(lams), 1)).astype(np.float64)
    lam = np.repeat(np.asarray(lams, dtype=np.float64), k)
    _, hist = run_loop(
        graphdef_of(cfg),
        params0,
        anchor,
        tmask,
        xn,
        yn,
        w,
        lam,
        spec,
        seed=seed,
        w_val=wv,
        out_std=out_std,
        progress=prog,
        phase=f"cv {kind}",
    )
    cnt = fmask.sum(axis=1).astype(np.float64)
    v = hist["val_mae_mm"].reshape(-1, len(lams), k)
    oof = np.einsum("clk,k->lc", v, cnt) / cnt.sum()  # (L, C+1)
    oof = np.where(np.isfinite(oof), oof, np.inf)
    if kind == "scratch":
        oof[:, 0] = np.inf  # an untrained random network is not a candidate
    res = {}
    for i, lm in enumerate(lams):
        c = int(np.argmin(oof[i]))
        res[float(lm)] = (float(oof[i, c]), c * spec.chunk)
    return res, oof


_GRAPHDEFS: dict[ModelConfig, Any] = {}


def graphdef_of(cfg: ModelConfig) -> Any:
    """The (cached) NNX graphdef of an architecture."""
    if cfg not in _GRAPHDEFS:
        from flax import nnx

        _GRAPHDEFS[cfg] = nnx.split(create_model(cfg, 0))[0]
    return _GRAPHDEFS[cfg]


def _state_of(cfg: ModelConfig, seed: int) -> Any:
    from flax import nnx

    return nnx.split(create_model(cfg, seed))[1]


def run_fit(
    *,
    x_m: np.ndarray,
    e_m: np.ndarray,
    src: Compensator | None,
    req_cfg: ModelConfig | None,
    transfer: str,
    seed: int,
    epochs: int | None,
    ensemble: int | None,
    loss: str,
    optimizer: str,
    l2: float | None,
    folds: int | None,
    lr: float = 1e-3,
    batch: int | None = None,
    progress: ProgressFn | None = None,
    also: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """Score the candidates by CV, fit the chosen one on all rows (see module docstring).

    Args:
      x_m: (N, 3) reached positions (m).  e_m: (N, 3) errors target - measured (m).
      src: the source model (warm start) or None.  req_cfg: architecture for scratch.
      transfer: "scratch" (no source) or one of auto/full/head/offset/affine.
      seed, epochs, ensemble, loss, optimizer, l2, folds, lr, batch: see ``train.fit_model``.
      progress: ``progress(done, total, info)``.
      also: further candidates to fit on all rows (learning curves); see ``others``.

    Returns:
      Dict: params (K, ...), post (K, 7, 3), config, graphdef, in_scaler, out_scaler, strategy,
      hyper, cv, history, train_pred_m (N, 3), linear_cv_mm, and ``others``: {candidate: the
      same fitted-model keys} for the chosen one and every candidate of ``also``.
    """
    n = len(x_m)
    warm = src is not None
    cfg = src.config if warm else (req_cfg or ModelConfig(DEFAULT_HIDDEN))
    sc_scratch = (Scaler.fit(x_m), Scaler.fit(e_m, floor=1e-5))
    sc_warm = (src.in_scaler, src.out_scaler) if warm else sc_scratch
    if not warm:
        cands = ["scratch"]
    elif transfer == "auto":
        cands = ["offset", "affine", "head", "full", "scratch"]
    else:
        cands = [transfer]
    k = min(folds or cv_folds(n), n)
    do_cv = n >= 4 and k >= 2
    rng = np.random.default_rng([seed, 3])
    cv_rows = np.sort(rng.choice(n, CV_MAX_ROWS, replace=False)) if n > CV_MAX_ROWS else None
    idx = np.arange(n) if cv_rows is None else cv_rows
    fmask = make_folds(len(idx), k, seed) if do_cv else None
    budget = iteration_budget(n, optimizer, epochs, warm=False)
    budget_w = iteration_budget(n, optimizer, epochs, warm=True)
    cv_budget = budget if n <= 200 or epochs is not None else min(budget, 1000)

    def spec_for(steps: int) -> LoopSpec:
        return LoopSpec(
            optimizer=optimizer,
            loss=loss,
            steps=max(steps, 1),
            chunk=min(CHUNK, max(steps, 1)),
            lr=lr,
            batch=batch,
            linesearch=LINESEARCH,
        )

    loop_c = [c for c in cands if c in ("scratch", "full", "head")]
    total = sum(cv_budget if c == "scratch" else budget_w for c in loop_c) if do_cv else 0
    total += budget if "scratch" in cands else budget_w
    prog = _Progress(progress, total)
    scores: dict[str, float] = {}
    best: dict[str, tuple[float, dict[str, Any]]] = {}
    history: dict[str, Any] = {"cv": {}}
    src_p = _member(src.params, 0) if warm else None

    def xs_ys(sc):
        return sc[0].transform(x_m), sc[1].transform(e_m)

    if do_cv:
        for c in cands:
            sc = sc_scratch if c == "scratch" else sc_warm
            xn, yn = xs_ys(sc)
            xv, yv = xn[idx], yn[idx]
            if c in ("offset", "affine"):
                fn = np.asarray(
                    _predict(
                        graphdef_of(cfg),
                        src.params,
                        jnp.asarray(src.post),
                        jnp.asarray(xv, jnp.float32),
                    )
                )[0].astype(np.float64)
                cf = cv_closed_form(xv, fn, yv, fmask, sc[1].std)
                for name, v in cf.items():
                    if name.startswith(c):
                        scores[name] = v
                names = [nm for nm in cf if nm.startswith(c)]
                nm = min(names, key=lambda s: cf[s])
                hyper = {} if c == "offset" else {"ridge": float(nm.split("=")[1].rstrip("]"))}
                best[c] = (cf[nm], hyper)
                continue
            lams = (
                (l2,)
                if l2 is not None
                else (SCRATCH_L2_GRID if c == "scratch" else TRANSFER_L2_GRID)
            )
            start = _state_of(cfg, seed) if c == "scratch" else src_p
            steps = cv_budget if c == "scratch" else budget_w
            res, oof = _loop_cv(
                c,
                cfg,
                start,
                xv,
                yv,
                fmask,
                lams,
                spec_for(steps),
                seed,
                sc[1].std,
                prog.phase(steps),
            )
            for lm, (v, _st) in res.items():
                scores[f"{c}[l2={lm:g}]"] = v
            lm = min(res, key=lambda q: res[q][0])
            v, st = res[lm]
            if epochs is None and c == "scratch" and st >= cv_budget and cv_budget < budget:
                st = budget  # still improving at the end of the CV budget
            if epochs is not None:
                st = int(epochs)
            best[c] = (v, {"l2": lm, "steps": int(st)})
            history["cv"][c] = {
                "l2": list(lams),
                "oof_mae_mm": oof.tolist(),
                "chunk": spec_for(steps).chunk,
            }
    else:
        for c in cands:
            if c == "scratch":
                best[c] = (float("nan"), {"l2": l2 if l2 is not None else 0.1, "steps": budget})
            elif c in ("full", "head"):
                best[c] = (float("nan"), {"l2": l2 if l2 is not None else 10.0, "steps": budget_w})
            else:
                best[c] = (float("nan"), {} if c == "offset" else {"ridge": 30.0})
        if transfer == "auto":
            best = {"offset": best["offset"]}  # too few rows to choose: the safest candidate
    order = [c for c in cands if c in best]
    chosen = min(order, key=lambda c: best[c][0] if np.isfinite(best[c][0]) else np.inf)
    kk = (
        int(ensemble)
        if ensemble is not None
        else default_ensemble(n, src.ensemble if warm else None)
    )
    distinct = min(src.ensemble, kk) if warm else kk
    gd = graphdef_of(cfg)

    def final(c: str, report: bool) -> dict[str, Any]:
        hyper = best[c][1]
        sc = sc_scratch if c == "scratch" else sc_warm
        xn, yn = xs_ys(sc)
        final_hist: dict[str, Any] = {}
        if c in ("offset", "affine"):
            params = _stack_state([_member(src.params, i % src.ensemble) for i in range(kk)])
            posts = []
            wb = member_row_weights(n, kk, seed, distinct)
            for i in range(kk):
                pi = np.asarray(src.post[i % src.ensemble], dtype=np.float64)
                full = np.asarray(
                    _predict(
                        gd,
                        _stack_state([_member(params, i)]),
                        jnp.asarray(pi[None], jnp.float32),
                        jnp.asarray(xn, jnp.float32),
                    )
                )[0].astype(np.float64)
                if c == "offset":
                    w = fit_offset(full, yn, wb[i])
                else:
                    w = fit_affine(xn, full, yn, hyper["ridge"], wb[i])
                posts.append(compose_post(pi, w))
            post = np.stack(posts)
        else:
            steps = int(hyper["steps"])
            if c == "scratch":
                params0 = _stack_state([_state_of(cfg, seed + i) for i in range(kk)])
                anchor = jax.tree.map(jnp.zeros_like, params0)
                w = np.ones((kk, n))
            else:
                params0 = _stack_state([_member(src.params, i % src.ensemble) for i in range(kk)])
                anchor = params0
                w = member_row_weights(n, kk, seed, distinct)
            post = np.zeros((kk, N_POST, 3))
            params = params0
            if steps > 0:
                tmask = _tree_mask(_member(params0, 0), head_only=(c == "head"))
                lam = np.full(kk, float(hyper["l2"]))
                cb = None
                if report:
                    prog.total = prog.offset + steps
                    cb = prog.phase(steps)
                params, h = run_loop(
                    gd,
                    params0,
                    anchor,
                    tmask,
                    xn,
                    yn,
                    w,
                    lam,
                    spec_for(steps),
                    seed=seed,
                    progress=cb,
                    phase="fit",
                )
                final_hist = {"step": h["step"].tolist(), "loss": h["loss"].tolist()}
                if not np.all(np.isfinite(h["loss"])):
                    raise NumericalError(
                        "fit diverged (NaN/inf loss); nothing was written. Try the default "
                        "optimizer (lbfgs), a smaller --lr or check the data for outliers"
                    )
        pred = np.asarray(
            _predict(gd, params, jnp.asarray(post, jnp.float32), jnp.asarray(xn, jnp.float32))
        ).astype(np.float64)
        train_pred = sc[1].inverse(pred).mean(axis=0)
        if not np.all(np.isfinite(train_pred)) or not all(
            bool(jnp.all(jnp.isfinite(a))) for a in jax.tree.leaves(params)
        ):
            raise NumericalError("fit diverged (NaN/inf weights); nothing was written")
        return {
            "params": params,
            "post": post,
            "in_scaler": sc[0],
            "out_scaler": sc[1],
            "hyper": hyper,
            "history": final_hist,
            "train_pred_m": train_pred,
            "config": cfg,
            "graphdef": gd,
        }

    res = final(chosen, True)
    others = {c: final(c, False) for c in (also or ()) if c in best and c != chosen}
    others[chosen] = res
    final_hist = res["history"]
    lin_cv = None
    if do_cv:
        tot, cnt = 0.0, 0
        for v in fmask:
            lin = fit_linear(x_m[idx][~v], e_m[idx][~v])
            err = e_m[idx][v] - lin.error_m(x_m[idx][v])
            tot, cnt = tot + float(np.abs(err).sum()), cnt + err.size
        lin_cv = tot / cnt * 1e3
    history["final"] = final_hist
    cv = {
        "method": f"{k}-fold" if do_cv else None,
        "repeats": 1 if do_cv else None,
        "folds": k if do_cv else None,
        "rows": int(len(idx)) if do_cv else 0,
        "scores_mm": scores,
        "candidates_mm": {c: best[c][0] for c in best},
        "chosen": chosen,
        "best_mm": best[chosen][0] if do_cv else None,
    }
    return dict(res, strategy=chosen, cv=cv, history=history, linear_cv_mm=lin_cv, others=others)
