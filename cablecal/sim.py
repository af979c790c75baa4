"""MuJoCo MJX model of the cable robot, per-world randomisation and the vmapped settle.

One *world* is one sample: the true robot (nominal + ``[errors]`` + per-world ``[randomize]``
draws) with the winches holding the lengths the controller commanded for one target. Cables are
MJX spatial tendons from an anchor site to the payload site with a dead-band spring
(``stiffness=k``, ``springlength="0 L"``): tension ``k (len - L)`` when taut, none when slack.
The payload is a point mass on three slide joints (x, y, z) at the attachment point, with joint
damping ``c = damping_per_sqrt_kg * sqrt(m)``; contacts and constraints are disabled.

Pulleys (``frame.pulley_radius_m > 0``): the real cable leaves each swivelling pulley at the
tangent exit point. The sim freezes that exit point (and the arc wrapped on the pulley) at the
world's commanded pose: the tendon runs from the frozen exit point, and its rest length is the
paid-out rest length minus the frozen arc. Over the few-mm settle this approximation stays in
the micrometre range of the exact pulley law (checked against :mod:`cablecal.physics`).

Settling starts at rest from a static predictor (``sim.predictor_iterations`` Newton steps of
the oracle's energy, :mod:`cablecal.physics`) and runs ``check_every`` steps at a time inside a
``lax.while_loop`` until every world's speed is below ``sim.settle_speed_m_per_s`` or
``sim.max_steps`` is spent; worlds still moving are reported unsettled. After the first check
the few stragglers are gathered into a batch of 1/8 the size, so the vmapped loop does not run
every world as long as the slowest one. Worlds are sharded over all ``jax.devices()``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from .errors import InputError
from .physics import equilibrium, newton_step
from .robot import Randomization, Robot, command_lengths, pulley_geometry

__all__ = [
    "World",
    "Spans",
    "import_mjx",
    "model_xml",
    "make_mjx_model",
    "draw_worlds",
    "spans",
    "randomize",
    "settle",
    "predictor",
    "ReachResult",
    "chunk_size",
    "batch_fn",
    "reach",
    "payload_key",
    "oracle_reach",
    "oracle_positions",
]


def import_mjx() -> tuple[Any, Any]:
    """``(mujoco, mujoco.mjx)``, imported with stdout silenced ("Failed to import warp")."""
    with contextlib.redirect_stdout(io.StringIO()):
        import mujoco
        from mujoco import mjx
    return mujoco, mjx


@struct.dataclass
class World:
    """Per-world true-robot parameters (leading axis B = worlds).

    Attributes:
      anchors_m: (B, n, 3) true pulley entry points (m).
      ea_n: (B,) cable axial stiffness EA (N).
      winch_scale: (B, n) winch scale errors (relative).
      winch_homing_m: (B, n) winch homing offsets (m).
      mass_kg: (B,) payload mass (kg).
    """

    anchors_m: jax.Array
    ea_n: jax.Array
    winch_scale: jax.Array
    winch_homing_m: jax.Array
    mass_kg: jax.Array


@struct.dataclass
class Spans:
    """The straight elastic spans MJX simulates (leading axis B = worlds).

    Attributes:
      start_m: (B, n, 3) where each free span starts: the anchor, or the frozen pulley exit (m).
      rest_m: (B, n) rest length of the free span (m).
      k_n_per_m: (B, n) cable stiffness EA / (whole rest length) (N/m).
      mass_kg: (B,) payload mass (kg).
    """

    start_m: jax.Array
    rest_m: jax.Array
    k_n_per_m: jax.Array
    mass_kg: jax.Array


BATCHED_FIELDS = (
    "site_pos",
    "tendon_stiffness",
    "tendon_lengthspring",
    "body_mass",
    "dof_damping",
    "body_pos",
)
"""The MJX model fields that :func:`randomize` sets per world."""


def model_xml(robot: Robot) -> str:
    """MJCF text of the cable robot (nominal anchors; worlds override them)."""
    s = robot.sim
    n = robot.n_cables
    sites = "\n".join(
        f'    <site name="anchor{i}" pos="{a[0]:.9g} {a[1]:.9g} {a[2]:.9g}" size="0.02"/>'
        for i, a in enumerate(np.asarray(robot.anchors_m))
    )
    joints = "\n".join(
        f'      <joint name="slide_{ax}" type="slide" axis="{v}" damping="1"/>'
        for ax, v in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1"))
    )
    tendons = "\n".join(
        f'    <spatial name="cable{i}" stiffness="1" springlength="0 1">\n'
        f'      <site site="anchor{i}"/>\n      <site site="payload"/>\n    </spatial>'
        for i in range(n)
    )
    return f"""<mujoco model="cablecal">
  <option timestep="{s.dt_s:.9g}" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable" constraint="disable"/>
  </option>
  <worldbody>
{sites}
    <body name="payload" pos="0 0 0">
{joints}
      <inertial pos="0 0 0" mass="1" diaginertia="1e-4 1e-4 1e-4"/>
      <site name="payload" pos="0 0 0" size="0.02"/>
    </body>
  </worldbody>
  <tendon>
{tendons}
  </tendon>
