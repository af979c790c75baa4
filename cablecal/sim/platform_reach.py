"""Where a platform robot comes to rest for its commands: the worlds, the MJX settle, the tracker.

The platform counterpart of the point mass's compiled settle in :mod:`cablecal.sim.settle`
(whose :func:`~cablecal.sim.settle.reach` calls :func:`platform_reach` for a robot with a
``[platform]``). World i is the true robot (anchors, winches, EA and payload drawn by
:func:`cablecal.sim.worlds.draw_worlds` from ``fold_in(key, i)``, exactly as for the point mass;
the true platform: nominal + ``attachment_offset_m``, ``com_offset_m``, ``tool_offset_m``)
holding the lengths the controller commands (:func:`cablecal.sim.robot.command_lengths`: the
platform IK, or the point-mass lengths where ``controller_attachments`` is off). It settles from
the commanded pose (:func:`cablecal.sim.platform_settle.platform_settle`, then the float64
finish of :mod:`cablecal.sim.platform_finish`: two Newton steps of the exact statics, which take
the float32 settle's last um and urad); the tracker reads the true tool point ``r + R t`` with
the point mass's noise (``noise_base_m + noise_per_m * distance``) and, where the platform has
>= 3 reflectors, the orientation with the noise a rigid fit of those reflectors has: ``sigma /
baseline`` per axis (rad), ``baseline`` the reflectors' RMS distance from their centroid.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.programs import value_digest
from cablecal.rotation import log_rotation
from cablecal.sim.platform import commanded_pose, mass_properties
from cablecal.sim.platform_finish import finish_and_measure
from cablecal.sim.platform_oracle import equilibrium, platform_statics
from cablecal.sim.platform_settle import combined_inertia, platform_model, platform_settle
from cablecal.sim.robot import Randomization, Robot, command_lengths
from cablecal.sim.statics import payload_key
from cablecal.sim.worlds import draw_worlds, oracle_worlds, rest_lengths

__all__ = [
    "SETTLE_SPEED_RAD_PER_S",
    "reflector_baseline_m",
    "platform_chunk_fn",
    "platform_oracle_reach",
    "posed_reach",
]

_CACHE: dict[tuple[Any, ...], Callable[..., Any]] = {}


def reflector_baseline_m(robot: Robot) -> float:
    """RMS distance (m) of the platform's reflectors from their centroid; 0 without >= 3."""
    refl = np.asarray(robot.platform.reflectors_m, dtype=np.float64).reshape(-1, 3)
    if len(refl) < 3:
        return 0.0
    return float(np.sqrt(np.mean(np.sum((refl - refl.mean(axis=0)) ** 2, axis=1))))


SETTLE_SPEED_RAD_PER_S = 1e-4
"""The chunk settle's angular speed tolerance (rad/s): the float64 finish
(:mod:`cablecal.sim.platform_finish`) takes the pose to the statics, so the MJX steps need
only reach the rest's basin, not wait for float32 rounding to stop turning the platform (1e-5
held `platform4` at 22 MJX steps a world against 10; ``benchmarks/RESULTS.md``)."""


