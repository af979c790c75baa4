"""The training loop's groups: concurrent groups give the same networks as one group after the
other, per-network budgets stop a group where its budget ends (also inside a chunk), an error in
one worker stops the others, and the flattening is ``ravel_pytree``'s layout and gradient."""

from __future__ import annotations

import threading
import time

import jax
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from cablecal.learn import batching
from cablecal.learn import trainloop as tl
from cablecal.models.mlp import ModelConfig, graphdef_of, stack_states, state_of

CFG = ModelConfig((16, 16), "tanh", 3)


def _problem(m: int, n: int = 24, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    y = np.tanh(x @ rng.normal(size=(3, 3)))
    p0 = stack_states([state_of(CFG, i) for i in range(m)])
    anchor = jax.tree.map(np.zeros_like, p0)
    mask = jax.tree.map(lambda a: np.float32(1.0), state_of(CFG, 0))
    return p0, anchor, mask, x, y, np.ones((m, n)), np.full(m, 0.1)


def _leaves(params) -> list[np.ndarray]:
    return [np.asarray(v) for v in jax.tree.leaves(params)]


@pytest.mark.fast
def test_group_size_splits_evenly_over_workers():
    assert batching.group_size(40, 2) == 10
    assert batching.group_size(5, 2) == 3
    assert batching.group_size(1, 2) == 1
    assert batching.group_size(40, 1) == 14  # three groups of at most GROUP_MAX
    sizes = [batching.group_size(m, w) for m in range(1, 200) for w in (1, 2, 4)]
    assert max(sizes) <= batching.GROUP_MAX
    assert batching.group_size(5, 2, rows=batching.SOLO_ROWS) == 1  # large rows: one each
    assert batching.group_size(5, 2, rows=batching.SOLO_ROWS - 1) == 3


@pytest.mark.fast
def test_round_robin_takes_turns_and_stops_on_an_error():
    """Generators advance one step at a time in turn (one worker: 0, 1, 2, 0, 1, 2, ...),
    give their return values in order, and an error in one stops the others."""
    order = []

    def start(i, stop, steps=3, fail_at=None):
        for k in range(steps):
            if stop.is_set():
                raise batching.Cancelled
            if (i, k) == fail_at:
                raise ValueError("broken group")
            order.append((i, k))
            yield
        return i * 10

    assert batching.run_round_robin(start, 3, 1) == [0, 10, 20]
    assert order == [(i, k) for k in range(3) for i in range(3)]
    order.clear()
    assert batching.run_round_robin(lambda i, s: start(i, s, steps=4), 5, 2) == [0, 10, 20, 30, 40]
    assert sorted(order) == [(i, k) for i in range(5) for k in range(4)]
    order.clear()
    with pytest.raises(ValueError, match="broken group"):
        batching.run_round_robin(lambda i, s: start(i, s, 1000, fail_at=(1, 2)), 3, 2)
    assert len(order) < 30  # the others stopped within a step or two


def test_concurrent_groups_equal_sequential_groups():
    p0, a, mk, x, y, w, lam = _problem(8)
    spec = tl.LoopSpec(steps=60, chunk=20)
    gd = graphdef_of(CFG)
    one, h1 = tl.run_loop(
        gd, tl.Problem(p0, a, mk, x, y, w, lam), spec, workers=1, group=2, w_val=w
    )
    two, h2 = tl.run_loop(
        gd, tl.Problem(p0, a, mk, x, y, w, lam), spec, workers=2, group=2, w_val=w
    )
    for u, v in zip(_leaves(one), _leaves(two), strict=True):
        np.testing.assert_array_equal(u, v)
    np.testing.assert_array_equal(h1["val_mae_mm"], h2["val_mae_mm"])
    assert h1["loss"].shape == (3, 8)
    assert np.all(h1["loss"][-1] < h1["loss"][0])  # it trains


@pytest.mark.fast
def test_budget_per_network_stops_its_group():
    p0, a, mk, x, y, w, lam = _problem(4)
    gd = graphdef_of(CFG)
    spec = tl.LoopSpec(steps=60, chunk=20)
    mixed, h = tl.run_loop(
        gd,
        tl.Problem(p0, a, mk, x, y, w, lam),
        spec,
        workers=2,
        group=2,
        budget=np.array([20, 20, 60, 60]),
    )
    short, _ = tl.run_loop(
        gd, tl.Problem(p0, a, mk, x, y, w, lam), tl.LoopSpec(steps=20, chunk=20), group=2
    )
    full, _ = tl.run_loop(gd, tl.Problem(p0, a, mk, x, y, w, lam), spec, group=2)
    for got, s, f in zip(_leaves(mixed), _leaves(short), _leaves(full), strict=True):
        np.testing.assert_allclose(got[:2], s[:2], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(got[2:], f[2:], rtol=1e-6, atol=1e-7)
    assert np.all(h["loss"][1:, :2] == h["loss"][0, :2])  # the stopped group's history repeats


@pytest.mark.fast
def test_partial_last_chunk_stops_at_the_budget():
    """A budget that is not a multiple of the chunk ends inside the last chunk: the networks
    equal those of one chunk of the whole budget (and differ from a longer run)."""
    p0, a, mk, x, y, w, lam = _problem(2)
    gd = graphdef_of(CFG)
    runs = [
        tl.run_loop(
            gd, tl.Problem(p0, a, mk, x, y, w, lam), tl.LoopSpec(steps=s, chunk=c), group=2
        )[0]
        for s, c in ((30, 20), (30, 30), (40, 40))
    ]
    for partial, whole, longer in zip(*map(_leaves, runs), strict=True):
        np.testing.assert_allclose(partial, whole, rtol=1e-6, atol=1e-7)
        assert not np.allclose(partial, longer, rtol=1e-4, atol=1e-5)


@pytest.mark.fast
def test_lbfgs_loops_of_every_chunk_and_budget_share_one_program():
    """The L-BFGS program holds neither the chunk length nor the budget: loops of other
    lengths reuse the programs of the first (one trace, one compilation)."""
    p0, a, mk, x, y, w, lam = _problem(2)
    gd = graphdef_of(CFG)
    problem = tl.Problem(p0, a, mk, x, y, w, lam)
    assert tl.lbfgs_key(tl.LoopSpec(steps=30, chunk=20)) == tl.lbfgs_key(tl.LoopSpec(chunk=7))
    assert tl.lbfgs_key(tl.LoopSpec(loss="l1")) != tl.lbfgs_key(tl.LoopSpec())
    tl.run_loop(gd, problem, tl.LoopSpec(steps=30, chunk=20), group=2)
    before = tl._make_fns.cache_info()
    for s, c in ((40, 40), (25, 10), (7, 50)):
        tl.run_loop(gd, problem, tl.LoopSpec(steps=s, chunk=c), group=2)
    after = tl._make_fns.cache_info()
    assert after.misses == before.misses and after.hits == before.hits + 3


@pytest.mark.fast
def test_error_in_one_worker_stops_the_others():
    p0, a, mk, x, y, w, lam = _problem(8)
    gd = graphdef_of(CFG)
    spec = tl.LoopSpec(steps=5_000_000, chunk=50)
    calls = []

    def progress(done, total, info):
        calls.append(done)
        if len(calls) == 2:
            raise RuntimeError("stop here")

    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="stop here"):
        tl.run_loop(
            gd, tl.Problem(p0, a, mk, x, y, w, lam), spec, workers=2, group=2, progress=progress
        )
    # 5,000,000 iterations x 4 groups would take an hour; a compile on a loaded machine, < 60 s
    assert time.monotonic() - t0 < 60


def test_host_flattening_is_ravel_pytree_layout():
    p0, *_ = _problem(3)
    flat = batching.flat_params(p0, 3)
    one = jax.tree.map(lambda v: np.asarray(v)[1], p0)
    np.testing.assert_array_equal(flat[1], np.asarray(ravel_pytree(one)[0]))
    back = batching.unflat_params(flat, one)
    for u, v in zip(_leaves(back), _leaves(p0), strict=True):
        np.testing.assert_array_equal(u, v)
    unravel = batching.unravel_of(graphdef_of(CFG), one)
    for u, v in zip(_leaves(unravel(flat[1])), _leaves(one), strict=True):
        np.testing.assert_array_equal(u, v)


def test_flat_gradient_is_ravel_pytree_gradient():
    """The flat vector -> params map has its own backward pass (one concatenation); the
    gradient of a function through it is the one autodiff gives through ``ravel_pytree``."""
    p0, *_ = _problem(1)
    one = jax.tree.map(lambda v: np.asarray(v)[0], p0)
    flat, unravel_ref = ravel_pytree(one)
    unravel = batching.unravel_of(graphdef_of(CFG), one)
    weights = [np.arange(np.size(v)).reshape(np.shape(v)) % 7 - 3.0 for v in jax.tree.leaves(one)]

    def fun(unr, z):
        pairs = zip(weights, jax.tree.leaves(unr(z)), strict=True)
        return sum(jax.numpy.sum(c * v**2 + jax.numpy.sin(v)) for c, v in pairs)

    got = jax.jit(jax.grad(lambda z: fun(unravel, z)))(flat)
    want = jax.jit(jax.grad(lambda z: fun(unravel_ref, z)))(flat)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-7)
    assert np.count_nonzero(np.asarray(got)) > 0.5 * flat.size


