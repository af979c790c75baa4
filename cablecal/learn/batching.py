"""How M networks x N rows become fixed-shape groups: row buckets, group sizes, the host-side
flat parameter layout, padding, and the runners that train groups concurrently.

The training loop (:mod:`cablecal.learn.trainloop`) runs networks in groups, a ``vmap`` of one
group's networks per jitted call, and the groups concurrently, one per CPU the process may use,
from worker threads (XLA releases the GIL while a program runs): each group's program then runs
on one core with its L-BFGS memory in that core's cache. Measured on 2 cores, 40 networks on 20
rows: one group after the other in groups of 8, 217 us per network-iteration; one group of 40,
150 us; two concurrent groups of 10, 92 us (``benchmarks/RESULTS.md``). Groups without
rivals take turns chunk by chunk (:func:`run_round_robin`), so an odd number of groups keeps
every worker busy to the end.

Everything here works on host (numpy) arrays: stacking, slicing and padding on the host
compile nothing, where each eager JAX op is a compiled program of its own.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Generator
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "no_progress_for",
    "finite_mean",
    "GROUP_MAX",
    "SOLO_ROWS",
    "Cancelled",
    "Rivals",
    "flat_params",
    "group_size",
    "keep_rows",
    "pad_networks",
    "pad_rows",
    "row_bucket",
    "run_concurrently",
    "run_round_robin",
    "unflat_params",
    "unravel_of",
]

GROUP_MAX = 16
"""Most networks per ``vmap`` group inside one jitted chunk."""
SOLO_ROWS = 512
"""Full-batch problems of this many rows or more run one network per group: an iteration is
then mostly the network's own matrix products, and 5 members of 2,000 rows on 2 cores took
1.0 s in turns of single networks against 1.25-1.5 s as two groups of 3 (one padded);
on 20 rows single networks cost twice as much per iteration (``benchmarks/RESULTS.md``)."""

T = TypeVar("T")


class Cancelled(Exception):
    """A worker's group stopped because another one failed or the caller was interrupted."""


