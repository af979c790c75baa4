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
train several transfer strategies side by side. Networks run in groups (a ``vmap`` of one
group's networks per jitted call, :func:`group_size`), and the groups run concurrently, one
per CPU the process may use, from worker threads: each group's program then runs on one core
with its L-BFGS memory in that core's cache. Measured on 2 cores, 40 networks on 20 rows: one
group after the other in groups of 8, 217 us per network-iteration; one group of 40, 150 us;
two concurrent groups of 10, 92 us (``benchmarks/RESULTS.md``). The compiled program depends
only on the architecture, the loop spec, the group size and the (bucketed, :func:`row_bucket`)
row count, so it is shared across fits (also across runs, through JAX's persistent compilation
cache). Parameters travel as flat vectors.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from cablecal.learn import lbfgs
from cablecal.learn.model import apply_network
from cablecal.progress import ProgressFn
from cablecal.threads import available_cpus

__all__ = ["GROUP_MAX", "LoopSpec", "group_size", "row_bucket", "run_loop"]

L1_SMOOTH = 1e-3
GROUP_MAX = 16
"""Most networks per ``vmap`` group inside one jitted chunk."""


def group_size(m: int, workers: int) -> int:
    """Networks per group for ``m`` networks on ``workers`` concurrent groups: the smallest
    size that gives every worker the same number of groups of at most :data:`GROUP_MAX`
    (e.g. 40 networks on 2 workers: 10; 5 networks: 3)."""
    workers = max(int(workers), 1)
    rounds = -(-m // (workers * GROUP_MAX))
    return max(1, -(-m // (workers * rounds)))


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
                # steps past the budget (a partial last chunk) change nothing; ``k`` is not
                # batched, so this stays a branch under vmap (no select over the state)
                q, s = jax.lax.cond(k < k_end, lambda c: lbfgs.step(fun, *c, k), lambda c: c, c)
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
    """The (cached, so jitted code is reused) flat-vector -> nnx.State map of an architecture,
    in the layout of :func:`_flat` (``ravel_pytree``'s); it only slices and reshapes, inside
    the jitted programs."""
    if graphdef not in _UNRAVEL:
        leaves, treedef = jax.tree.flatten(one)
        shapes = [tuple(np.shape(v)) for v in leaves]
        ends = np.cumsum([int(np.prod(sh)) for sh in shapes]).tolist()

        def unravel(z: jax.Array) -> Any:
            parts = [
                z[a:b].reshape(sh) for a, b, sh in zip([0, *ends[:-1]], ends, shapes, strict=True)
            ]
            return jax.tree.unflatten(treedef, parts)

        _UNRAVEL[graphdef] = unravel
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


def _pad(a: Any, m: int) -> np.ndarray:
    """Pad the leading axis to ``m`` rows by repeating row 0 (padding networks are dropped)."""
    a = np.asarray(a)
    if a.shape[0] == m:
        return a
    return np.concatenate([a, np.repeat(a[:1], m - a.shape[0], axis=0)])


def _flat(params: Any, m: int) -> np.ndarray:
    """(m, P) flat vectors of stacked ``params`` (the layout of ``ravel_pytree``), on the host."""
    return np.concatenate(
        [np.asarray(v, np.float32).reshape(m, -1) for v in jax.tree.leaves(params)], axis=1
    )


def _unflat(z: np.ndarray, one: Any) -> Any:
    """Stacked params (leading axis ``len(z)``) from flat vectors, the inverse of :func:`_flat`."""
    leaves, treedef = jax.tree.flatten(one)
    out, at = [], 0
    for v in leaves:
        size = int(np.size(v))
        out.append(z[:, at : at + size].reshape(len(z), *np.shape(v)))
        at += size
    return jax.tree.unflatten(treedef, out)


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
    workers: int | None = None,
    group: int | None = None,
    budget: np.ndarray | None = None,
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
      workers: groups trained concurrently (None: one per CPU the process may use).
      group: networks per group (None: :func:`group_size`). The CV passes its fold count, so
        that every group is one candidate x L2 value and stops on its own (``patience``),
        whatever else runs beside it.
      budget: (M,) iterations of each network (<= ``spec.steps``; None: ``spec.steps``). A
        group runs for its largest budget; its history then repeats its last chunk.

    Returns:
      (params, history) with history["step"] (C,), ["loss"] (C, M) and, with ``w_val``,
      ["val_mae_mm"] (C + 1, M) (first entry: before training).
    """
    m = int(np.asarray(lam).shape[0])
    workers = available_cpus() if workers is None else max(int(workers), 1)
    group = group_size(m, workers) if group is None else max(1, min(int(group), m))
    mp = -(-m // group) * group
    n = int(np.shape(x)[-2])
    one = jax.tree.map(lambda a: np.asarray(a)[0], params0)
    unravel = _unravel_of(graphdef, one)
    z = _pad(_flat(params0, m), mp)
    a = _pad(_flat(anchor, m), mp)
    # one mask for all networks, a scalar per leaf, or one per network: broadcast on the host
    full = jax.tree.map(lambda t, q: np.broadcast_to(np.asarray(t), np.shape(q)), tmask, params0)
    mk = _pad(_flat(full, m), mp)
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
    keys = _pad(np.random.default_rng([seed, 4]).integers(0, 2**32, (m, 2), np.uint32), mp)
    std = np.ones(3) if out_std is None else np.asarray(out_std, np.float64)
    scale = 1e3 * np.broadcast_to(std, (m, 3))
    scale = np.concatenate([scale, np.repeat(scale[:1], mp - m, 0)])
    n_chunks = max(1, -(-spec.steps // spec.chunk))
    wvj = None if w_val is None else _pad(_pad_rows(np.asarray(w_val, np.float32), n_pad), mp)
    if budget is not None:
        budget = _pad(np.minimum(np.asarray(budget, np.int64), spec.steps), mp)
    n_groups = mp // group
    lock = threading.Lock()
    done = [0] * n_groups

    def report(g: int, steps_done: int, info: dict[str, Any]) -> None:
        if progress is None:
            return
        with lock:  # one caller at a time, with the total over every group
            done[g] = steps_done
            progress(sum(done), n_groups * spec.steps, info)

    def run_group(g: int) -> tuple[jax.Array, np.ndarray, np.ndarray | None]:
        sl = slice(g * group, (g + 1) * group)
        parts = (z, a, mk, xj, yj, wj, lj, keys)
        zg, ag, mg, xg, yg, wg, lg, kg = (v[sl] for v in parts)  # host slices
        st = init_fn(zg, ag, mg, xg, yg, wg, lg)

        def val(zz):
            v = np.asarray(_val_mae(graphdef, unravel, zz, xg, yg, wvj[sl]))
            return (v * scale[sl]).mean(axis=1)

        gl, gv = [], [val(zg)] if wvj is not None else []
        info: dict[str, Any] = {"phase": phase}
        g_steps = spec.steps if budget is None else int(np.max(budget[sl]))
        g_chunks = max(1, -(-g_steps // spec.chunk))
        for c in range(n_chunks):
            if stop.is_set():  # the caller was interrupted: leave within one chunk
                raise _Cancelled
            if c >= g_chunks:  # past this group's budget: its models stay as they are
                gl += [gl[-1]] * (n_chunks - c)
                gv += [gv[-1]] * (n_chunks - c) if gv else []
                report(g, spec.steps, info)
                break
            zg, st, kg, loss = chunk_fn(
                jnp.int32(c * spec.chunk), jnp.int32(g_steps), zg, st, kg, ag, mg, xg, yg, wg, lg
            )
            gl.append(np.asarray(loss))
            info = {"phase": phase, "loss": _finite_mean(gl[-1])}
            if wvj is not None:
                gv.append(val(zg))
                info["val_mm"] = _finite_mean(gv[-1])
            report(g, min((c + 1) * spec.chunk, spec.steps), info)
            if patience and wvj is not None and _stalled(gv, patience):
                gl += [gl[-1]] * (n_chunks - 1 - c)  # the group stops: its models stay as they
                gv += [gv[-1]] * (n_chunks - 1 - c)  # are for the rest of the budget
                report(g, spec.steps, info)
                break
        return zg, np.stack(gl), np.stack(gv) if gv else None

    stop = threading.Event()
    if n_groups == 1 or workers == 1:
        results = [run_group(g) for g in range(n_groups)]
    else:  # XLA releases the GIL while a program runs: one group per core at a time
        with ThreadPoolExecutor(max_workers=min(workers, n_groups)) as pool:
            futures = [pool.submit(run_group, g) for g in range(n_groups)]
            try:
                results = [f.result() for f in futures]
            except BaseException:  # a signal or an error: the other workers stop too
                stop.set()
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    outs = [r[0] for r in results]
    losses = [r[1] for r in results]
    vals = [r[2] for r in results]
    z = np.concatenate([np.asarray(o) for o in outs])
    hist = {
        "step": np.asarray([min((c + 1) * spec.chunk, spec.steps) for c in range(n_chunks)]),
        "loss": np.concatenate(losses, axis=1)[:, :m],
    }
    if wvj is not None:
        hist["val_mae_mm"] = np.concatenate(vals, axis=1)[:, :m]
    return _unflat(z[:m], one), hist


class _Cancelled(Exception):
    """A worker's group stopped because the run was interrupted."""


def _stalled(vals: list[np.ndarray], patience: int) -> bool:
    """Every network's validation error was lowest ``patience`` or more chunks ago."""
    v = np.stack(vals)
    v = np.where(np.isfinite(v), v, np.inf)
    return bool(np.all(len(v) - 1 - np.argmin(v, axis=0) >= patience))


def _finite_mean(v: np.ndarray) -> float | None:
    f = v[np.isfinite(v)]
    return float(f.mean()) if f.size else None