</mujoco>
"""


def make_mjx_model(robot: Robot) -> tuple[Any, Any]:
    """``(mj_model, mjx_model)`` for ``robot`` (build once, reuse for every world)."""
    mujoco, mjx = import_mjx()
    mj_model = mujoco.MjModel.from_xml_string(model_xml(robot))
    return mj_model, mjx.put_model(mj_model)


def draw_worlds(robot: Robot, keys: jax.Array, payload_kg: jax.Array) -> World:
    """Draw per-world true-robot parameters from the config's ``[randomize]`` spreads.

    Distributions (independent Gaussians, 1 sigma from ``[randomize]``; zero spread = fixed):
    mass = payload * (1 + payload_rel * N), EA = ea_n * (1 + ea_rel * N), anchors = nominal +
    errors.anchor_offset_m + anchor_m * N (per coordinate), winch scale = errors.winch_scale +
    winch_scale * N, homing = errors.winch_homing_m + winch_homing_m * N.

    Args:
      robot: the robot (nominal description, errors and spreads).
      keys: (B, 2) uint32 PRNG keys, one per world.
      payload_kg: () or (B,) nominal payload (kg).

    Returns:
      The worlds.
    """
    rz = robot.randomization
    n = robot.n_cables
    e = robot.errors

    def one(key: jax.Array, m: jax.Array) -> World:
        k1, k2, k3, k4, k5 = jax.random.split(key, 5)
        f32 = jnp.float32
        anchors = jnp.asarray(robot.anchors_m + e.anchor_offset_m, f32)
        return World(
            anchors_m=anchors + rz.anchor_m * jax.random.normal(k3, (n, 3)),
            ea_n=f32(robot.cable_ea_n) * jnp.maximum(1.0 + rz.ea_rel * jax.random.normal(k2), 0.1),
            winch_scale=jnp.asarray(e.winch_scale, f32)
            + rz.winch_scale * jax.random.normal(k4, (n,)),
            winch_homing_m=jnp.asarray(e.winch_homing_m, f32)
            + rz.winch_homing_m * jax.random.normal(k5, (n,)),
            mass_kg=m * jnp.maximum(1.0 + rz.payload_rel * jax.random.normal(k1), 0.1),
        )

    masses = jnp.broadcast_to(jnp.asarray(payload_kg, jnp.float32), keys.shape[:1])
    return jax.vmap(one)(keys, masses)


def rest_lengths(world: World, lengths_m: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(L, k)``: (B, n) rest lengths (1 + scale) * commanded + homing (m) and EA / L (N/m)."""
    rest = (1.0 + world.winch_scale) * lengths_m + world.winch_homing_m
    return rest, world.ea_n[:, None] / rest


