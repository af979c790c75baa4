"""The simulated worlds: MJCF of the cable robot, per-world randomisation, static predictor.

One *world* is one sample: the true robot (nominal + ``[errors]`` + per-world ``[randomize]``
draws) with the winches holding the lengths the controller commanded for one target. Cables are
MJX spatial tendons from an anchor site (the pulley exit point, frozen at the predicted rest
pose) to the payload site with a dead-band spring (``stiffness=k``, ``springlength="0 L"``).
:func:`randomize` sets those per-world fields on a batched MJX model, as in mujoco_playground.
The settle itself is in :mod:`cablecal.sim.settle`.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cablecal.sim.oracle import newton_step
from cablecal.sim.rig import layer_length_m, series_stiffness
from cablecal.sim.robot import Randomization, Robot, command_lengths, pulley_geometry

__all__ = [
    "World",
    "Spans",
    "BATCHED_FIELDS",
    "import_mjx",
    "model_xml",
    "make_mjx_model",
    "draw_worlds",
    "rest_lengths",
    "oracle_worlds",
    "predictor",
    "spans",
    "randomize",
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
      compliance_m_per_n: (B, n) mount compliances (m/N), or None: rigid mounts.
      drum: (B, n, 4) each winch's first change-over (m), step, cable per layer (m) and
        smoothing width (m) (:func:`cablecal.sim.rig.layer_length_m`), or None: one layer.
    """

    anchors_m: jax.Array
    ea_n: jax.Array
    winch_scale: jax.Array
    winch_homing_m: jax.Array
    mass_kg: jax.Array
    compliance_m_per_n: jax.Array | None = None
    drum: jax.Array | None = None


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
    "tendon_range",
    "body_mass",
    "dof_damping",
    "body_pos",
)
"""The MJX model fields that :func:`randomize` sets per world (``tendon_range`` only carries
the catenary's parameters for :mod:`cablecal.sim.sag`; tendons are never limited)."""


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
    return _rig(robot, jax.vmap(one)(keys, masses))


def _rig(robot: Robot, world: World) -> World:
    """``world`` with the robot's mount compliance and drum layers (where it has them)."""
    b, n = world.winch_scale.shape
    if robot.errors.compliance_m_per_n is not None:
        c = jnp.asarray(robot.errors.compliance_m_per_n, jnp.float32)
        world = world.replace(compliance_m_per_n=jnp.broadcast_to(c, (b, n)))
    if robot.drum is not None:
        change, step, layer, smooth = robot.drum
        cols = (change, step, (layer,) * n, (smooth,) * n)
        d = jnp.asarray(np.stack([np.asarray(v, np.float64) for v in cols], -1), jnp.float32)
        world = world.replace(drum=jnp.broadcast_to(d, (b, n, 4)))
    return world


def rest_lengths(world: World, lengths_m: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(L, k)``: (B, n) rest lengths (1 + scale) * commanded + homing (m) and EA / L (N/m).

    With drum layers the rest lengths add :func:`cablecal.sim.rig.layer_length_m`; with mount
    compliance ``k`` is the cable's and the mount's in series,
    :func:`cablecal.sim.rig.series_stiffness` (exact for straight cables)."""
    rest = (1.0 + world.winch_scale) * lengths_m + world.winch_homing_m
    if world.drum is not None:
        d = world.drum
        rest = rest + layer_length_m(lengths_m, d[..., 0], d[..., 1], d[..., 2:3], d[..., 3:4])
    if world.compliance_m_per_n is not None:
        return rest, series_stiffness(rest, world.ea_n[:, None], world.compliance_m_per_n)
    return rest, world.ea_n[:, None] / rest


def predictor(
    robot: Robot,
    world: World,
    lengths_m: jax.Array,
    command_m: jax.Array,
    iterations: int | jax.Array | None = None,
):
    """(B, 3) static predictor of the rest attachment point: the settle's initial state.

    ``iterations`` (default ``sim.predictor_iterations``; a traced count is fine, so one
    compiled settle serves every count) Newton steps of the oracle's energy (exact pulley law
    when the radius is > 0) from the commanded attachment point.
    """
    count = robot.sim.predictor_iterations if iterations is None else iterations
    p = command_m + jnp.asarray(robot.attach_offset_m, command_m.dtype)
    rest, k = rest_lengths(world, lengths_m)
    r = float(np.asarray(robot.pulley_radius_m))

    def one(x: jax.Array, a: jax.Array, L: jax.Array, kk: jax.Array, m: jax.Array) -> jax.Array:
        def step(_: int, xx: jax.Array) -> jax.Array:
            return newton_step(xx, a, L, kk, m, radius_m=r, pulley=r > 0.0, line_search=4)

        return jax.lax.fori_loop(0, count, step, x)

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
    predictor_iterations: int | jax.Array | None = None,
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
      predictor_iterations: Newton steps of the static predictor (default
        ``sim.predictor_iterations``; may be traced).

    Straight cables only: with cable weight (``robot.has_sag``) the worlds come from
    :func:`cablecal.sim.sag.randomize` (catenary force per step, catenary predictor);
    :func:`cablecal.sim.settle.world_models` picks the one a robot needs.

    Returns:
      ``(batched_model, in_axes)``: the model with a leading world axis on the fields above,
      and the matching ``in_axes`` pytree for ``jax.vmap``.
    """
    if robot.has_sag:
        raise ValueError("a robot with cable weight needs cablecal.sim.sag.randomize")
    world = draw_worlds(robot, keys, payload_kg)
    x0 = predictor(robot, world, lengths_m, command_m, predictor_iterations)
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
        "tendon_range": jnp.broadcast_to(jnp.asarray(mjx_model.tendon_range), (b, n, 2)),
        "body_mass": body_mass,
        "dof_damping": jnp.broadcast_to(damping[:, None], (b, 3)),
        "body_pos": jnp.broadcast_to(jnp.asarray(mjx_model.body_pos), (b, 2, 3)).at[:, 1].set(x0),
    }
    in_axes = jax.tree_util.tree_map(lambda _: None, mjx_model)
    assert set(fields) == set(BATCHED_FIELDS)
    in_axes = in_axes.tree_replace(dict.fromkeys(fields, 0))
    return mjx_model.tree_replace(fields), in_axes


def oracle_worlds(
    robot: Robot, command_m: jax.Array, payload_kg: float, key: jax.Array, randomize_worlds: bool
) -> tuple[jax.Array, World, jax.Array, jax.Array]:
    """The worlds the settle simulates for ``command_m``, for a static oracle to solve.

    World i is drawn from ``split(fold_in(key, i))[0]`` as in the settle (without the
    randomisation when ``randomize_worlds`` is False).

    Returns:
      ``(command_m (N, 3) float32, world, rest lengths (N, n) m, stiffness (N, n) N/m)``.
    """
    cmd = jnp.asarray(command_m, jnp.float32)
    index = jnp.arange(cmd.shape[0], dtype=jnp.int32)
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key, i))[0])(index)
    nominal = robot if randomize_worlds else robot.replace(randomization=Randomization())
    world = draw_worlds(nominal, keys, payload_kg)
    rest, k = rest_lengths(world, command_lengths(robot, cmd))
    return cmd, world, rest, k