def group_size(m: int, workers: int, rows: int = 0) -> int:
    """Networks per group for ``m`` networks on ``workers`` concurrent groups: the smallest
    size that gives every worker the same number of groups of at most :data:`GROUP_MAX`
    (e.g. 40 networks on 2 workers: 10; 5 networks: 3). From :data:`SOLO_ROWS` training rows
    on, one network per group: groups that take turns (:func:`run_round_robin`) then keep
    every worker busy without padding (5 networks on 2 workers: 2.5 each, not 3 + 3)."""
    if rows >= SOLO_ROWS:
        return 1
    workers = max(int(workers), 1)
    rounds = -(-m // (workers * GROUP_MAX))
    return max(1, -(-m // (workers * rounds)))


def row_bucket(n: int) -> int:
    """Rows a full-batch problem of ``n`` rows is padded to (zero-weight rows), so that fits of
    nearby sizes share compiled programs: powers of two up to 256 (below that the cost of an
    iteration hardly depends on the rows), then multiples of 128 (at most 1/3 padding: 1,200
    rows run as 1,280, not 1,536)."""
    if n <= 16:
        return 16
    if n <= 256:
        return 1 << (n - 1).bit_length()
    return -(-n // 128) * 128


def pad_rows(a: np.ndarray, n: int) -> np.ndarray:
    """Zero-pad axis -2 (rows) of ``a`` to ``n``; axis -1 for 2-D weight arrays."""
    if a.shape[-2 if a.ndim == 3 else -1] == n:
        return a
    if a.ndim == 3:
        return np.concatenate([a, np.zeros((a.shape[0], n - a.shape[1], a.shape[2]), a.dtype)], 1)
    return np.concatenate([a, np.zeros((a.shape[0], n - a.shape[1]), a.dtype)], 1)


def keep_rows(w: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each network's rows of nonzero weight, first and in their order, cut to the largest such
    count and zero-padded to its :func:`row_bucket`: a network then computes nothing on the rows
    it does not see (a fold's held-out rows, the rows a bootstrap drew no copy of). Every sum
    of weighted rows keeps its value (up to the order of the terms).

    Args:
      w: (M, N) row weights >= 0.
      *arrays: (M, N, ...) per-network row arrays (inputs, targets).

    Returns:
      ``(w, *arrays)`` with N replaced by ``row_bucket(max_m count_m)``.
    """
    w = np.asarray(w)
    keep = w > 0
    n_keep = max(int(keep.sum(axis=1).max(initial=0)), 1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :n_keep]
    n_pad = row_bucket(n_keep)
    out = [pad_rows(np.take_along_axis(w, order, axis=1), n_pad)]
    for a in arrays:
        out.append(pad_rows(np.take_along_axis(np.asarray(a), order[:, :, None], axis=1), n_pad))
    return tuple(out)


def pad_networks(a: Any, m: int) -> np.ndarray:
    """Pad the leading axis to ``m`` by repeating entry 0 (padding networks are dropped)."""
    a = np.asarray(a)
    if a.shape[0] == m:
        return a
    return np.concatenate([a, np.repeat(a[:1], m - a.shape[0], axis=0)])


def flat_params(params: Any, m: int) -> np.ndarray:
    """(m, P) float32 flat vectors of stacked ``params`` (the layout of ``ravel_pytree``)."""
    return np.concatenate(
        [np.asarray(v, np.float32).reshape(m, -1) for v in jax.tree.leaves(params)], axis=1
    )


def unflat_params(z: np.ndarray, one: Any) -> Any:
    """Stacked params (leading axis ``len(z)``) shaped like ``one`` from flat vectors: the
    inverse of :func:`flat_params`."""
    leaves, treedef = jax.tree.flatten(one)
    out, at = [], 0
    for v in leaves:
        size = int(np.size(v))
        out.append(z[:, at : at + size].reshape(len(z), *np.shape(v)))
        at += size
    return jax.tree.unflatten(treedef, out)


_UNRAVEL: dict[Any, Callable[[jax.Array], Any]] = {}


def unravel_of(graphdef: Any, one: Any) -> Callable[[jax.Array], Any]:
    """The (cached per architecture, so jitted code is reused) flat vector -> params map in the
    layout of :func:`flat_params`; it only slices and reshapes, inside the jitted programs."""
    if graphdef not in _UNRAVEL:
        leaves, treedef = jax.tree.flatten(one)
        shapes = [tuple(np.shape(v)) for v in leaves]
        ends = np.cumsum([int(np.prod(sh)) for sh in shapes]).tolist()
        starts = [0, *ends[:-1]]

        @jax.custom_vjp
        def unravel(z: jax.Array) -> Any:
            parts = [z[a:b].reshape(sh) for a, b, sh in zip(starts, ends, shapes, strict=True)]
            return jax.tree.unflatten(treedef, parts)

        def unravel_fwd(z):
            return unravel(z), None

        def unravel_bwd(_, ct):  # the flat gradient as one concatenation (autodiff of the
            # slices pads every leaf to the full length and adds them)
            return (jnp.concatenate([jnp.ravel(c) for c in jax.tree.leaves(ct)]),)

        unravel.defvjp(unravel_fwd, unravel_bwd)

        _UNRAVEL[graphdef] = unravel
    return _UNRAVEL[graphdef]


def run_concurrently(fn: Callable[[int, threading.Event], T], n: int, workers: int) -> list[T]:
    """``[fn(0, stop), ..., fn(n - 1, stop)]`` on up to ``workers`` threads, in order.

    ``fn`` should check ``stop`` between its steps and raise :class:`Cancelled` once it is set:
    an error in one call (or an interrupt of the caller) sets it, so the others end within one
    step and the error propagates.
    """
    stop = threading.Event()
    if n == 1 or workers <= 1:
        return [fn(i, stop) for i in range(n)]

    def guarded(i: int) -> T:  # a failing call stops the others at once, whichever it is
        try:
            return fn(i, stop)
        except BaseException:
            stop.set()
            raise

    with ThreadPoolExecutor(max_workers=min(workers, n)) as pool:
        futures = [pool.submit(guarded, i) for i in range(n)]
        try:
            wait(futures, return_when=FIRST_EXCEPTION)
        except BaseException:  # an interrupt of the caller
            stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        if stop.is_set():
            pool.shutdown(wait=True, cancel_futures=True)
            errors = [e for f in futures if not f.cancelled() and (e := f.exception())]
            raise next((e for e in errors if not isinstance(e, Cancelled)), errors[0])
        return [f.result() for f in futures]


def run_round_robin(
    start: Callable[[int, threading.Event], Generator[None, None, T]], n: int, workers: int
) -> list[T]:
    """Results of the generators ``start(0, stop)``, ..., ``start(n - 1, stop)``, advanced one
    step at a time on up to ``workers`` threads, each generator by one thread at a time, in
    turn: 5 groups on 2 workers keep both busy to the end (2.5 groups each) where
    :func:`run_concurrently` runs 3 on one worker and 2 on the other. Errors and ``stop`` as
    in :func:`run_concurrently`; a generator's return value is its result."""
    stop = threading.Event()
    gens = [start(i, stop) for i in range(n)]
    results: list[Any] = [None] * n
    ready, live = list(range(n)), [n]
    cond = threading.Condition()

    def worker(_: int, outer: threading.Event) -> None:  # outer: set on an interrupt
        while True:
            with cond:
                while not ready and live[0] and not (stop.is_set() or outer.is_set()):
                    cond.wait(0.05)
                if stop.is_set() or outer.is_set():
                    stop.set()
                    raise Cancelled
                if not ready:
                    return
                i = ready.pop(0)
            try:
                next(gens[i])
            except StopIteration as done:
                results[i] = done.value
                with cond:
                    live[0] -= 1
                    cond.notify_all()
            except BaseException:
                stop.set()
                raise
            else:
                with cond:
                    ready.append(i)
                    cond.notify()

    run_concurrently(worker, max(1, min(workers, n)), workers)
    return results


class Rivals:
    """Stops the groups of networks that have lost to a rival group while they train concurrently.

    The groups of one family (one CV candidate) differ by their L2 prior strength ``lam``. A
    more strongly regularised network converges sooner, so once a group with a smaller ``lam``
    has the lower best validation score, the stronger-regularised group is not going to win:
    :meth:`beaten` says so after ``patience`` such chunks in a row. Two groups are compared
    after the same number of chunks (a group waits for an earlier rival to get there), so the
    outcome does not depend on which thread ran first. A rival is an earlier group of the family
    with a smaller ``lam``: with groups started in order, the rival is running or done.

    Args:
      family: (G,) family of each group.  lam: (G,) its L2 strength.
      weight: (G, K) weights of its networks' validation MAE in its score.
      patience: chunks in a row behind a rival before the group stops.
    """

    def __init__(self, family: np.ndarray, lam: np.ndarray, weight: np.ndarray, patience: int):
        self.weight, self.patience = np.asarray(weight, np.float64), max(int(patience), 1)
        n = len(family)
        self.rivals = [
            [h for h in range(g) if family[h] == family[g] and lam[h] < lam[g]] for g in range(n)
        ]
        self.best: list[list[float]] = [[] for _ in range(n)]  # best score after each chunk
        self.final = [False] * n
        self.behind = [0] * n
        self.cond = threading.Condition()

    def _after(self, h: int, c: int) -> float | None:
        best = self.best[h]
        if c < len(best):
            return best[c]
        return best[-1] if self.final[h] and best else None

    def beaten(self, g: int, vals: list[np.ndarray], stop: threading.Event) -> bool:
        """Record group ``g``'s validation MAE after its latest chunk (``vals[-1]``, (K,) mm);
        True once a rival has been ahead for ``patience`` chunks in a row.

        Raises:
          Cancelled: ``stop`` was set while waiting for a rival.
        """
        v = vals[-1]
        score = float(self.weight[g] @ v) if np.all(np.isfinite(v)) else np.inf
        with self.cond:
            best = self.best[g]
            best.append(min(score, best[-1]) if best else score)
            self.cond.notify_all()
            c, ahead = len(best) - 1, False
            for h in self.rivals[g]:
                while (other := self._after(h, c)) is None:
                    if stop.is_set():
                        raise Cancelled
                    self.cond.wait(0.05)
                ahead = ahead or other < best[c]
            self.behind[g] = self.behind[g] + 1 if ahead else 0
            return c >= 1 and self.behind[g] >= self.patience

    def finish(self, g: int) -> None:
        """Group ``g`` trains no more: its rivals read its last best score from now on."""
        with self.cond:
            self.final[g] = True
            self.cond.notify_all()


def no_progress_for(vals: list[np.ndarray], patience: int) -> bool:
    """Every network's validation error was lowest ``patience`` or more chunks ago."""
    v = np.stack(vals)
    v = np.where(np.isfinite(v), v, np.inf)
    return bool(np.all(len(v) - 1 - np.argmin(v, axis=0) >= patience))


def finite_mean(v: np.ndarray) -> float | None:
    f = v[np.isfinite(v)]
    return float(f.mean()) if f.size else None
