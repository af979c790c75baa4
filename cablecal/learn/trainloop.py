"""Jitted, vmapped training loops: many small networks fitted at once (candidates x folds x L2
strengths, ensemble members), full-batch L-BFGS or minibatch Adam, in chunks of ``lax.scan``
steps with the validation error recorded between chunks (early stopping picks the best chunk).

Objective of one network (standardised units, rows weighted by ``w`` >= 0)::

    J(p) = sum_i w_i rho(net_p(x_i) - y_i) / (3 sum_i w_i)  +  lam / sum_i w_i * |m * (p - a)|^2

``rho`` is r^2 (``l2``) or |r| (``l1``; smoothed as sqrt(r^2 + d^2) - d, d = 1e-3, for L-BFGS);
``a`` is the anchor (0 from scratch, the source weights for a warm start) and ``m`` the
trainable mask (1 for trainable weights, 0 for frozen ones). Dividing the penalty by the data
weight makes ``lam`` a prior strength that keeps its meaning from 20 rows to 20,000.

Every network has its own inputs, targets, weights, anchor, mask and ``lam``, so one call can
train several transfer strategies side by side. Networks run in groups of ``GROUP`` (a ``vmap``
of ``GROUP`` networks per jitted call, groups one after the other): a group's L-BFGS memory
stays in the CPU cache, which measured faster than one wide ``vmap``, and the compiled program
depends only on the architecture, the loop spec and the (bucketed, :func:`row_bucket`) row
count, so CV and final fits of any size share it (also across runs, through JAX's persistent
compilation cache). Parameters travel as flat vectors.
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

from cablecal.learn import lbfgs
from cablecal.learn.model import apply_network
from cablecal.progress import ProgressFn

__all__ = ["GROUP", "LoopSpec", "row_bucket", "run_loop"]

L1_SMOOTH = 1e-3
GROUP = 8
"""Networks per ``vmap`` group inside one jitted chunk."""


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """Static description of a training loop.

    Attributes:
      optimizer: "lbfgs" (full batch, :mod:`cablecal.learn.lbfgs`) or "adam".
      loss: "l2" or "l1".
      steps: L-BFGS iterations or Adam epochs.
      chunk: steps per jitted call (progress and validation are reported between chunks).
      lr: Adam learning rate (cosine-decayed to 1% over ``steps`` when ``decay``).
      batch: Adam minibatch size (None: full batch).
      decay: use a cosine learning-rate decay with Adam.
    """

    optimizer: str = "lbfgs"
    loss: str = "l2"
    steps: int = 1000
    chunk: int = 50
    lr: float = 1e-3
    batch: int | None = None
    decay: bool = True


def _rho(r: jax.Array, loss: str, smooth: bool) -> jax.Array:
    if loss == "l2":
        return r * r
    if smooth:
        return jnp.sqrt(r * r + L1_SMOOTH**2) - L1_SMOOTH
    return jnp.abs(r)


def _objective(graphdef, unravel, spec: LoopSpec, smooth: bool, z, a, m, x, y, w, lam, w_all):
    """J of one network at flat parameters ``z`` on the rows weighted by ``w``."""
    z_eff = m * z + (1.0 - m) * jax.lax.stop_gradient(z)
    r = apply_network(graphdef, unravel(z_eff), x) - y
    sw = jnp.maximum(jnp.sum(w), 1e-12)
    data = jnp.sum(w[:, None] * _rho(r, spec.loss, smooth)) / (3.0 * sw)
    return data + lam * jnp.sum(m * (z - a) ** 2) / jnp.maximum(jnp.sum(w_all), 1e-12)


def _adam(spec: LoopSpec, n_rows: int) -> Any:
    bsz = n_rows if spec.batch is None else min(spec.batch, n_rows)
    total = max(1, spec.steps * -(-n_rows // bsz))
    sched = optax.cosine_decay_schedule(spec.lr, total, alpha=0.01) if spec.decay else spec.lr
    return optax.adam(sched, eps=1e-7)


@functools.lru_cache(maxsize=64)
def _make_fns(graphdef, unravel, spec: LoopSpec, n_rows: int) -> tuple[Callable, Callable]:
    """(init, chunk): jitted, grouped-vmapped state init and one chunk of ``spec.chunk`` steps."""
    obj = functools.partial(_objective, graphdef, unravel, spec)
    tx = _adam(spec, n_rows) if spec.optimizer == "adam" else None

    def init_one(z, a, m, x, y, w, lam):
        if tx is not None:
            return tx.init(z)
        return lbfgs.init(lambda q: obj(True, q, a, m, x, y, w, lam, w), z)

    def chunk_one(z, st, key, k0, k_end, a, m, x, y, w, lam):
        if tx is None:

            def fun(q):
                return obj(True, q, a, m, x, y, w, lam, w)

            def body(c, k):
                q, s = c
                q2, s2 = lbfgs.step(fun, q, s, k)
                live = k < k_end  # steps past the budget (a partial last chunk) change nothing
                q, s = jax.tree.map(lambda u, v: jnp.where(live, u, v), (q2, s2), (q, s))
                return (q, s), s.value

            ks = k0 + jnp.arange(spec.chunk, dtype=jnp.int32)
            (z, st), vals = jax.lax.scan(body, (z, st), ks)
            return z, st, key, vals[-1]
        bsz = n_rows if spec.batch is None else min(spec.batch, n_rows)
        nb = -(-n_rows // bsz)

        def epoch(c, e):
            q0, s0, kk0 = c
            q, s, kk = c
            kk, sub = jax.random.split(kk)
            perm = jax.random.permutation(sub, n_rows)
            perm = jnp.concatenate([perm, jnp.full((nb * bsz - n_rows,), -1, perm.dtype)])
            perm = perm.reshape(nb, bsz)
            ii = jnp.maximum(perm, 0)
            wb = w[ii] * (perm >= 0).astype(x.dtype)

            def batch(c2, b):
                q2, s2 = c2
                val, g = jax.value_and_grad(lambda v: obj(False, v, a, m, *b, lam, w))(q2)
                upd, s2 = tx.update(g, s2, q2)
                return (optax.apply_updates(q2, upd), s2), val

            (q, s), vals = jax.lax.scan(batch, (q, s), (x[ii], y[ii], wb))
            live = e < k_end
            new = jax.tree.map(lambda u, v: jnp.where(live, u, v), (q, s, kk), (q0, s0, kk0))
            return new, jnp.mean(vals)

        es = k0 + jnp.arange(spec.chunk, dtype=jnp.int32)
        (z, st, key), vals = jax.lax.scan(epoch, (z, st, key), es)
        return z, st, key, vals[-1]

    def chunk_all(k0, k_end, z, st, key, a, m, x, y, w, lam):
        return jax.vmap(chunk_one, in_axes=(0, 0, 0, None, None, 0, 0, 0, 0, 0, 0))(
            z, st, key, k0, k_end, a, m, x, y, w, lam
        )

    return jax.jit(jax.vmap(init_one)), jax.jit(chunk_all)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _val_mae(graphdef, unravel, z, x, y, wv):
    """(M, 3) weighted mean |error| per network on rows weighted by ``wv`` (M, N)."""

    def one(q, xx, yy, w):
        r = jnp.abs(apply_network(graphdef, unravel(q), xx) - yy)
        return jnp.sum(w[:, None] * r, axis=0) / jnp.maximum(jnp.sum(w), 1e-12)

    return jax.vmap(one)(z, x, y, wv)


_UNRAVEL: dict[Any, Callable[[jax.Array], Any]] = {}


def _unravel_of(graphdef: Any, one: Any) -> Callable[[jax.Array], Any]:
    """The (cached, so jitted code is reused) flat-vector -> nnx.State map of an architecture."""
    if graphdef not in _UNRAVEL:
        _UNRAVEL[graphdef] = ravel_pytree(one)[1]
    return _UNRAVEL[graphdef]


def row_bucket(n: int) -> int:
    """Rows a full-batch problem of ``n`` rows is padded to (zero-weight rows), so that fits of
    nearby sizes share compiled programs: powers of two up to 1,024, then multiples of 512."""
    if n <= 16:
        return 16
    if n <= 1024:
        return 1 << (n - 1).bit_length()
    return -(-n // 512) * 512


def _pad_rows(a: np.ndarray, n: int) -> np.ndarray:
    """Zero-pad axis -2 (rows) of ``a`` to ``n``; axis -1 for 2-D weight arrays."""
    if a.shape[-2 if a.ndim == 3 else -1] == n:
        return a
    if a.ndim == 3:
        return np.concatenate([a, np.zeros((a.shape[0], n - a.shape[1], a.shape[2]), a.dtype)], 1)
    return np.concatenate([a, np.zeros((a.shape[0], n - a.shape[1]), a.dtype)], 1)


def _pad(a: np.ndarray | jax.Array, m: int) -> jax.Array:
    """Pad the leading axis to ``m`` rows by repeating row 0 (padding networks are dropped)."""
    a = jnp.asarray(a)
    if a.shape[0] == m:
        return a
    return jnp.concatenate([a, jnp.repeat(a[:1], m - a.shape[0], axis=0)])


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
    progress: ProgressFn | None = None,
    phase: str = "fit",
    patience: int = 0,
) -> tuple[Any, dict[str, np.ndarray]]:
    """Train M networks at once.

    Args:
      graphdef: NNX graph definition.
      params0: (M, ...) initial weights (nnx.State with a leading network axis).
      anchor: (M, ...) weights the L2 penalty pulls towards.
      tmask: 0/1 trainable mask, (M, ...) or one (...) for all networks.
      x: standardised inputs, (N, C) shared or (M, N, C) per network.
      y: standardised targets, (N, 3) or (M, N, 3).
      w: (M, N) training row weights (fold masks, bootstrap counts).
      lam: (M,) L2 prior strengths.
      spec: loop description.
      seed: minibatch shuffling seed.
      w_val: (M, N) validation row weights; when given, the per-axis MAE (mm, using
        ``out_std``) on those rows is recorded after every chunk.
      out_std: (3,) output scale (m), or (M, 3) per network, to report MAE in mm.
      progress: ``progress(done, total, info)``.
      phase: label passed to ``progress``.
      patience: with ``w_val``, stop a group of networks once every one of them has not
        improved its validation error for this many chunks (0: never); the rest of its history
        repeats the last chunk, as if it had stopped training.

    Returns:
      (params, history) with history["step"] (C,), ["loss"] (C, M) and, with ``w_val``,
      ["val_mae_mm"] (C + 1, M) (first entry: before training).
    """
    m = int(np.asarray(lam).shape[0])
    mp = -(-m // GROUP) * GROUP
    n = int(np.shape(x)[-2])
    one = jax.tree.map(lambda a: a[0], params0)
    unravel = _unravel_of(graphdef, one)
    flat = jax.vmap(lambda q: ravel_pytree(q)[0])
    z = _pad(flat(params0), mp)
    a = _pad(flat(anchor), mp)
    if jax.tree.leaves(tmask)[0].ndim == jax.tree.leaves(one)[0].ndim:  # one mask for all
        tmask = jax.tree.map(lambda t, q: jnp.broadcast_to(t, (m, *q.shape)), tmask, one)
    mk = _pad(flat(jax.tree.map(lambda t, q: t * jnp.ones_like(q), tmask, params0)), mp)
    n_pad = row_bucket(n) if spec.optimizer == "lbfgs" else n
    xs = np.asarray(x, np.float32)
    ys = np.asarray(y, np.float32)
    xs = _pad_rows(np.broadcast_to(xs, (m, *xs.shape)) if xs.ndim == 2 else xs, n_pad)
    ys = _pad_rows(np.broadcast_to(ys, (m, n, 3)) if ys.ndim == 2 else ys, n_pad)
    xj, yj = _pad(xs, mp), _pad(ys, mp)
    wj = _pad(_pad_rows(np.asarray(w, np.float32), n_pad), mp)
    lj = _pad(np.asarray(lam, np.float32), mp)
    key_spec = dataclasses.replace(spec, steps=0) if spec.optimizer == "lbfgs" else spec
    init_fn, chunk_fn = _make_fns(graphdef, unravel, key_spec, n_pad)
    keys = jax.random.split(jax.random.key(seed), mp)
    std = np.ones(3) if out_std is None else np.asarray(out_std, np.float64)
    scale = 1e3 * np.broadcast_to(std, (m, 3))
    scale = np.concatenate([scale, np.repeat(scale[:1], mp - m, 0)])
    n_chunks = max(1, -(-spec.steps // spec.chunk))
    wvj = None if w_val is None else _pad(_pad_rows(np.asarray(w_val, np.float32), n_pad), mp)
    k_end = jnp.int32(spec.steps)
    outs, losses, vals = [], [], []
    n_groups = mp // GROUP
    for g in range(n_groups):  # one group at a time: same compiled program for any M
        sl = slice(g * GROUP, (g + 1) * GROUP)
        zg, ag, mg, xg, yg, wg, lg, kg = (v[sl] for v in (z, a, mk, xj, yj, wj, lj, keys))
        st = init_fn(zg, ag, mg, xg, yg, wg, lg)

        def val(zz, sl=sl, xg=xg, yg=yg):
            v = np.asarray(_val_mae(graphdef, unravel, zz, xg, yg, wvj[sl]))
            return (v * scale[sl]).mean(axis=1)

        gl, gv = [], [val(zg)] if wvj is not None else []
        for c in range(n_chunks):
            zg, st, kg, loss = chunk_fn(
                jnp.int32(c * spec.chunk), k_end, zg, st, kg, ag, mg, xg, yg, wg, lg
            )
            gl.append(np.asarray(loss))
            info: dict[str, Any] = {"phase": phase, "loss": _finite_mean(gl[-1])}
            if wvj is not None:
                gv.append(val(zg))
                info["val_mm"] = _finite_mean(gv[-1])
            if progress is not None:
                done = g * spec.steps + min((c + 1) * spec.chunk, spec.steps)
                progress(done, n_groups * spec.steps, info)
            if patience and wvj is not None and _stalled(gv, patience):
                gl += [gl[-1]] * (n_chunks - 1 - c)  # the group stops: its models stay as they
                gv += [gv[-1]] * (n_chunks - 1 - c)  # are for the rest of the budget
                break
        outs.append(zg)
        losses.append(np.stack(gl))
        vals.append(np.stack(gv) if gv else None)
    z = jnp.concatenate(outs)
    hist = {
        "step": np.asarray([min((c + 1) * spec.chunk, spec.steps) for c in range(n_chunks)]),
        "loss": np.concatenate(losses, axis=1)[:, :m],
    }
    if wvj is not None:
        hist["val_mae_mm"] = np.concatenate(vals, axis=1)[:, :m]
    return jax.vmap(unravel)(z[:m]), hist


def _stalled(vals: list[np.ndarray], patience: int) -> bool:
    """Every network's validation error was lowest ``patience`` or more chunks ago."""
    v = np.stack(vals)
    v = np.where(np.isfinite(v), v, np.inf)
    return bool(np.all(len(v) - 1 - np.argmin(v, axis=0) >= patience))


def _finite_mean(v: np.ndarray) -> float | None:
    f = v[np.isfinite(v)]
    return float(f.mean()) if f.size else None
