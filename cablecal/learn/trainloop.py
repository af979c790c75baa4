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
group's networks per jitted call), the groups concurrently, one per CPU, or in turns chunk
by chunk (:mod:`cablecal.learn.batching`). The compiled program depends only on the
architecture, the loop spec, the group size and the bucketed row count, so it is shared across
fits (also across runs, through JAX's persistent compilation cache). Parameters travel as flat
vectors.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from cablecal.learn import lbfgs
from cablecal.learn.batching import (
    GROUP_MAX,
    Cancelled,
    Rivals,
    finite_mean,
    flat_params,
    group_size,
    keep_rows,
    no_progress_for,
    pad_networks,
    row_bucket,
    run_concurrently,
    run_round_robin,
    unflat_params,
    unravel_of,
)
from cablecal.learn.problem import LoopSpec, Problem
from cablecal.models.mlp import apply_network
from cablecal.progress import ProgressFn
from cablecal.threads import available_cpus

__all__ = [
    "GROUP_MAX",
    "LoopSpec",
    "Problem",
    "group_size",
    "row_bucket",
    "run_loop",
]  # re-exported

L1_SMOOTH = 1e-3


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
        return lbfgs.init(lambda q: obj(True, q, a, m, x, y, w, lam, w), z, spec.memory)

    def chunk_one(z, st, key, k0, k_end, a, m, x, y, w, lam):  # Adam, one network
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
        if tx is None:  # L-BFGS: the group's iterations, shorter trials only when needed
            return _lbfgs_chunk(obj, k0, k_end, z, st, key, (a, m, x, y, w, lam))
        return jax.vmap(chunk_one, in_axes=(0, 0, 0, None, None, 0, 0, 0, 0, 0, 0))(
            z, st, key, k0, k_end, a, m, x, y, w, lam
        )

    return jax.jit(jax.vmap(init_one)), jax.jit(chunk_all)


def lbfgs_key(spec: LoopSpec) -> LoopSpec:
    """The fields of an L-BFGS ``spec`` its compiled programs depend on (loss, memory); the
    others at fixed values, so that loops of any length and chunk share one program."""
    return LoopSpec(optimizer="lbfgs", loss=spec.loss, steps=0, chunk=0, memory=spec.memory)


def _lbfgs_chunk(obj, k0, k_end, z, st, key, data):
    """L-BFGS iterations ``k0`` to ``k_end - 1`` of a group (:func:`lbfgs.step_group`). The
    bounds are arguments (the caller passes the end of the chunk, or of a shorter budget), so
    one program serves every chunk length and budget."""

    def fun(q, a, m, x, y, w, lam):
        return obj(True, q, a, m, x, y, w, lam, w)

    def body(k, c):
        return lbfgs.step_group(fun, *c, k, data)

    # dynamic bounds (a while loop): neither a chunk length nor a partial last chunk needs its
    # own program or a branch per iteration
    z, st = jax.lax.fori_loop(k0, k_end, body, (z, st))
    return z, st, key, st.value


@functools.partial(jax.jit, static_argnums=(0, 1))
def _val_mae(graphdef, unravel, z, x, y, wv):
    """(M, 3) weighted mean |error| per network on rows weighted by ``wv`` (M, N)."""

    def one(q, xx, yy, w):
        r = jnp.abs(apply_network(graphdef, unravel(q), xx) - yy)
        return jnp.sum(w[:, None] * r, axis=0) / jnp.maximum(jnp.sum(w), 1e-12)

    return jax.vmap(one)(z, x, y, wv)


def run_loop(
    graphdef: Any,
    problem: Problem,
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
    rivals: np.ndarray | None = None,
    score_weight: np.ndarray | None = None,
) -> tuple[Any, dict[str, np.ndarray]]:
    """Train M networks at once.

    Args:
      graphdef: NNX graph definition.
      problem: the networks' weights, rows and priors (:class:`Problem`).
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
    m = int(np.asarray(problem.lam).shape[0])
    workers = available_cpus() if workers is None else max(int(workers), 1)
    rows = int(np.shape(problem.x)[-2]) if spec.optimizer == "lbfgs" else 0
    group = group_size(m, workers, rows) if group is None else max(1, min(int(group), m))
    mp = -(-m // group) * group
    one = jax.tree.map(lambda a: np.asarray(a)[0], problem.params0)
    unravel = unravel_of(graphdef, one)
    b = _host_batch(problem, w_val, out_std, mp, spec, seed)
    n_pad = int(b["x"].shape[1])
    b["budget"] = pad_networks(
        np.minimum(np.full(m, spec.steps) if budget is None else np.asarray(budget), spec.steps),
        mp,
    )
    # an L-BFGS program depends on the loss and the memory only: its bounds are arguments
    key_spec = lbfgs_key(spec) if spec.optimizer == "lbfgs" else spec
    fns = (*_make_fns(graphdef, unravel, key_spec, n_pad), graphdef, unravel)
    n_groups = mp // group
    lock = threading.Lock()
    done = [0] * n_groups

    def report(g: int, steps_done: int, info: dict[str, Any]) -> None:
        if progress is not None:
            with lock:  # one caller at a time, with the total over every group
                done[g] = steps_done
                progress(sum(done), n_groups * spec.steps, dict(info, phase=phase))

    league = None  # the CV groups that a rival group can stop (Rivals)
    if rivals is not None and w_val is not None and patience:
        sw = np.full(m, 1.0 / group) if score_weight is None else np.asarray(score_weight)
        league = Rivals(
            pad_networks(np.asarray(rivals), mp)[::group],
            b["lam"][::group].astype(np.float64),
            np.concatenate([sw, np.zeros(mp - m)]).reshape(n_groups, group),  # padding: 0
            patience,
        )

    def chunks(g: int, stop: threading.Event, beaten=None):  # a generator: one chunk a step
        sl = slice(g * group, (g + 1) * group)
        b_g = {k: v[sl] for k, v in b.items()}
        return _train_chunks(fns, b_g, spec, patience, stop, lambda d, i: report(g, d, i), beaten)

    if league is None:  # groups take turns chunk by chunk: every worker busy to the end
        results = run_round_robin(chunks, n_groups, workers)
    else:  # a CV group waits for its rivals: each group keeps its worker
        in_league = lambda g, stop: _league(league, g, stop, chunks)  # noqa: E731
        results = run_concurrently(in_league, n_groups, workers)
    z = np.concatenate([np.asarray(r[0]) for r in results])
    n_chunks = max(1, -(-spec.steps // spec.chunk))
    hist = {
        "step": np.asarray([min((c + 1) * spec.chunk, spec.steps) for c in range(n_chunks)]),
        "loss": np.concatenate([r[1] for r in results], axis=1)[:, :m],
    }
    if w_val is not None:
        hist["val_mae_mm"] = np.concatenate([r[2] for r in results], axis=1)[:, :m]
    return unflat_params(z[:m], one), hist


def _host_batch(pb: Problem, w_val, out_std, mp: int, spec: LoopSpec, seed: int):
    """Every network's arrays as host arrays padded to ``mp`` networks. Full-batch L-BFGS
    networks keep only their rows of nonzero weight (:func:`keep_rows`), the validation rows
    likewise (``xv``, ``yv``, ``wv``); Adam's minibatches draw from all N rows."""
    params0, anchor, tmask, x, y, w, lam = (
        pb.params0,
        pb.anchor,
        pb.tmask,
        pb.x,
        pb.y,
        pb.w,
        pb.lam,
    )
    m = int(np.asarray(lam).shape[0])
    n = int(np.shape(x)[-2])
    # one mask for all networks, a scalar per leaf, or one per network: broadcast on the host
    full = jax.tree.map(lambda t, q: np.broadcast_to(np.asarray(t), np.shape(q)), tmask, params0)
    xs, ys = np.asarray(x, np.float32), np.asarray(y, np.float32)
    xs = np.broadcast_to(xs, (m, *xs.shape)) if xs.ndim == 2 else xs
    ys = np.broadcast_to(ys, (m, n, 3)) if ys.ndim == 2 else ys
    w32 = np.asarray(w, np.float32)
    if spec.optimizer == "lbfgs":
        w_fit, x_fit, y_fit = keep_rows(w32, xs, ys)
    else:
        w_fit, x_fit, y_fit = w32, xs, ys
    std = np.ones(3) if out_std is None else np.asarray(out_std, np.float64)
    b = {
        "z": flat_params(params0, m),
        "a": flat_params(anchor, m),
        "mk": flat_params(full, m),
        "x": x_fit,
        "y": y_fit,
        "w": w_fit,
        "lam": np.asarray(lam, np.float32),
        "key": np.random.default_rng([seed, 4]).integers(0, 2**32, (m, 2), np.uint32),
        "scale": 1e3 * np.broadcast_to(std, (m, 3)),
    }
    if w_val is not None:
        b["wv"], b["xv"], b["yv"] = keep_rows(np.asarray(w_val, np.float32), xs, ys)
    return {k: pad_networks(v, mp) for k, v in b.items()}


def _league(rivals: Rivals, g: int, stop, chunks):
    """Train CV group ``g`` to the end, stopped once a rival beat it (:class:`Rivals`)."""
    gen = chunks(g, stop, lambda v: rivals.beaten(g, v, stop))
    try:
        while True:
            next(gen)
    except StopIteration as done:
        return done.value
    finally:
        rivals.finish(g)


def _train_chunks(fns, g, spec: LoopSpec, patience: int, stop, report, beaten):
    """Train one group (its host arrays ``g``), a chunk per step of this generator; returns
    (params, losses, val errors). ``beaten(vals)``: True stops the group (or None)."""
    init_fn, chunk_fn, graphdef, unravel = fns
    z, key = g["z"], g["key"]
    args = (g["a"], g["mk"], g["x"], g["y"], g["w"], g["lam"])
    with _FIRST_CALLS:  # one thread traces (or loads) the programs, the others then reuse them
        st = init_fn(z, *args)
    has_val = "wv" in g

    def val(zz):
        v = np.asarray(_val_mae(graphdef, unravel, zz, g["xv"], g["yv"], g["wv"]))
        return (v * g["scale"]).mean(axis=1)

    n_chunks = max(1, -(-spec.steps // spec.chunk))
    g_steps = int(np.max(g["budget"]))
    g_chunks = max(1, -(-g_steps // spec.chunk))
    losses, vals = [], [val(z)] if has_val else []
    info: dict[str, Any] = {}
    for c in range(n_chunks):
        if stop.is_set():  # another group failed or the caller was interrupted
            raise Cancelled
        stalled = has_val and patience and no_progress_for(vals, patience)
        lost = beaten is not None and c < g_chunks and not stalled and beaten(vals)
        if c >= g_chunks or stalled or lost:  # the group stops: its models stay as they are for
            losses += [losses[-1]] * (n_chunks - c)  # the rest of the budget
            vals += [vals[-1]] * (n_chunks - c) if has_val else []
            report(spec.steps, info)
            break
        with _FIRST_CALLS if c == 0 else contextlib.nullcontext():
            # the chunk's end, or the group's budget inside it (Adam's epochs past it, and
            # L-BFGS's iterations, are not run)
            k0 = jnp.int32(c * spec.chunk)
            k_end = jnp.int32(min((c + 1) * spec.chunk, g_steps))
            z, st, key, loss = chunk_fn(k0, k_end, z, st, key, *args)
        losses.append(np.asarray(loss))
        info = {"loss": finite_mean(losses[-1])}
        if has_val:
            vals.append(val(z))
            info["val_mm"] = finite_mean(vals[-1])
        report(min((c + 1) * spec.chunk, spec.steps), info)
        yield
    return z, np.stack(losses), np.stack(vals) if has_val else None


_FIRST_CALLS = threading.Lock()
"""Held around the first call of a group's programs: concurrent first calls would each trace
the same program (Python work, serialised by the GIL)."""
