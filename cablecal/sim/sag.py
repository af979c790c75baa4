"""Sagging cables in the MJX settle: the elastic catenary as a per-step force on the payload.

MJX tendons are straight springs and cannot express a catenary (and cables as chains of bodies
are far too slow, see the MJX notes), so when ``cable.weight_n_per_m > 0`` the worlds keep
their tendons with zero stiffness and, before every ``mjx.step``, the payload gets the catenary
cables' force (:func:`cablecal.sim.catenary.cable_force`, pulleys included, at the current
attachment point) in ``qfrc_applied`` (the three slide joints are the world axes, so the joint
force is the Cartesian force). Gravity, damping and integration stay MuJoCo's.

Per-world values the force needs travel in the batched model, so the settle's straggler gather
carries them like every other per-world field: ``site_pos`` holds the true pulley entry points,
``tendon_lengthspring[:, 1]`` the paid-out rest lengths, and ``tendon_range`` (unused: tendons
are not limited and constraints are disabled) holds ``[EA, w]`` per cable.

The static predictor (the settle's initial state) and the oracle are the catenary equilibrium
of :func:`cablecal.sim.catenary_oracle.equilibrium`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.sim import catenary_oracle, worlds
from cablecal.sim.robot import Robot
from cablecal.sim.worlds import BATCHED_FIELDS, World, draw_worlds, oracle_worlds, rest_lengths

__all__ = [
    "world_models",
    "FORCE_ITERATIONS",
    "ORACLE_ITERATIONS",
    "predictor",
    "randomize",
    "stepper",
    "oracle_positions",
]

FORCE_ITERATIONS = 6
"""Newton iterations of each cable's tensions in the per-step force (float32 converges in 4-5)."""
ORACLE_ITERATIONS = 12
"""Catenary Newton steps of :func:`oracle_positions` (after the straight-cable start)."""


def _solve(
    robot: Robot,
    world: World,
    rest: jax.Array,
    x0: jax.Array,
    iterations: int | jax.Array,
    solver: Callable[..., jax.Array] = catenary_oracle.equilibrium,
):
    """(B, 3) catenary rest points of the worlds by ``solver``: ``catenary_oracle.equilibrium``,
    or ``catenary_oracle.rest_position`` for a traced ``iterations``."""
    r = jnp.asarray(robot.pulley_radius_m, x0.dtype)
    w = jnp.asarray(robot.cable_weight_n_per_m, x0.dtype)

    def one(x: jax.Array, a: jax.Array, L: jax.Array, ea: jax.Array, m: jax.Array) -> jax.Array:
        return solver(x, a, L, ea, w, m, r, iterations=iterations)

    return jax.vmap(one)(x0, world.anchors_m, rest, world.ea_n, world.mass_kg)


def predictor(
    robot: Robot,
    world: World,
    lengths_m: jax.Array,
    command_m: jax.Array,
    iterations: int | jax.Array | None = None,
):
    """(B, 3) catenary static predictor of the rest attachment point (the settle's start).

    ``iterations`` (default ``sim.predictor_iterations``) catenary Newton steps after a start
    at the straight elastic cables' rest point; 0 starts the settle at the commanded
    attachment point. A traced ``iterations`` gives one program for every count.
    """
    p = command_m + jnp.asarray(robot.attach_offset_m, command_m.dtype)
    rest, _ = rest_lengths(world, lengths_m)
    if iterations is not None:
        x = _solve(robot, world, rest, p, iterations, catenary_oracle.rest_position)
        return jnp.where(jnp.asarray(iterations) == 0, p, x)
    if robot.sim.predictor_iterations == 0:
        return p
    return _solve(robot, world, rest, p, robot.sim.predictor_iterations)


