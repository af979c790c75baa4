"""Jitted, vmapped training loops: many small networks fitted at once (folds x L2 weights,
ensemble members), full-batch L-BFGS or minibatch Adam, in chunks of ``lax.scan`` steps.

Objective of one network (standardised units, rows weighted by ``w`` >= 0)::

    J(p) = sum_i w_i rho(net_p(x_i) - y_i) / (3 sum_i w_i)  +  lam / sum_i w_i * |m * (p - a)|^2

``rho`` is r^2 (``l2``) or |r| (``l1``; smoothed as sqrt(r^2 + d^2) - d, d = 1e-3, for L-BFGS);
``a`` is the anchor (0 from scratch, the source weights for a warm start) and ``m`` the
trainable mask (1 for trainable leaves, 0 for frozen ones). Dividing the penalty by the data
weight makes ``lam`` a prior strength that keeps its meaning from 20 rows to 20,000.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from cablecal.learn.model import apply_network

__all__ = ["LoopSpec", "run_loop"]

L1_SMOOTH = 1e-3


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """Static description of a training loop.

    Attributes:
      optimizer: "lbfgs" (full batch) or "adam".
      loss: "l2" or "l1".
      steps: L-BFGS iterations or Adam epochs.
      chunk: steps per jitted call (progress and validation are reported between chunks).
      lr: Adam learning rate (cosine-decayed to 1% over ``steps`` when ``decay``).
      batch: Adam minibatch size (None: full batch).
      decay: use a cosine learning-rate decay with Adam.
      linesearch: L-BFGS line search, "zoom" (strong Wolfe) or "backtracking" (cheaper).
    """

    optimizer: str = "lbfgs"
    loss: str = "l2"
    steps: int = 1000
    chunk: int = 50
    lr: float = 1e-3
    batch: int | None = None
    decay: bool = True
    linesearch: str = "zoom"


def _rho(r: jax.Array, loss: str, smooth: bool) -> jax.Array:
    if loss == "l2":
        return r * r
    if smooth:
        return jnp.sqrt(r * r + L1_SMOOTH**2) - L1_SMOOTH
    return jnp.abs(r)


def _objective(graphdef, spec: LoopSpec, p, anchor, tmask, x, y, w, lam, smooth=True):
    p_eff = jax.tree.map(lambda a, m: m * a + (1.0 - m) * jax.lax.stop_gradient(a), p, tmask)
    r = apply_network(graphdef, p_eff, x) - y
    sw = jnp.maximum(jnp.sum(w), 1e-12)
    data = jnp.sum(w[:, None] * _rho(r, spec.loss, smooth)) / (3.0 * sw)
    sq = jax.tree.map(lambda a, b, m: m * jnp.sum((a - b) ** 2), p, anchor, tmask)
    reg = sum(jax.tree.leaves(sq))
    return data + lam * reg / sw


@functools.lru_cache(maxsize=64)
def _make_chunk(graphdef, spec: LoopSpec, n_rows: int) -> tuple[Callable[..., Any], Any]:
    """jit(vmap(one chunk of ``spec.chunk`` steps)) over the model axis."""
    if spec.optimizer == "lbfgs":
        ls = None
        if spec.linesearch == "backtracking":
            ls = optax.scale_by_backtracking_linesearch(max_backtracking_steps=20, store_grad=True)
        tx = optax.lbfgs(linesearch=ls) if ls is not None else optax.lbfgs()
    else:
        sched = (
            optax.cosine_decay_schedule(spec.lr, _total_updates(spec, n_rows), alpha=0.01)
            if spec.decay
            else spec.lr
        )
        tx = optax.adam(sched, eps=1e-7)

    def one(p, s, key, anchor, tmask, x, y, w, lam):
        if spec.optimizer == "lbfgs":

            def fun(q):
                return _objective(graphdef, spec, q, anchor, tmask, x, y, w, lam)

            vg = optax.value_and_grad_from_state(fun)

            def step(carry, _):
                q, st = carry
                val, g = vg(q, state=st)
                upd, st = tx.update(g, st, q, value=val, grad=g, value_fn=fun)
                return (optax.apply_updates(q, upd), st), val

            (p, s), vals = jax.lax.scan(step, (p, s), None, length=spec.chunk)
            return p, s, key, vals[-1]

        bsz = n_rows if spec.batch is None else min(spec.batch, n_rows)
        nb = -(-n_rows // bsz)
        # Adam runs on one flat parameter vector: far fewer tiny ops per step on CPU.
        flat, unravel = ravel_pytree(p)
        af = ravel_pytree(anchor)[0]
        mf = ravel_pytree(jax.tree.map(lambda m, a: m * jnp.ones_like(a), tmask, p))[0]

        def fobj(z, xb, yb, wb):
            z_eff = mf * z + (1.0 - mf) * jax.lax.stop_gradient(z)
            r = apply_network(graphdef, unravel(z_eff), xb) - yb
            sw = jnp.maximum(jnp.sum(wb), 1e-12)
            data = jnp.sum(wb[:, None] * _rho(r, spec.loss, False)) / (3.0 * sw)
            return data + lam * jnp.sum(mf * (z - af) ** 2) / jnp.maximum(jnp.sum(w), 1e-12)

        def epoch(carry, _):
            q, st, k = carry
            k, sub = jax.random.split(k)
            perm = jax.random.permutation(sub, n_rows)
            perm = jnp.concatenate([perm, jnp.full((nb * bsz - n_rows,), -1, perm.dtype)])
            perm = perm.reshape(nb, bsz)
            ii = jnp.maximum(perm, 0)
            wb = w[ii] * (perm >= 0).astype(x.dtype)

            def batch(c, b):
                q2, st2 = c
                val, g = jax.value_and_grad(fobj)(q2, *b)
                upd, st2 = tx.update(g, st2, q2)
                return (optax.apply_updates(q2, upd), st2), val

            (q, st), vals = jax.lax.scan(batch, (q, st), (x[ii], y[ii], wb))
            return (q, st, k), jnp.mean(vals)

        (flat, s, key), vals = jax.lax.scan(epoch, (flat, s, key), None, length=spec.chunk)
        return unravel(flat), s, key, vals[-1]

    vm = jax.vmap(one, in_axes=(0, 0, 0, 0, None, None, None, 0, 0))
    return jax.jit(vm), tx


def _total_updates(spec: LoopSpec, n_rows: int) -> int:
    bsz = n_rows if spec.batch is None else min(spec.batch, n_rows)
    return max(1, spec.steps * -(-n_rows // bsz))


@functools.partial(jax.jit, static_argnums=0)
def _val_mae(graphdef, params, x, y, wv):
    """(M,) weighted mean |error| per model on rows weighted by wv (M, N), standardised."""

    def one(p, w):
        r = jnp.abs(apply_network(graphdef, p, x) - y)
        return jnp.sum(w[:, None] * r, axis=0) / jnp.maximum(jnp.sum(w), 1e-12)

    return jax.vmap(one)(params, wv)


def run_loop(
    graphdef: Any,
    params0: Any,
    anchor: Any,
    tmask: Any,
    x: np.ndarray,
    y: np.ndarray,
    w: np.ndarray,
    lam: np.ndarray,
    spec: LoopSpec,
    *,
    seed: int = 0,
    w_val: np.ndarray | None = None,
    out_std: np.ndarray | None = None,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
    phase: str = "fit",
) -> tuple[Any, dict[str, np.ndarray]]:
    """Train M networks at once.

    Args:
      graphdef: NNX graph definition.
      params0: (M, ...) initial weights (nnx.State with a leading model axis).
      anchor: (M, ...) weights the L2 penalty pulls towards.
      tmask: per-leaf 0/1 trainable mask (same structure, no model axis).
      x: (N, 3) standardised inputs.  y: (N, 3) standardised targets.
      w: (M, N) training row weights (fold masks, bootstrap counts).
      lam: (M,) L2 prior strengths.
      spec: loop description.
      seed: minibatch shuffling seed.
      w_val: (M, N) validation row weights; when given, the per-axis MAE (mm, using
        ``out_std``) on those rows is recorded after every chunk.
      out_std: (3,) output scale (m) to report MAE in mm.
      progress: ``progress(done, total, info)``.
      phase: label passed to ``progress``.

    Returns:
      (params, history) with history["step"] (C,), ["loss"] (C, M) and, with ``w_val``,
      ["val_mae_mm"] (C + 1, M) (first entry: before training).
    """
    m = int(np.asarray(lam).shape[0])
    xj, yj = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)
    wj, lj = jnp.asarray(w, jnp.float32), jnp.asarray(lam, jnp.float32)
    key_spec = dataclasses.replace(spec, steps=0) if spec.optimizer == "lbfgs" else spec
    chunk_fn, tx = _make_chunk(graphdef, key_spec, int(x.shape[0]))
    if spec.optimizer == "lbfgs":
        st = jax.vmap(tx.init)(params0)
    else:
        st = jax.vmap(lambda q: tx.init(ravel_pytree(q)[0]))(params0)
    keys = jax.random.split(jax.random.key(seed), m)
    scale = 1e3 * (np.ones(3) if out_std is None else np.asarray(out_std))
    p = params0
    n_chunks = max(1, -(-spec.steps // spec.chunk))
    hist: dict[str, list[Any]] = {"step": [], "loss": [], "val_mae_mm": []}
    wvj = None if w_val is None else jnp.asarray(w_val, jnp.float32)

    def val() -> np.ndarray:
        v = np.asarray(_val_mae(graphdef, p, xj, yj, wvj))
        return (v * scale).mean(axis=1)

    if wvj is not None:
        hist["val_mae_mm"].append(val())
    for c in range(n_chunks):
        p, st, keys, loss = chunk_fn(p, st, keys, anchor, tmask, xj, yj, wj, lj)
        loss = np.asarray(loss)
        hist["step"].append((c + 1) * spec.chunk)
        hist["loss"].append(loss)
        finite = loss[np.isfinite(loss)]
        info: dict[str, Any] = {
            "phase": phase,
            "loss": float(finite.mean()) if finite.size else float("nan"),
        }
        if wvj is not None:
            hist["val_mae_mm"].append(val())
            vv = hist["val_mae_mm"][-1]
            info["val_mm"] = float(vv[np.isfinite(vv)].min()) if np.isfinite(vv).any() else None
        if progress is not None:
            progress((c + 1) * spec.chunk, n_chunks * spec.chunk, info)
    out = {k: np.asarray(v) for k, v in hist.items() if len(v)}
    return p, out
