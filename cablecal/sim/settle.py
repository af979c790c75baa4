"""MuJoCo MJX model of the cable robot, per-world randomisation and the vmapped settle.

One *world* is one sample: the true robot (nominal + ``[errors]`` + per-world ``[randomize]``
draws) with the winches holding the lengths the controller commanded for one target. Cables are
MJX spatial tendons from an anchor site to the payload site with a dead-band spring
(``stiffness=k``, ``springlength="0 L"``): tension ``k (len - L)`` when taut, none when slack.
The payload is a point mass on three slide joints (x, y, z) at the attachment point, with joint
damping ``c = damping_per_sqrt_kg * sqrt(m)``; contacts and constraints are disabled.

Pulleys (``frame.pulley_radius_m > 0``): the tendon runs from the cable's exit point frozen at
the world's predicted pose (:func:`cablecal.sim.worlds.spans`; micrometres from the exact
pulley law over the few-mm settle, checked against :mod:`cablecal.sim.oracle`).

Settling starts at rest from a static predictor (``sim.predictor_iterations`` Newton steps of
the oracle's energy, :mod:`cablecal.sim.oracle`) and runs ``check_every`` steps at a time inside a
``lax.while_loop`` until every world's speed is below ``sim.settle_speed_m_per_s`` or
``sim.max_steps`` is spent; worlds still moving are reported unsettled. After the first check
the stragglers are gathered into rounds of batches of 1/8 the size, so the vmapped loop does not
run every world as long as the slowest one. On the CPU the first check runs in rounds of that
size too (below the largest chunk), so the program holds a single copy of the step (half the
compile time of a separate all-worlds phase). Worlds are sharded over all ``jax.devices()``.

On the CPU the settle factorises the 3x3 mass matrix with MJX's sparse (pure-JAX) LDL path
instead of LAPACK (:func:`settle_model`): jaxlib 0.10 splits a batched LAPACK call of more than
22,223 3x3 matrices into tasks on XLA:CPU's pool and blocks the calling pool thread, and the two
concurrent Cholesky chains of every ``mjx.step`` deadlock a 2-core machine from 32,768 worlds a
chunk. The mass matrix is diagonal, so both paths give the same positions. On one device the
traced settle program is kept on disk (:mod:`cablecal.programs`); the step budget, the tracker
noise and the predictor's steps are its arguments: robots that differ only there share it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from cablecal.errors import InputError
from cablecal.programs import stored_call, value_digest
from cablecal.progress import ProgressFn
from cablecal.sim import sag
from cablecal.sim.platform_reach import platform_chunk_fn
from cablecal.sim.robot import Randomization, Robot, command_lengths
from cablecal.sim.statics import payload_key
from cablecal.sim.worlds import (
    BATCHED_FIELDS,
    import_mjx,
    model_xml,
)

__all__ = ["settle", "ReachResult", "chunk_size", "MIN_CHUNK", "settle_model", "batch_fn"]
__all__ += ["wait_ready", "reach"]


def settle(
    batched_model: Any,
    in_axes: Any,
    robot: Robot,
    *,
    max_steps: int | jax.Array | None = None,
    first_steps: int | None = None,
    tail_fraction: float = 0.125,
    first_in_rounds: bool | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Step every world from rest at q = 0 until it settles (or the budget is spent).

    Every ``sim.check_every`` steps a world is tested: it is settled when its mean speed over
    the last chunk of steps (displacement / time, which float32 force jitter cannot fake) is
    below ``sim.settle_speed_m_per_s`` and its instantaneous speed below 10x that. Settled
    worlds stop (``lax.while_loop``; under ``vmap`` finished worlds are frozen).

    The stragglers after ``first_steps`` run in rounds of ``tail_fraction`` of the worlds
    (module docstring); each world runs the same steps whatever the batching. Every traced copy
    of the step costs compile time: ``first_in_rounds`` keeps the first phase in that loop.

    Args:
      batched_model: per-world models from :func:`randomize`.
      in_axes: their ``in_axes``.
      robot: the robot (``sim`` settings).
      max_steps: override of ``robot.sim.max_steps`` (may be a traced int32 scalar: one
        compiled settle then serves every budget).
      first_steps: steps of the first phase (default ``check_every``: one settle test).
      tail_fraction: worlds per straggler round, as a fraction of all worlds (at least one).
      first_in_rounds: run the first phase in rounds of that size too (default: on the CPU
        below its largest chunk).

    Returns:
      ``(x_m, settled, steps)``: (B, 3) final attachment points (m), (B,) bool settled,
      (B,) int32 steps simulated per world.
    """
    _, mjx = import_mjx()
    s = robot.sim
    budget = s.max_steps if max_steps is None else max_steps
    first_cap = s.check_every if first_steps is None else first_steps
    first = min(budget, first_cap) if isinstance(budget, int) else jnp.minimum(budget, first_cap)
    tol = s.settle_speed_m_per_s
    span_s = s.check_every * s.dt_s
    step = sag.stepper(mjx, robot)  # mjx.step, or the catenary force first (cable weight)

    def init(model: Any) -> Any:
        data = mjx.make_data(model)
        return data.replace(qpos=jnp.zeros_like(data.qpos), qvel=jnp.zeros_like(data.qvel))

    def run(model: Any, data: Any, done0: jax.Array, steps0: jax.Array, limit: jax.Array):
        def cond(c: tuple[Any, jax.Array, jax.Array]) -> jax.Array:
            _, done, steps = c
            return jnp.logical_and(~done, steps < limit)

        def body(c: tuple[Any, jax.Array, jax.Array]) -> tuple[Any, jax.Array, jax.Array]:
            d0, _, steps = c
            d = jax.lax.fori_loop(0, s.check_every, lambda _, dd: step(model, dd), d0)
            mean_speed = jnp.linalg.norm(d.qpos - d0.qpos) / span_s
            done = (mean_speed < tol) & (jnp.linalg.norm(d.qvel) < 10.0 * tol)
            return d, done, steps + s.check_every

        return jax.lax.while_loop(cond, body, (data, done0, steps0))

    def run_all(model: Any, data: Any, done: jax.Array, steps: jax.Array, limit: jax.Array):
        return jax.vmap(lambda m, d, o, t: run(m, d, o, t, limit), in_axes=(in_axes, 0, 0, 0))(
            model, data, done, steps
        )

    b = batched_model.body_mass.shape[0]
    state = (
        jax.vmap(init, in_axes=(in_axes,))(batched_model),
        jnp.zeros(b, bool),
        jnp.zeros(b, jnp.int32),
    )
    cap = min(b, max(1, int(b * tail_fraction)))
    if first_in_rounds is None:
        first_in_rounds = _first_in_rounds(b)
    n_first = -(-b // cap) if first_in_rounds else 0
    if not first_in_rounds:
        state = run_all(batched_model, *state, jnp.asarray(first, jnp.int32))
    batched = [k for k in BATCHED_FIELDS if getattr(in_axes, k) == 0]

    def pending(c: tuple[jax.Array, Any]) -> jax.Array:
        i, (_, done, steps) = c
        return (i < n_first) | jnp.any(~done & (steps < budget))

    def one_round(c: tuple[jax.Array, Any]) -> tuple[jax.Array, Any]:
        i, st = c
        _, done, steps = st
        in_first = i < n_first
        block = i * cap + jnp.arange(cap)
        late = jnp.nonzero(~done & (steps < budget), size=cap, fill_value=b)[0]
        idx = jnp.where(in_first, jnp.where(block < b, block, b), late)
        take = jnp.minimum(idx, b - 1)
        sub_m = batched_model.tree_replace({k: getattr(batched_model, k)[take] for k in batched})
        sub = jax.tree_util.tree_map(lambda x: x[take], st)
        sub = run_all(sub_m, *sub, jnp.where(in_first, first, budget).astype(jnp.int32))
        st = jax.tree_util.tree_map(lambda full, part: full.at[idx].set(part, mode="drop"), st, sub)
        return i + 1, st

    _, (data, done, steps) = jax.lax.while_loop(pending, one_round, (jnp.int32(0), state))
    return batched_model.body_pos[:, 1] + data.qpos, done, steps


# ----------------------------------------------------------------------------- batch driver

MAX_CHUNK = 65536
"""Worlds per compiled call on an accelerator; bigger requests are split (bounded memory)."""
CPU_MAX_CHUNK = 16384
"""Worlds per compiled call on the CPU. The throughput per world is flat from about 8k worlds
(``benchmarks/RESULTS.md``), so smaller chunks cost no time there; they move the progress bar
every few seconds on two cores, pad less and lower the peak memory (100k samples: 1.2 GB
resident against 1.5 GB with 64k chunks)."""
MIN_CHUNK = 2048
"""Fewest worlds per compiled call: every request up to this size runs the same program (one
compilation, then the persistent compile cache); the padded worlds cost 0.15 s on the CPU for
the default robot, 1.6 s with sagging cables (``benchmarks/RESULTS.md``), against ~13 s for
compiling another size."""
POLL_S = 0.02
"""Sleep between readiness checks while a chunk runs (signal handlers run in between)."""


@dataclasses.dataclass(frozen=True)
class ReachResult:
    """Where the simulated robot came to rest for each command.

    Attributes:
      measured_m: (N, 3) measured target positions (rest attachment point - attach offset,
        plus tracker noise when asked for), robot frame (m).
      settled: (N,) True where the world settled within ``sim.max_steps``.
      steps: (N,) simulation steps each world ran.
      rotation_rad: (N, 3) a platform's measured orientation (rotation vector, rad), or None.
    """

    measured_m: np.ndarray
    settled: np.ndarray
    steps: np.ndarray
    rotation_rad: np.ndarray | None = None


_CACHE: dict[tuple[Any, ...], Callable[..., Any]] = {}


def _on_cpu() -> bool:
    return jax.devices()[0].platform == "cpu"


def _first_in_rounds(worlds: int) -> bool:
    """Whether a settle of ``worlds`` runs its first check batch by batch (one traced copy of
    the step, half the compile time): on the CPU below its largest chunk. The largest chunks,
    which long runs repeat, keep the all-worlds first phase (sagging cables ~30 % faster per
    world there, ``benchmarks/RESULTS.md``)."""
    return _on_cpu() and worlds < CPU_MAX_CHUNK


def chunk_size(n: int, *, max_chunk: int | None = None) -> int:
    """Worlds per call for n requested: a power of two >= :data:`MIN_CHUNK`, a multiple of the
    devices.

    ``max_chunk`` defaults to :data:`CPU_MAX_CHUNK` on the CPU and :data:`MAX_CHUNK` elsewhere.
    """
    if max_chunk is None:
        max_chunk = CPU_MAX_CHUNK if _on_cpu() else MAX_CHUNK
    ndev = len(jax.devices())
    c = min(max(MIN_CHUNK, 1 << max(0, (n - 1).bit_length())), max_chunk)
    return -(-c // ndev) * ndev


def settle_model(robot: Robot, *, sparse: bool | None = None) -> Any:
    """The unbatched MJX model the settle runs on.

    Args:
      robot: the robot.
      sparse: factorise the mass matrix with MJX's sparse LDL code (plain JAX operations)
        rather than the dense LAPACK Cholesky. Default: on the CPU only, where the batched
        LAPACK calls of one step can deadlock XLA:CPU's thread pool (module docstring); GPUs
        keep the dense path (batched cuSOLVER).
    """
    mujoco, mjx = import_mjx()
    mj_model = mujoco.MjModel.from_xml_string(model_xml(robot))
    if sparse if sparse is not None else _on_cpu():
        mj_model.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    return mjx.put_model(mj_model)


def wait_ready(arrays: tuple[jax.Array, ...], *, poll_s: float = POLL_S) -> None:
    """Wait until every array is computed, sleeping between checks.

    ``np.asarray`` on a running result blocks inside XLA, where Python cannot run its signal
    handlers; this wait returns to the interpreter every ``poll_s`` seconds, so Ctrl-C and
    SIGTERM stop the process at once.
    """
    while not all(a.is_ready() for a in arrays):
        time.sleep(poll_s)


def _program_robot(robot: Robot) -> Robot:
    """``robot`` without the settings its settle program takes as arguments."""
    return robot.replace(sim=dataclasses.replace(robot.sim, max_steps=1, predictor_iterations=0))


def batch_fn(
    robot: Robot, chunk: int, *, noise: bool, randomize_worlds: bool, max_steps: int | None
) -> Callable[..., tuple[jax.Array, jax.Array, jax.Array]]:
    """The jitted, device-sharded ``f(key (2,), index (C,), command (C, 3), payload ())``.

    Worlds are sharded over all ``jax.devices()`` with ``jax.shard_map`` (each device runs its
    own early-stopping settle loop on :func:`settle_model`). Each world's key is
    ``fold_in(key, index)``, so a world's draws and noise do not depend on the chunking.
    Returns ``(measured (C, 3), settled (C,), steps (C,))``. The step budget, the noise (on or
    off) and the predictor's steps are arguments of the program (module docstring), cached per
    configuration and chunk size; ``f.lower(*a)`` lowers it, compiled it takes ``(*a, *f.extra)``.
    """
    ndev = len(jax.devices())
    randomize_worlds = randomize_worlds or robot.randomization == Randomization()  # same worlds
    shared = _program_robot(robot)
    cache_key = (shared.config_hash, repr(shared.sim), repr(robot.randomization), chunk)
    cache_key += (randomize_worlds, ndev)
    budget = np.int32(robot.sim.max_steps if max_steps is None else max_steps)
    extra = (budget, np.float32(1.0 if noise else 0.0), np.int32(robot.sim.predictor_iterations))
    fn = _CACHE.get(cache_key)
    if fn is None:
        fn = _CACHE[cache_key] = _program(shared, chunk, randomize_worlds, ndev)
    call = lambda *a: fn(*a, *extra)  # noqa: E731
    call.lower = lambda *a: fn.lower(*a, *extra)  # type: ignore[attr-defined]
    call.extra = extra  # type: ignore[attr-defined]
    return call


def _program(robot: Robot, chunk: int, randomize_worlds: bool, ndev: int) -> Any:
    """The compiled ``f(key, index, command, payload, budget, noise_scale, predictor_steps)``
    of :func:`batch_fn` for a robot of :func:`_program_robot`."""
    mjx_model = settle_model(robot)
    rounds = _first_in_rounds(chunk)
    nominal = robot if randomize_worlds else robot.replace(randomization=Randomization())
    off = jnp.asarray(robot.attach_offset_m, jnp.float32)

    def local(key, index, command, payload, budget, noise_scale, predictor_steps):
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(index)
        pair = jax.vmap(jax.random.split)(keys)
        model_b, in_axes = sag.world_models(
            mjx_model,
            pair[:, 0],
            robot=nominal,
            payload_kg=payload,
            lengths_m=command_lengths(robot, command),
            command_m=command,
            predictor_iterations=predictor_steps,
        )
        x, ok, steps = settle(model_b, in_axes, robot, max_steps=budget, first_in_rounds=rounds)
        measured = x - off
        dist = jnp.linalg.norm(measured - jnp.asarray(robot.tracker_m, jnp.float32), axis=-1)
        sigma = jnp.float32(robot.noise_base_m) + jnp.float32(robot.noise_per_m) * dist
        z = jax.vmap(lambda k: jax.random.normal(k, (3,)))(pair[:, 1])
        return measured + (noise_scale * sigma)[:, None] * z, ok, steps

    mesh = Mesh(np.asarray(jax.devices()), ("w",))
    specs = {"in_specs": (P(), P("w"), P("w"), P(), P(), P(), P()), "check_vma": False}
    fn = jax.jit(jax.shard_map(local, mesh=mesh, out_specs=(P("w"),) * 3, **specs))
    if ndev == 1:  # one device: the traced program is kept on disk (cablecal.programs)
        name = f"settle/{value_digest(robot)}/{chunk}/{randomize_worlds}"
        jitted = fn
        fn = lambda *a: stored_call(name, jitted, *a)  # noqa: E731
        fn.lower = jitted.lower  # type: ignore[attr-defined]
    return fn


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
    max_chunk: int | None = None,
) -> ReachResult:
    """Send ``command_lengths(robot, command_m)`` to the simulated true robot; where does it stop?

    Args:
      robot: the robot (nominal description + errors; ``[randomize]`` spreads per world).
      command_m: (N, 3) command positions (m); their cable lengths go to the winches.
      payload_kg: payload (kg).
      seed: random seed (world draws and tracker noise); same seed, same result.
      noise: add tracker noise (sigma = noise_base_m + noise_per_m * distance to tracker_m).
      progress: ``progress(done, total, info)`` before the first chunk of worlds and after
        each one (``info``: ``chunk`` "i/k" and ``unsettled`` so far).
      randomize_worlds: apply the ``[randomize]`` spreads (False: every world is the
        nominal-plus-errors robot).
      max_steps: override of ``sim.max_steps`` (testing).
      max_chunk: most worlds per compiled call (default: :func:`chunk_size`'s).

    Returns:
      The measured positions (a platform's tool point and orientation), settled flags, steps.

    Raises:
      InputError: ``command_m`` is not a non-empty (N, 3) finite array, or payload <= 0.
    """
    cmd = np.asarray(command_m, dtype=np.float64)
    if cmd.ndim != 2 or cmd.shape[1] != 3 or cmd.shape[0] == 0 or not np.all(np.isfinite(cmd)):
        raise InputError(f"command_m: expected a non-empty finite (N, 3) array, got {cmd.shape}")
    if not (np.isfinite(payload_kg) and payload_kg > 0):
        raise InputError(f"must be > 0 kg, got {payload_kg}", param="payload_kg")
    n = cmd.shape[0]
    chunk = chunk_size(n, max_chunk=max_chunk)
    opts = {"randomize_worlds": randomize_worlds, "max_steps": max_steps}
    if robot.platform is not None:  # chunks of 16 worlds up: a few rows, a small program
        chunk = min(chunk, max(16, 1 << (n - 1).bit_length()))
        fn = platform_chunk_fn(robot, noise=noise, **opts)
    else:
        fn = batch_fn(robot, chunk, noise=noise, **opts)
    key = payload_key(seed, payload_kg)
    outs: list[list[np.ndarray]] = []
    unsettled = 0
    chunks = -(-n // chunk)
    if progress is not None:
        progress(0, n, {"chunk": f"1/{chunks}", "unsettled": 0})
    for i, start in enumerate(range(0, n, chunk)):
        part = cmd[start : start + chunk]
        pad = chunk - part.shape[0]
        if pad:
            part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
        index = np.arange(start, start + chunk, dtype=np.int32)
        res = fn(key, index, part.astype(np.float32), np.float32(payload_kg))
        wait_ready(res)
        outs.append([np.asarray(v)[: chunk - pad] for v in res])
        unsettled += int(np.sum(~outs[-1][-2]))
        if progress is not None:
            step = f"{min(i + 2, chunks)}/{chunks}"
            progress(min(start + chunk, n), n, {"chunk": step, "unsettled": unsettled})
    cols = [np.concatenate(c) for c in zip(*outs, strict=True)]
    return ReachResult(
        measured_m=cols[0].astype(np.float64),
        settled=cols[-2].astype(bool),
        steps=cols[-1].astype(np.int64),
        rotation_rad=cols[1].astype(np.float64) if len(cols) == 4 else None,
    )
