"""The exact static rest positions of the worlds that :func:`cablecal.sim.settle.reach` simulates.

Each payload's worlds draw their randomness from one base key (:func:`payload_key`); world i
uses ``fold_in(key, i)``. :func:`oracle_positions` solves the same worlds with the static
equilibrium oracle (:mod:`cablecal.sim.oracle`, exact pulley law) instead of MJX: the reference
the settle is tested against.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.sim import sag
from cablecal.sim.oracle import equilibrium
from cablecal.sim.robot import Robot
from cablecal.sim.worlds import oracle_worlds

__all__ = ["payload_key", "oracle_positions", "oracle_reach"]


def payload_key(seed: int, payload_kg: float) -> jax.Array:
    """(2,) base PRNG key of one payload's worlds; world i uses ``fold_in(key, i)``."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), int(round(payload_kg * 1000)))


def oracle_positions(
    robot: Robot,
    command_m: jax.Array,
    payload_kg: float,
    key: jax.Array,
    *,
    randomize_worlds: bool = True,
) -> jax.Array:
    """(N, 3) exact static rest positions (no noise) of the worlds :func:`reach` simulates.

    Pure and jit-able (``robot`` closed over): :func:`cablecal.sim.oracle.equilibrium` with the
    exact pulley law (no frozen exits) for world i drawn from ``fold_in(key, i)``; with cable
    weight, the catenary equilibrium (:func:`cablecal.sim.sag.oracle_positions`).

    Args:
      robot: the robot.
      command_m: (N, 3) commands (m).
      payload_kg: payload (kg).
      key: (2,) base key, :func:`payload_key`.
      randomize_worlds: as in :func:`reach`.
    """
    if robot.has_sag:
        return sag.oracle_positions(
            robot, command_m, payload_kg, key, randomize_worlds=randomize_worlds
        )
    cmd, world, rest, k = oracle_worlds(robot, command_m, payload_kg, key, randomize_worlds)
    off = jnp.asarray(robot.attach_offset_m, jnp.float32)
    r = float(np.asarray(robot.pulley_radius_m))
    solve = jax.vmap(lambda x, a, L, kk, m: equilibrium(x, a, L, kk, m, radius_m=r, pulley=r > 0.0))
    return solve(cmd + off, world.anchors_m, rest, k, world.mass_kg) - off


def oracle_reach(
    robot: Robot,
    command_m: np.ndarray,
    payload_kg: float,
    *,
    seed: int = 0,
    randomize_worlds: bool = True,
) -> np.ndarray:
    """(N, 3) :func:`oracle_positions` for :func:`reach`'s worlds of ``seed`` (m, float64)."""
    fn = jax.jit(
        lambda c, m, key: oracle_positions(robot, c, m, key, randomize_worlds=randomize_worlds)
    )
    x = fn(
        jnp.asarray(command_m, jnp.float32), jnp.float32(payload_kg), payload_key(seed, payload_kg)
    )
    return np.asarray(x, dtype=np.float64)