def predictor(robot: Robot, world: World, lengths_m: jax.Array, command_m: jax.Array):
    """(B, 3) static predictor of the rest attachment point: the settle's initial state.

    ``sim.predictor_iterations`` Newton steps of the oracle's energy (exact pulley law when
    the radius is > 0) from the commanded attachment point.
    """
    p = command_m + jnp.asarray(robot.attach_offset_m, command_m.dtype)
    rest, k = rest_lengths(world, lengths_m)
    r = float(np.asarray(robot.pulley_radius_m))

    def one(x: jax.Array, a: jax.Array, L: jax.Array, kk: jax.Array, m: jax.Array) -> jax.Array:
        def step(_: int, xx: jax.Array) -> jax.Array:
            return newton_step(xx, a, L, kk, m, radius_m=r, pulley=r > 0.0, line_search=4)

        return jax.lax.fori_loop(0, robot.sim.predictor_iterations, step, x)

    return jax.vmap(one)(p, world.anchors_m, rest, k, world.mass_kg)


def spans(robot: Robot, world: World, lengths_m: jax.Array, freeze_m: jax.Array) -> Spans:
    """The straight elastic spans of each world holding the commanded cable lengths.

    Rest length L = (1 + winch_scale) * commanded + winch_homing; k = EA / L. With pulleys the
    free span starts at the cable's exit point for the attachment point ``freeze_m`` (the
    predicted rest point) and its rest length is L minus the arc wrapped on the pulley there
    (frozen-exit approximation; exact at ``freeze_m``, second order away from it).

    Args:
      robot: the robot (pulley radius).
      world: per-world parameters (B worlds).
      lengths_m: (B, n) commanded cable lengths (m).
      freeze_m: (B, 3) attachment points where the pulley exits are frozen (m).

    Returns:
      The spans.
    """
    rest, k = rest_lengths(world, lengths_m)
    r = float(np.asarray(robot.pulley_radius_m))
    if r > 0.0:
        total, exit_m = pulley_geometry(world.anchors_m, freeze_m[:, None, :], r)
        arc = total - jnp.linalg.norm(freeze_m[:, None, :] - exit_m, axis=-1)
        return Spans(exit_m, rest - arc, k, world.mass_kg)
    return Spans(world.anchors_m, rest, k, world.mass_kg)


def randomize(
    mjx_model: Any,
    keys: jax.Array,
    *,
    robot: Robot,
    payload_kg: jax.Array,
    lengths_m: jax.Array,
    command_m: jax.Array,
) -> tuple[Any, Any]:
    """Per-world MJX models (domain randomisation, in the manner of mujoco_playground).

    Draws the worlds with :func:`draw_worlds` and writes them into the model fields
    ``site_pos`` (anchors / frozen exits), ``tendon_stiffness`` (k), ``tendon_lengthspring``
    (dead band [0, L]), ``body_mass`` (payload), ``dof_damping`` (c = d sqrt(m)) and
    ``body_pos``: the payload body sits at the static predictor (where the pulley exits are
    frozen), so the slide joints start at q = 0 and the attachment point is body_pos + q.

    Args:
      mjx_model: the unbatched model from :func:`make_mjx_model`.
      keys: (B, 2) PRNG keys, one per world.
      robot: the robot.
      payload_kg: () nominal payload (kg).
      lengths_m: (B, n) commanded cable lengths (m).
      command_m: (B, 3) commanded targets (m).

    Returns:
      ``(batched_model, in_axes)``: the model with a leading world axis on the fields above,
      and the matching ``in_axes`` pytree for ``jax.vmap``.
    """
    world = draw_worlds(robot, keys, payload_kg)
    x0 = predictor(robot, world, lengths_m, command_m)
    return _apply_spans(mjx_model, spans(robot, world, lengths_m, x0), robot, x0)


def _apply_spans(mjx_model: Any, sp: Spans, robot: Robot, x0: jax.Array) -> tuple[Any, Any]:
    n = robot.n_cables
    b = sp.rest_m.shape[0]
    site_pos = jnp.broadcast_to(jnp.asarray(mjx_model.site_pos), (b, n + 1, 3))
    site_pos = site_pos.at[:, :n].set(sp.start_m)
    band = jnp.stack([jnp.zeros_like(sp.rest_m), sp.rest_m], axis=-1)
    body_mass = jnp.broadcast_to(jnp.asarray(mjx_model.body_mass), (b, 2)).at[:, 1].set(sp.mass_kg)
    damping = robot.sim.damping_per_sqrt_kg * jnp.sqrt(sp.mass_kg)
    fields = {
        "site_pos": site_pos,
        "tendon_stiffness": sp.k_n_per_m,
        "tendon_lengthspring": band,
        "body_mass": body_mass,
        "dof_damping": jnp.broadcast_to(damping[:, None], (b, 3)),
        "body_pos": jnp.broadcast_to(jnp.asarray(mjx_model.body_pos), (b, 2, 3)).at[:, 1].set(x0),
    }
    in_axes = jax.tree_util.tree_map(lambda _: None, mjx_model)
    assert set(fields) == set(BATCHED_FIELDS)
    in_axes = in_axes.tree_replace(dict.fromkeys(fields, 0))
    return mjx_model.tree_replace(fields), in_axes