def _chunk_program(robot: Robot, randomize_worlds: bool, max_steps: int | None) -> Callable:
    """``f(key, index, command, payload, noise_scale[, rotvec])`` of one chunk of worlds: the
    float32 MJX settle (one jitted program), then the float64 finish and the tracker (another,
    run under ``jax.enable_x64``); ``rotvec``: each world's commanded orientation (C, 3)
    (rad), None (the same program as before it existed): the platform's constant one."""
    model = platform_model(robot)
    nominal = robot if randomize_worlds else robot.replace(randomization=Randomization())
    plat = robot.platform.true()
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    baseline = reflector_baseline_m(robot)
    rot_per_m = 1.0 / baseline if baseline > 0 else 0.0  # no reflectors: no orientation noise
    radius = float(np.asarray(robot.pulley_radius_m))
    consts = (plat.attachments_m, plat.tool_m, robot.tracker_m, robot.noise_base_m)
    consts += (robot.noise_per_m, rot_per_m, radius)

    def settle(key, index, command, payload, rotvec=None):
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(index)
        pair = jax.vmap(jax.random.split)(keys)
        world = draw_worlds(nominal, pair[:, 0], payload)
        rest, _ = rest_lengths(world, _lengths(robot, command, rotvec))
        mass, com = jax.vmap(lambda m: mass_properties(plat, m))(world.mass_kg)
        inertia = combined_inertia(plat, payload)
        r0, rot0 = commanded_pose(robot.platform, command, rotvec)
        out = platform_settle(
            robot,
            model,
            world.anchors_m,
            rest,
            world.ea_n,
            f32(mass),
            f32(com),
            attachments_m=f32(plat.attachments_m),
            r0_m=f32(r0),
            rot0=f32(rot0),
            inertia_kg_m2=f32(inertia),
            max_steps=max_steps,
            speed_rad_per_s=SETTLE_SPEED_RAD_PER_S,
        )
        z = jax.vmap(lambda k: jax.random.normal(k, (6,)))(pair[:, 1])
        statics = (world.anchors_m, rest, world.ea_n, f32(mass), f32(com))
        return statics, (out.r_m, out.rot, out.stiffness), z, out.settled, out.steps

    settle_jit = jax.jit(settle)

    def chunk(key, index, command, payload, noise_scale, rotvec=None):
        posed = () if rotvec is None else (rotvec,)
        statics, pose, z, settled, steps = settle_jit(key, index, command, payload, *posed)
        measured, w = finish_and_measure(statics, pose, z, noise_scale, consts, pulley=radius > 0)
        return measured, w, settled, steps

    chunk.settle = settle_jit  # the MJX part alone (tests and benchmarks)
    return chunk


def _lengths(robot: Robot, command: jax.Array, rotvec: jax.Array | None) -> jax.Array:
    """The controller's lengths: :func:`command_lengths` at the constant commanded orientation,
    or at orientations ``rotvec`` (C, 3)."""
    if rotvec is None:
        return command_lengths(robot, command)
    return command_lengths(robot, command, rotvec_rad=rotvec)


def platform_chunk_fn(
    robot: Robot,
    *,
    noise: bool,
    randomize_worlds: bool,
    max_steps: int | None,
    posed: bool = False,
) -> Callable[..., tuple[jax.Array, ...]]:
    """The compiled chunk program of a platform robot (kept per robot value and options).

    Args:
      robot: a robot with a ``[platform]``.
      noise: add the tracker's noise.
      randomize_worlds: apply the ``[randomize]`` spreads.
      max_steps: override of ``sim.max_steps``.
      posed: the program takes each world's commanded orientation, ``f(..., payload, rotvec
        (C, 3) float32 rad)``: the controller's IK and the settle's start at that orientation.

    Returns:
      ``f(key, index (C,), command (C, 3) float32, payload float32)`` -> ``(measured tool point
      (C, 3) m, measured orientation (C, 3) rotation vector rad, settled (C,), steps (C,))``;
      its ``settle`` attribute is the jitted MJX part alone, ``settle(key, index, command,
      payload[, rotvec])`` -> ``(statics, (r, rot, stiffness), tracker draws, settled, steps)``
      (float32; :func:`cablecal.sim.platform_finish.finish_and_measure` finishes them).
    """
    if robot.platform is None:
        raise ValueError("platform_chunk_fn needs a robot with a [platform]")
    cache_key = (value_digest(robot), randomize_worlds, max_steps)
    program = _CACHE.get(cache_key)
    if program is None:
        program = _CACHE[cache_key] = _chunk_program(robot, randomize_worlds, max_steps)
    scale = np.float32(1.0 if noise else 0.0)
    if posed:
        fn = lambda key, index, command, payload, rotvec: program(  # noqa: E731
            key, index, command, payload, scale, rotvec
        )
    else:
        fn = lambda key, index, command, payload: program(key, index, command, payload, scale)  # noqa: E731
    fn.settle = program.settle  # the MJX part alone: (statics, pose, z, settled, steps)
    return fn