def test_group_step_equals_the_per_network_step():
    """lbfgs.step_group (the full step's value and gradient reused when every network's full
    step meets Armijo, shorter trials otherwise) takes the same steps as vmap(lbfgs.step)
    (every trial every iteration), iteration after iteration."""
    import jax.numpy as jnp

    from cablecal.learn import lbfgs

    with jax.enable_x64(
        True
    ):  # float64: the two paths' rounding differences stay far below the steps
        _compare_group_and_per_network_steps(jnp, lbfgs)


def _compare_group_and_per_network_steps(jnp, lbfgs):
    rng = np.random.default_rng(3)
    g, p_dim = 4, 12
    a = jnp.asarray(rng.normal(size=(g, p_dim, p_dim)) / 4)
    b = jnp.asarray(rng.normal(size=(g, p_dim)))

    def fun(q, a_i, b_i):  # smooth, non-quadratic: the full step fails now and then
        return jnp.sum(jnp.log(jnp.cosh(a_i @ q - b_i))) + 0.05 * jnp.sum(q**4)

    z = jnp.asarray(rng.normal(size=(g, p_dim)) * 2)
    st = jax.vmap(lambda q, ai, bi: lbfgs.init(lambda x: fun(x, ai, bi), q))(z, a, b)
    z1, s1, z2, s2 = z, st, z, st
    per_net = jax.jit(
        jax.vmap(
            lambda q, s, ai, bi, k: lbfgs.step(lambda x: fun(x, ai, bi), q, s, k),
            in_axes=(0, 0, 0, 0, None),
        )
    )
    group = jax.jit(lambda q, s, k: lbfgs.step_group(fun, q, s, k, (a, b)))
    for k in range(25):
        z1, s1 = per_net(z1, s1, a, b, jnp.int32(k))
        z2, s2 = group(z2, s2, jnp.int32(k))
        np.testing.assert_allclose(np.asarray(z1), np.asarray(z2), rtol=1e-9, atol=1e-10)
        # the full steps' reused value and gradient are the ones the new point has
        np.testing.assert_allclose(np.asarray(s1.grad), np.asarray(s2.grad), rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(np.asarray(s1.value), np.asarray(s2.value), rtol=1e-10)
    assert float(jnp.max(s2.value)) < float(jnp.max(st.value))


@pytest.mark.fast
def test_keep_rows_keeps_each_networks_weighted_rows_in_order():
    rng = np.random.default_rng(5)
    w = rng.integers(0, 3, size=(3, 40)).astype(np.float32)  # bootstrap-like counts, zeros
    w[2] = 0.0
    w[2, [4, 9]] = 1.0
    x = rng.normal(size=(3, 40, 4)).astype(np.float32)
    wk, xk = batching.keep_rows(w, x)
    n_keep = int((w > 0).sum(axis=1).max())
    assert wk.shape == (3, batching.row_bucket(n_keep)) and xk.shape[:2] == wk.shape
    for i in range(3):
        idx = np.flatnonzero(w[i])
        np.testing.assert_array_equal(wk[i, : len(idx)], w[i, idx])
        np.testing.assert_array_equal(xk[i, : len(idx)], x[i, idx])
        assert np.all(wk[i, len(idx) :] == 0)  # the rest weigh nothing
        np.testing.assert_allclose(
            (wk[i, :, None] * xk[i]).sum(0), (w[i, :, None] * x[i]).sum(0), rtol=1e-5, atol=1e-5
        )


@pytest.mark.fast
def test_zero_weight_rows_train_as_if_absent():
    """A network trained with fold-mask weights over all rows = the same network trained on its
    own rows alone (the loop drops the rows a network does not see)."""
    p0, a, mk, x, y, _, lam = _problem(4, n=40)
    folds = np.random.default_rng(1).random((4, 40)) < 0.6
    spec = tl.LoopSpec(steps=20, chunk=10)
    gd = graphdef_of(CFG)
    masked, h = tl.run_loop(
        gd, tl.Problem(p0, a, mk, x, y, folds.astype(float), lam), spec, w_val=~folds
    )
    for i in range(4):
        one, ai = (jax.tree.map(lambda v, i=i: np.asarray(v)[i : i + 1], t) for t in (p0, a))
        rows = folds[i]
        alone, hv = tl.run_loop(
            gd,
            tl.Problem(one, ai, mk, x[rows], y[rows], np.ones((1, rows.sum())), lam[i : i + 1]),
            spec,
        )
        for u, v in zip(_leaves(masked), _leaves(alone), strict=True):
            np.testing.assert_allclose(u[i], v[0], rtol=2e-3, atol=2e-4)
        np.testing.assert_allclose(h["loss"][:, i], hv["loss"][:, 0], rtol=1e-3)
    assert h["val_mae_mm"].shape == (3, 4)


@pytest.mark.fast
def test_a_later_groups_error_stops_an_earlier_running_group():
    """The error of group 1 stops group 0 at once (not when group 0 ends by itself)."""
    seen = []

    def fn(i, stop):
        if i == 1:
            raise ValueError("group 1 failed")
        for _ in range(2000):  # 200 s unless stopped
            if stop.is_set():
                seen.append(i)
                raise batching.Cancelled
            time.sleep(0.1)
        return i

    t0 = time.monotonic()
    with pytest.raises(ValueError, match="group 1 failed"):
        batching.run_concurrently(fn, 2, 2)
    assert time.monotonic() - t0 < 5 and seen == [0]


@pytest.mark.fast
def test_rivals_stop_a_group_behind_a_weaker_regularised_one():
    """Group 1 (larger lam) stops after ``patience`` chunks behind group 0, compared after the
    same number of chunks (it waits for group 0 to get there); group 0 and another family are
    never stopped by it."""
    stop = threading.Event()
    league = batching.Rivals(np.array([0, 0, 1]), np.array([0.1, 1.0, 1.0]), np.ones((3, 1)), 2)
    assert league.rivals == [[], [0], []]
    got: list[bool] = []

    def group1():
        vals = []
        for v in (9.0, 8.0, 7.0, 6.0):
            vals.append(np.array([v]))
            got.append(league.beaten(1, vals, stop))

    t = threading.Thread(target=group1)
    t.start()
    time.sleep(0.2)
    assert got == []  # waiting: group 0 has not recorded chunk 0 yet
    vals0 = []
    for v in (5.0, 4.0, 3.0):  # group 0 is ahead after every chunk, then finishes
        vals0.append(np.array([v]))
        assert league.beaten(0, vals0, stop) is False
    league.finish(0)
    t.join(5)
    assert got == [False, True, True, True]  # chunk 0 never counts; behind twice -> stop
    assert [league.beaten(2, [np.array([99.0])] * (i + 1), stop) for i in range(3)] == [False] * 3


def test_run_loop_rivals_stop_dominated_groups_deterministically():
    """A strongly regularised group behind a weak one stops early (its history repeats from
    then on), the same way on one worker or two, and the winning group trains as without
    rivals."""
    p0, a, mk, x, y, w, _ = _problem(4)
    lam = np.array([1e-3, 1e-3, 0.1, 0.1])
    gd = graphdef_of(CFG)
    rng = np.random.default_rng(5)
    wv = (rng.random(w.shape) < 0.3).astype(float)
    wt = 1.0 - wv
    spec = tl.LoopSpec(steps=200, chunk=20)
    kw = {"group": 2, "w_val": wv, "patience": 3}
    runs = [
        tl.run_loop(
            gd, tl.Problem(p0, a, mk, x, y, wt, lam), spec, workers=k, rivals=np.zeros(4), **kw
        )
        for k in (1, 2)
    ]
    free, hf = tl.run_loop(gd, tl.Problem(p0, a, mk, x, y, wt, lam), spec, workers=2, **kw)
    (one, h1), (two, h2) = runs
    np.testing.assert_array_equal(h1["val_mae_mm"], h2["val_mae_mm"])
    for u, v, f in zip(_leaves(one), _leaves(two), _leaves(free), strict=True):
        np.testing.assert_array_equal(u, v)
        np.testing.assert_allclose(u[:2], f[:2], rtol=1e-6, atol=1e-7)
    v = h1["val_mae_mm"]
    assert v[:, :2].mean(1).min() < v[:, 2:].mean(1).min()  # the weak prior wins here
    stopped = np.flatnonzero(np.all(v[1:, 2:] == v[-1, 2:], axis=1))[0]
    assert stopped <= 4  # behind from the start: stopped after ~patience chunks
    assert not np.all(hf["val_mae_mm"][stopped + 1 :, 2:] == hf["val_mae_mm"][-1, 2:])


def test_lbfgs_memory_size_is_the_states_and_more_pairs_converge_further():
    """``init``'s memory sets every later step's memory; on an ill-conditioned quadratic 10
    pairs reach a lower objective than 5 in the same iterations (the reason fits keep 10:
    lbfgs.MEMORY)."""
    import jax
    import jax.numpy as jnp

    from cablecal.learn import lbfgs
    from cablecal.learn.trainloop import LoopSpec

    assert LoopSpec().memory == lbfgs.MEMORY == 10
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(40, 40)))
    h = jnp.asarray(q @ np.diag(np.logspace(0, 4, 40)) @ q.T, jnp.float32)
    fun = lambda z: 0.5 * z @ h @ z  # noqa: E731
    z0 = jnp.asarray(rng.normal(size=40), jnp.float32)
    final = {}
    for mem in (5, 10):
        st = lbfgs.init(fun, z0, mem)
        assert st.s.shape == (mem, 40) and st.sy.shape == (mem, mem)
        step = jax.jit(lambda z, s, k: lbfgs.step(fun, z, s, k))
        z = z0
        for k in range(60):
            z, st = step(z, st, jnp.int32(k))
        assert st.s.shape == (mem, 40)
        final[mem] = float(fun(z))
    assert final[10] < final[5] < float(fun(z0))