def settle(
    batched_model: Any,
    in_axes: Any,
    robot: Robot,
    *,
    max_steps: int | None = None,
    first_steps: int | None = None,
    tail_fraction: float = 0.125,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Step every world from rest at q = 0 until it settles (or the budget is spent).

    Every ``sim.check_every`` steps a world is tested: it is settled when its mean speed over
    the last chunk of steps (displacement / time, which float32 force jitter cannot fake) is
    below ``sim.settle_speed_m_per_s`` and its instantaneous speed below 10x that. Settled
    worlds stop (``lax.while_loop``; under ``vmap`` finished worlds are frozen).

    A vmapped while loop runs as long as its slowest world, so the settle runs in two phases:
    all worlds for ``first_steps``, then only the stragglers, gathered into a batch of
    ``tail_fraction`` of the worlds (all worlds again if there are more stragglers than that).

    Args:
      batched_model: per-world models from :func:`randomize`.
      in_axes: their ``in_axes``.
      robot: the robot (``sim`` settings).
      max_steps: override of ``robot.sim.max_steps``.
      first_steps: steps of the first phase (default ``check_every``: one settle test).
      tail_fraction: size of the straggler batch relative to all worlds (0: one phase).

    Returns:
      ``(x_m, settled, steps)``: (B, 3) final attachment points (m), (B,) bool settled,
      (B,) int32 steps simulated per world.
    """
    _, mjx = import_mjx()
    s = robot.sim
    budget = s.max_steps if max_steps is None else max_steps
    first = min(budget, s.check_every if first_steps is None else first_steps)
    tol = s.settle_speed_m_per_s
    span_s = s.check_every * s.dt_s

    def init(model: Any) -> Any:
        data = mjx.make_data(model)
        return data.replace(qpos=jnp.zeros_like(data.qpos), qvel=jnp.zeros_like(data.qvel))

    def run(model: Any, data: Any, done0: jax.Array, steps0: jax.Array, limit: int):
        def cond(c: tuple[Any, jax.Array, jax.Array]) -> jax.Array:
            _, done, steps = c
            return jnp.logical_and(~done, steps < limit)

        def body(c: tuple[Any, jax.Array, jax.Array]) -> tuple[Any, jax.Array, jax.Array]:
            d0, _, steps = c
            d = jax.lax.fori_loop(0, s.check_every, lambda _, dd: mjx.step(model, dd), d0)
            mean_speed = jnp.linalg.norm(d.qpos - d0.qpos) / span_s
            done = (mean_speed < tol) & (jnp.linalg.norm(d.qvel) < 10.0 * tol)
            return d, done, steps + s.check_every

        return jax.lax.while_loop(cond, body, (data, done0, steps0))

    def run_all(model: Any, data: Any, done: jax.Array, steps: jax.Array, limit: int):
        return jax.vmap(lambda m, d, o, t: run(m, d, o, t, limit), in_axes=(in_axes, 0, 0, 0))(
            model, data, done, steps
        )

    b = batched_model.body_mass.shape[0]
    data = jax.vmap(init, in_axes=(in_axes,))(batched_model)
    zeros = jnp.zeros(b, jnp.int32)
    data, done, steps = run_all(batched_model, data, jnp.zeros(b, bool), zeros, first)
    cap = int(b * tail_fraction)
    if budget > first and cap >= 1:
        batched = [k for k in BATCHED_FIELDS if getattr(in_axes, k) == 0]

        def tail(c: tuple[Any, jax.Array, jax.Array]) -> tuple[Any, jax.Array, jax.Array]:
            d, o, t = c
            idx = jnp.nonzero(~o, size=cap, fill_value=b)[0]
            take = jnp.minimum(idx, b - 1)
            sub_m = batched_model.tree_replace(
                {k: getattr(batched_model, k)[take] for k in batched}
            )
            sub = jax.tree_util.tree_map(lambda x: x[take], (d, o, t))
            sub = run_all(sub_m, *sub, budget)
            return jax.tree_util.tree_map(
                lambda full, part: full.at[idx].set(part, mode="drop"), (d, o, t), sub
            )

        def everyone(c: tuple[Any, jax.Array, jax.Array]) -> tuple[Any, jax.Array, jax.Array]:
            return run_all(batched_model, *c, budget)

        few = jnp.sum(~done) <= cap
        data, done, steps = jax.lax.cond(few, tail, everyone, (data, done, steps))
    return batched_model.body_pos[:, 1] + data.qpos, done, steps


# ----------------------------------------------------------------------------- batch driver

ProgressFn = Callable[[int, int, dict[str, Any]], None]
MAX_CHUNK = 65536
"""Worlds per compiled call; bigger requests are split (bounded memory for 1e7 samples)."""


@dataclasses.dataclass(frozen=True)
class ReachResult:
    """Where the simulated robot came to rest for each command.

    Attributes:
      measured_m: (N, 3) measured target positions (rest attachment point - attach offset,
        plus tracker noise when asked for), robot frame (m).
      settled: (N,) True where the world settled within ``sim.max_steps``.
      steps: (N,) simulation steps each world ran.
    """

    measured_m: np.ndarray
    settled: np.ndarray
    steps: np.ndarray


_CACHE: dict[tuple[Any, ...], Callable[..., Any]] = {}


def chunk_size(n: int, *, max_chunk: int = MAX_CHUNK) -> int:
    """Worlds per call for n requested: a power of two >= 256, a multiple of the devices."""
    ndev = len(jax.devices())
    c = min(max(256, 1 << max(0, (n - 1).bit_length())), max_chunk)
    return -(-c // ndev) * ndev


def batch_fn(
    robot: Robot, chunk: int, *, noise: bool, randomize_worlds: bool, max_steps: int | None
) -> Callable[..., tuple[jax.Array, jax.Array, jax.Array]]:
    """The jitted, device-sharded ``f(key (2,), index (C,), command (C, 3), payload ())``.

    Worlds are sharded over all ``jax.devices()`` with ``jax.shard_map`` (each device runs its
    own early-stopping settle loop). Each world's key is ``fold_in(key, index)``, so a world's
    draws and noise do not depend on the chunking. Returns ``(measured (C, 3), settled (C,),
    steps (C,))``. Compiled functions are cached per configuration and chunk size.
    """
    ndev = len(jax.devices())
    cache_key = (
        robot.config_hash,
        repr(robot.sim),
        repr(robot.randomization),
        chunk,
        noise,
        randomize_worlds,
        max_steps,
        ndev,
    )
    if cache_key in _CACHE:
        return _CACHE[cache_key]
    _, mjx_model = make_mjx_model(robot)
    nominal = robot if randomize_worlds else robot.replace(randomization=Randomization())
    off = jnp.asarray(robot.attach_offset_m, jnp.float32)

    def local(key: jax.Array, index: jax.Array, command: jax.Array, payload: jax.Array):
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(index)
        pair = jax.vmap(jax.random.split)(keys)
        model_b, in_axes = randomize(
            mjx_model,
            pair[:, 0],
            robot=nominal,
            payload_kg=payload,
            lengths_m=command_lengths(robot, command),
            command_m=command,
        )
        x, ok, steps = settle(model_b, in_axes, robot, max_steps=max_steps)
        measured = x - off
        if noise:
            dist = jnp.linalg.norm(measured - jnp.asarray(robot.tracker_m, jnp.float32), axis=-1)
            sigma = jnp.float32(robot.noise_base_m) + jnp.float32(robot.noise_per_m) * dist
            z = jax.vmap(lambda k: jax.random.normal(k, (3,)))(pair[:, 1])
            measured = measured + sigma[:, None] * z
        return measured, ok, steps

    mesh = Mesh(np.asarray(jax.devices()), ("w",))
    fn = jax.jit(
        jax.shard_map(
            local,
            mesh=mesh,
            in_specs=(P(), P("w"), P("w"), P()),
            out_specs=(P("w"), P("w"), P("w")),
            check_vma=False,
        )
    )
    _CACHE[cache_key] = fn
    return fn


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

    Pure and jit-able (``robot`` closed over): :func:`cablecal.physics.equilibrium` with the
    exact pulley law (no frozen exits) for world i drawn from ``fold_in(key, i)``.

    Args:
      robot: the robot.
      command_m: (N, 3) commands (m).
      payload_kg: payload (kg).
      key: (2,) base key, :func:`payload_key`.
      randomize_worlds: as in :func:`reach`.
    """
    cmd = jnp.asarray(command_m, jnp.float32)
    index = jnp.arange(cmd.shape[0], dtype=jnp.int32)
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key, i))[0])(index)
    nominal = robot if randomize_worlds else robot.replace(randomization=Randomization())
    world = draw_worlds(nominal, keys, payload_kg)
    rest, k = rest_lengths(world, command_lengths(robot, cmd))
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