def platform_oracle_reach(
    robot: Robot,
    command_m: np.ndarray,
    payload_kg: float,
    *,
    seed: int = 0,
    randomize_worlds: bool = True,
    iterations: int = 60,
    rotvec_rad: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The exact static rest of the worlds :func:`cablecal.sim.settle.reach` simulates (no
    noise): the float64 oracle (:func:`cablecal.sim.platform_oracle.equilibrium`, the exact
    pulley law, no frozen exits) for the same world draws. The draws and the commanded lengths
    are float32 as in the settle; the solve runs in float64 (``jax.enable_x64`` inside).
    ``rotvec_rad``: (N, 3) each world's commanded orientation (rad; None: the platform's own,
    the program of before), the controller's lengths and the start pose at it.

    Returns:
      ``(tool point (N, 3) m, orientation (N, 3) rotation vector rad)``, float64.
    """
    plat = robot.platform.true()
    with jax.enable_x64(False):  # the settle's own world draws (float32)
        key = payload_key(seed, payload_kg)
        cmd, world, rest, _ = oracle_worlds(robot, command_m, payload_kg, key, randomize_worlds)
        posed = [] if rotvec_rad is None else [np.asarray(rotvec_rad, np.float32).reshape(-1, 3)]
        if posed:
            rest, _ = rest_lengths(world, _lengths(robot, cmd, jnp.asarray(posed[0])))
        args = [np.asarray(v, np.float64) for v in (world.anchors_m, rest, world.ea_n)]
        args += [np.asarray(world.mass_kg, np.float64), np.asarray(cmd, np.float64)]
        args += [np.asarray(v, np.float64) for v in posed]
    radius = float(np.asarray(robot.pulley_radius_m))
    # fresh float64 copies: JAX keeps the constants it lowered from a NumPy array, and the same
    # arrays lowered in float32 by the settle came back as float32 inside this float64 program
    plat = jax.tree_util.tree_map(lambda v: np.array(v, dtype=np.float64), plat)
    with jax.enable_x64(True):
        f64 = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731

        def one(anchors, rest_m, ea, m, x, *w):
            r, rot = commanded_pose(plat, x, *w)
            total, com = mass_properties(plat, m)
            s = platform_statics(anchors, rest_m, ea, f64(plat.attachments_m), com, total, radius)
            r, rot = equilibrium(r, rot, s, pulley=radius > 0, iterations=iterations)
            return r + rot @ f64(plat.tool_m), log_rotation(rot)

        tool, w = jax.jit(jax.vmap(one))(*map(f64, args))
    return np.asarray(tool, np.float64), np.asarray(w, np.float64)


def posed_reach(
    robot: Robot,
    command_m: np.ndarray,
    rotvec_rad: np.ndarray,
    payload_kg: float,
    *,
    seed: int = 0,
    noise: bool = True,
    randomize_worlds: bool = True,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cablecal.sim.settle.reach` of a platform robot with a commanded orientation per
    row: the same worlds (``fold_in(key, i)``), each commanded at ``rotvec_rad[i]``.

    Args:
      robot: a robot with a ``[platform]``.
      command_m: (N, 3) commanded tool points (m).  rotvec_rad: (N, 3) commanded orientations.
      payload_kg, seed, noise, randomize_worlds, progress: as ``reach``.

    Returns:
      ``(tool point (N, 3) m, orientation (N, 3) rad, settled (N,))``; rows given the robot's
      own orientation come out as ``reach`` gives them.
    """
    cmd = np.asarray(command_m, np.float64).reshape(-1, 3)
    rot = np.asarray(rotvec_rad, np.float64).reshape(-1, 3)
    n = len(cmd)
    chunk = min(2048, max(16, 1 << (n - 1).bit_length()))
    fn = platform_chunk_fn(
        robot, noise=noise, randomize_worlds=randomize_worlds, max_steps=None, posed=True
    )
    key = payload_key(seed, payload_kg)
    outs: list[list[np.ndarray]] = []
    chunks, unsettled = -(-n // chunk), 0
    if progress is not None:
        progress(0, n, {"chunk": f"1/{chunks}", "unsettled": 0})
    for i, start in enumerate(range(0, n, chunk)):
        part, w = cmd[start : start + chunk], rot[start : start + chunk]
        pad = chunk - len(part)
        part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
        w = np.concatenate([w, np.repeat(w[-1:], pad, axis=0)])
        index = np.arange(start, start + chunk, dtype=np.int32)
        res = fn(key, index, part.astype(np.float32), np.float32(payload_kg), w.astype(np.float32))
        outs.append([np.asarray(v)[: chunk - pad] for v in res[:3]])
        unsettled += int(np.sum(~outs[-1][2]))
        if progress is not None:
            step = f"{min(i + 2, chunks)}/{chunks}"
            progress(min(start + chunk, n), n, {"chunk": step, "unsettled": unsettled})
    tool, w_out, ok = (np.concatenate([o[k] for o in outs]) for k in range(3))
    return tool.astype(np.float64), w_out.astype(np.float64), ok.astype(bool)