def randomize(
    mjx_model: Any,
    keys: jax.Array,
    *,
    robot: Robot,
    payload_kg: jax.Array,
    lengths_m: jax.Array,
    command_m: jax.Array,
    predictor_iterations: int | jax.Array | None = None,
) -> tuple[Any, Any]:
    """Per-world MJX models for sagging cables (same contract as ``worlds.randomize``).

    Args:
      mjx_model: the unbatched model from :func:`cablecal.sim.worlds.make_mjx_model`.
      keys: (B, 2) PRNG keys, one per world.
      robot: the robot (``cable_weight_n_per_m > 0``).
      payload_kg: () nominal payload (kg).
      lengths_m: (B, n) commanded cable lengths (m).
      command_m: (B, 3) commanded targets (m).
      predictor_iterations: catenary Newton steps of the predictor (default
        ``sim.predictor_iterations``; may be traced).

    Returns:
      ``(batched_model, in_axes)`` with the fields of ``BATCHED_FIELDS`` batched: the payload
      body at the catenary predictor, tendons without stiffness, the catenary's parameters.
    """
    world = draw_worlds(robot, keys, payload_kg)
    x0 = predictor(robot, world, lengths_m, command_m, predictor_iterations)
    rest, _ = rest_lengths(world, lengths_m)
    n = robot.n_cables
    b = rest.shape[0]
    site_pos = jnp.broadcast_to(jnp.asarray(mjx_model.site_pos), (b, n + 1, 3))
    w = jnp.full_like(rest, float(np.asarray(robot.cable_weight_n_per_m)))
    body_mass = jnp.broadcast_to(jnp.asarray(mjx_model.body_mass), (b, 2))
    damping = robot.sim.damping_per_sqrt_kg * jnp.sqrt(world.mass_kg)
    fields = {
        "site_pos": site_pos.at[:, :n].set(world.anchors_m),
        "tendon_stiffness": jnp.zeros_like(rest),
        "tendon_lengthspring": jnp.stack([jnp.zeros_like(rest), rest], axis=-1),
        "tendon_range": jnp.stack([jnp.broadcast_to(world.ea_n[:, None], rest.shape), w], -1),
        "body_mass": body_mass.at[:, 1].set(world.mass_kg),
        "dof_damping": jnp.broadcast_to(damping[:, None], (b, 3)),
        "body_pos": jnp.broadcast_to(jnp.asarray(mjx_model.body_pos), (b, 2, 3)).at[:, 1].set(x0),
    }
    assert set(fields) == set(BATCHED_FIELDS)
    in_axes = jax.tree_util.tree_map(lambda _: None, mjx_model)
    in_axes = in_axes.tree_replace(dict.fromkeys(fields, 0))
    return mjx_model.tree_replace(fields), in_axes


def stepper(mjx: Any, robot: Robot) -> Callable[[Any, Any], Any]:
    """``step(model, data) -> data``: ``mjx.step``, with the catenary force first when sagging.

    Args:
      mjx: the ``mujoco.mjx`` module.
      robot: the robot; without cable weight this is plain ``mjx.step``.

    Returns:
      The step function for one (unbatched) world.
    """
    if not robot.has_sag:
        return mjx.step
    n = robot.n_cables
    r = float(np.asarray(robot.pulley_radius_m))

    def step(model: Any, data: Any) -> Any:
        x = model.body_pos[1] + data.qpos
        anchors = model.site_pos[:n]
        rest = model.tendon_lengthspring[:, 1]
        ea, w = model.tendon_range[:, 0], model.tendon_range[0, 1]
        f = catenary_oracle.net_force(x, anchors, rest, ea, w, 0.0, r, iterations=FORCE_ITERATIONS)
        return mjx.step(model, data.replace(qfrc_applied=f.astype(data.qfrc_applied.dtype)))

    return step


def oracle_positions(
    robot: Robot,
    command_m: jax.Array,
    payload_kg: float,
    key: jax.Array,
    *,
    randomize_worlds: bool = True,
) -> jax.Array:
    """(N, 3) exact catenary rest positions (no noise) of the worlds the settle simulates.

    Same worlds and keys as :func:`cablecal.sim.statics.oracle_positions`; float32.
    """
    cmd, world, rest, _ = oracle_worlds(robot, command_m, payload_kg, key, randomize_worlds)
    off = jnp.asarray(robot.attach_offset_m, jnp.float32)
    return _solve(robot, world, rest, cmd + off, ORACLE_ITERATIONS) - off


def world_models(
    mjx_model: Any, keys: jax.Array, *, robot: Robot, **fields: Any
) -> tuple[Any, Any]:
    """Per-world models of ``robot``: :func:`randomize` for cables with weight, else
    :func:`cablecal.sim.worlds.randomize` (same arguments, same ``(model, in_axes)``)."""
    fn = randomize if robot.has_sag else worlds.randomize
    return fn(mjx_model, keys, robot=robot, **fields)