def reach(
    robot: Robot,
    command_m: np.ndarray,
    payload_kg: float,
    *,
    seed: int = 0,
    noise: bool = True,
    progress: ProgressFn | None = None,
    randomize_worlds: bool = True,
    max_steps: int | None = None,
    max_chunk: int = MAX_CHUNK,
) -> ReachResult:
    """Send ``command_lengths(robot, command_m)`` to the simulated true robot; where does it stop?

    Args:
      robot: the robot (nominal description + errors; ``[randomize]`` spreads per world).
      command_m: (N, 3) command positions (m); their cable lengths go to the winches.
      payload_kg: payload (kg).
      seed: random seed (world draws and tracker noise); same seed, same result.
      noise: add tracker noise (sigma = noise_base_m + noise_per_m * distance to tracker_m).
      progress: ``progress(done, total, info)`` after each chunk of worlds.
      randomize_worlds: apply the ``[randomize]`` spreads (False: every world is the
        nominal-plus-errors robot).
      max_steps: override of ``sim.max_steps`` (testing).
      max_chunk: most worlds per compiled call.

    Returns:
      The measured positions, settled flags and step counts.

    Raises:
      InputError: ``command_m`` is not a non-empty (N, 3) finite array, or payload <= 0.
    """
    cmd = np.asarray(command_m, dtype=np.float64)
    if cmd.ndim != 2 or cmd.shape[1] != 3 or cmd.shape[0] == 0 or not np.all(np.isfinite(cmd)):
        raise InputError(f"command_m: expected a non-empty finite (N, 3) array, got {cmd.shape}")
    if not (np.isfinite(payload_kg) and payload_kg > 0):
        raise InputError(f"--payload: must be > 0 kg, got {payload_kg}")
    n = cmd.shape[0]
    chunk = chunk_size(n, max_chunk=max_chunk)
    fn = batch_fn(robot, chunk, noise=noise, randomize_worlds=randomize_worlds, max_steps=max_steps)
    key = payload_key(seed, payload_kg)
    outs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    unsettled = 0
    for start in range(0, n, chunk):
        part = cmd[start : start + chunk]
        pad = chunk - part.shape[0]
        if pad:
            part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
        index = np.arange(start, start + chunk, dtype=np.int32)
        m, ok, st = fn(key, index, part.astype(np.float32), np.float32(payload_kg))
        m, ok, st = (np.asarray(v)[: chunk - pad] for v in (m, ok, st))
        outs.append((m, ok, st))
        unsettled += int(np.sum(~ok))
        if progress is not None:
            progress(min(start + chunk, n), n, {"unsettled": unsettled})
    return ReachResult(
        measured_m=np.concatenate([o[0] for o in outs]).astype(np.float64),
        settled=np.concatenate([o[1] for o in outs]).astype(bool),
        steps=np.concatenate([o[2] for o in outs]).astype(np.int64),
    )
