"""The platform settle's straggler rounds: each world runs the steps it would in one loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from cablecal.sim.platform_rounds import StragglerRounds

CHECK_EVERY = 10


@struct.dataclass
class _Worlds:
    """A stand-in for a batched MJX model: world i settles after ``need[i]`` steps."""

    need: jax.Array
    gain: jax.Array

    def tree_replace(self, fields: dict) -> _Worlds:
        return self.replace(**fields)


@struct.dataclass
class _State:
    qpos: jax.Array


def _run(model, data, done0=False, steps0=0, limit=10**6):
    """One world: ``check_every`` steps at a time until settled (as the settle's loop)."""

    def cond(c):
        return ~c[1] & (c[2] < limit)

    def body(c):
        d, _, steps = c
        d = d.replace(qpos=d.qpos + model.gain * CHECK_EVERY)
        steps = steps + CHECK_EVERY
        return d, steps >= model.need, steps

    return jax.lax.while_loop(cond, body, (data, jnp.bool_(done0), jnp.int32(steps0)))


@pytest.mark.fast
@pytest.mark.parametrize("budget", [600, 40])
def test_rounds_run_every_world_the_steps_of_one_loop(budget):
    rng = np.random.default_rng(0)
    b = 64
    need = np.where(rng.random(b) < 0.8, 10, rng.integers(2, 40, b) * 10).astype(np.int32)
    model = _Worlds(need=jnp.asarray(need), gain=jnp.asarray(rng.random(b), jnp.float32))
    in_axes = _Worlds(need=0, gain=0)
    data = _State(qpos=jnp.zeros((b, 3)))
    axes = (in_axes, 0, 0, 0, None)
    done0, steps0 = jnp.zeros(b, bool), jnp.zeros(b, jnp.int32)
    one = jax.vmap(_run, in_axes=axes)(model, data, done0, steps0, budget)
    rounds = StragglerRounds(_run, in_axes, ("need", "gain"), CHECK_EVERY, 0.125)
    got = jax.jit(lambda m, d: rounds(m, d, budget))(model, data)
    np.testing.assert_array_equal(np.asarray(got[2]), np.minimum(need, budget))
    for a, r in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(r))
    assert np.asarray(got[1]).sum() == (need <= budget).sum()
