"""The stragglers of a large batch of platform worlds, settled in rounds.

A vmapped ``lax.while_loop`` runs every world as long as the slowest one. From
:data:`ROUNDS_FROM` worlds the platform settle
(:func:`cablecal.sim.platform_settle.settle_platform`) runs every world's first settle check,
then gathers the worlds still moving into rounds of a fraction of the batch (as the point
mass's settle does, :func:`cablecal.sim.settle.settle`). Every world runs the same steps, and
is checked at the same steps, as in one loop.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["ROUNDS_FROM", "StragglerRounds"]

ROUNDS_FROM = 4096
"""Batches of at least this many worlds run their stragglers in rounds (smaller ones, the CPU's
chunks of up to 2,048 worlds, keep one vmapped loop: one traced copy of the step)."""


@dataclasses.dataclass(frozen=True)
class StragglerRounds:
    """The settle of a large batch: every world's first check, then rounds of the stragglers.

    Each round gathers up to ``tail_fraction`` of the batch from the worlds still moving and
    runs them ``check_every`` steps more, or, once all of them fit in one round, to the budget;
    so the batch costs about the sum of its worlds' steps, not its size times the slowest
    world's (``platform4``: 22 steps mean, up to 240 in 262,144 worlds).
    """

    run: Any
    in_axes: Any
    fields: tuple[str, ...]
    check_every: int
    tail_fraction: float

    def __call__(self, model: Any, data: Any, budget: Any) -> tuple[Any, jax.Array, jax.Array]:
        b = data.qpos.shape[0]
        cap = max(1, int(b * self.tail_fraction))
        axes = (self.in_axes, 0, 0, 0, 0)
        first = jnp.full(b, jnp.minimum(budget, self.check_every), jnp.int32)
        st = jax.vmap(self.run, in_axes=axes)(model, data, jnp.zeros(b, bool), first * 0, first)
        batched = [k for k in self.fields if getattr(self.in_axes, k) == 0]

        def moving(st: tuple) -> jax.Array:
            return ~st[1] & (st[2] < budget)

        def one_round(st: tuple) -> tuple:
            mask = moving(st)
            idx = jnp.nonzero(mask, size=cap, fill_value=b)[0]
            take = jnp.minimum(idx, b - 1)
            sub_m = model.tree_replace({k: getattr(model, k)[take] for k in batched})
            sub = jax.tree_util.tree_map(lambda x: x[take], st)
            more = jnp.minimum(sub[2] + self.check_every, budget)
            limit = jnp.where(jnp.sum(mask) <= cap, budget, more).astype(jnp.int32)
            sub = jax.vmap(self.run, in_axes=axes)(sub_m, *sub, limit)
            return jax.tree_util.tree_map(lambda f, p: f.at[idx].set(p, mode="drop"), st, sub)

        return jax.lax.while_loop(lambda st: jnp.any(moving(st)), one_round, st)
