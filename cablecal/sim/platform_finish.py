"""The float64 finish of the platform settle: Newton steps of the exact statics from MJX's rest.

The MJX settle (:mod:`cablecal.sim.platform_settle`) runs in float32. Each cable's tension there
is ``EA/L (|a - p| - L0)`` of two ~5 m float32 lengths (an ulp of 4.8e-7 m), so a platform's
rest is known only to that rounding: a few um, and 7-16 urad of a 4-cable platform's
orientation, which gravity and geometry alone hold (``benchmarks/RESULTS.md``, "What holds
`platform4`'s settle at 22 MJX steps"). Waiting for float32 rounding to stop turning the
platform cost `platform4` 2.2x its MJX steps and still left 11-12 urad on some worlds.

So the settle's job is to reach the stable rest's basin - the dynamics pick the stable
equilibrium and each cable's taut or slack state, which a Newton solve alone from the command
need not - and this finish takes the last micrometres: :data:`FINISH_STEPS` damped Newton steps of
the oracle's energy (:func:`cablecal.sim.platform_oracle.generalized_force`, the exact pulley
law, no frozen exits) in float64, from the settled pose. They are chord steps: the stiffness is
the one the settle already computed in float32 at the predictor's pose (for its damping,
:attr:`cablecal.sim.platform_settle.PlatformRest.stiffness`), factored once by the predictor's
unrolled LDL^T (:func:`cablecal.sim.platform_predict.ldl_factor`: plain arithmetic, no batched
LAPACK call on a GPU); each step evaluates only the float64 generalised force. That stiffness is
the true one to its float32 rounding and the um between the two poses (~1e-5 relative), so each
step divides the error by ~1e5: from the settle's few um / tens of urad, two steps reach the
float64 rounding of the statics. A forward-mode float64 stiffness and a line search a step
reached the same poses and cost 9.5 s of compilation a chunk shape on the CPU.

Run it under ``jax.enable_x64(True)`` (the world draws and the settled pose come in float32).
:func:`finish_and_measure` adds the tracker's reading and runs in blocks of
:data:`FINISH_BLOCK` worlds with the robot's constants as arguments, so the CPU's chunk sizes
(16 to 2,048 worlds) and robots of the same cable count share one compiled program.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.rotation import exp_rotvec, log_rotation, matrix_to_quaternion, quaternion_to_matrix
from cablecal.sim.platform_oracle import generalized_force, platform_statics
from cablecal.sim.platform_predict import FAST_FROM, _trust, ldl_factor, ldl_solve

__all__ = ["FINISH_STEPS", "FINISH_BLOCK", "orthonormal", "finish_pose", "finish_and_measure"]

FINISH_BLOCK = 256
"""Worlds per call of the finish in chunks under
:data:`cablecal.sim.platform_predict.FAST_FROM` worlds (padded or split to it); a chunk of
the GPU's size is finished in one call."""
FINISH_STEPS = 2
"""Chord steps of the finish: one leaves ~1e-5 of the settle's error, the second float64
rounding."""


def orthonormal(rot: jax.Array) -> jax.Array:
    """(..., 3, 3) the rotation nearest a float32 one, through its unit quaternion (a float32
    matrix is orthonormal to ~1e-7, which a float64 solve would keep as a 0.1 urad floor)."""
    q = matrix_to_quaternion(rot, order="wxyz")
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return quaternion_to_matrix(q, order="wxyz")


def finish_pose(
    anchors_m: jax.Array,
    rest_m: jax.Array,
    ea_n: jax.Array,
    mass_kg: jax.Array,
    com_m: jax.Array,
    r_m: jax.Array,
    rot: jax.Array,
    stiffness: jax.Array,
    *,
    attachments_m: jax.Array,
    radius_m: jax.Array | float,
    pulley: bool | None = None,
    steps: int = FINISH_STEPS,
) -> tuple[jax.Array, jax.Array]:
    """``(r (B, 3) m, rot (B, 3, 3))``: ``steps`` float64 chord Newton steps of each world's
    statics from its settled pose.

    Args:
      anchors_m: (B, n, 3) pulley entry points (m).  rest_m: (B, n) rest lengths (m).
      ea_n: (B,) or (B, n) axial stiffness (N).  mass_kg: (B,) total mass (kg).
      com_m: (B, 3) centre of mass, platform frame (m).
      r_m, rot: (B, 3), (B, 3, 3) the settled pose.
      stiffness: (B, 6, 6) ``-dQ/dq`` near it (the settle's, at the predictor's pose).
      attachments_m: (n, 3) attachment points, platform frame (m).
      radius_m: pulley radius (m); 0: point anchors.
      pulley: the pulley law (None: ``radius_m > 0``, a Python number then).
      steps: Newton steps (0: the settled pose, re-orthonormalised).
    """
    f64 = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
    att = f64(attachments_m)
    pulley = float(radius_m) > 0.0 if pulley is None else pulley

    def one(a, L, e, m, c, r, q, k):
        s = platform_statics(a, L, e, att, c, m, radius_m)
        factors = ldl_factor(0.5 * (k + k.T))
        zero = jnp.zeros(3, jnp.float64)

        def step(_: int, pose: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
            q_n = generalized_force(pose[0], zero, pose[1], s, pulley=pulley)
            d = _trust(ldl_solve(factors, q_n))
            return pose[0] + d[:3], exp_rotvec(d[3:]) @ pose[1]

        return jax.lax.fori_loop(0, steps, step, (r, orthonormal(q)))

    args = (anchors_m, rest_m, ea_n, mass_kg, com_m, r_m, rot, stiffness)
    return jax.vmap(one)(*map(f64, args))


@partial(jax.jit, static_argnames=("pulley",))
def _measure(statics, pose, z, noise_scale, consts, *, pulley: bool):
    att, tool, tracker, noise_base, noise_per, rot_per_m, radius = consts
    r, rot = finish_pose(*statics, *pose, attachments_m=att, radius_m=radius, pulley=pulley)
    point = r + jnp.einsum("bij,j->bi", rot, tool)
    sigma = noise_base + noise_per * jnp.linalg.norm(point - tracker, axis=-1)
    z64, scale = jnp.asarray(z, jnp.float64), jnp.asarray(noise_scale, jnp.float64)
    measured = point + (scale * sigma)[:, None] * z64[:, :3]
    w_noise = (scale * sigma * rot_per_m)[:, None] * z64[:, 3:]
    w = log_rotation(jnp.einsum("bij,bjk->bik", exp_rotvec(w_noise), rot))
    return measured.astype(jnp.float32), w.astype(jnp.float32)


def finish_and_measure(
    statics: tuple[jax.Array, ...],
    pose: tuple[jax.Array, jax.Array, jax.Array],
    z: jax.Array,
    noise_scale: Any,
    consts: tuple[np.ndarray, ...],
    *,
    pulley: bool,
) -> tuple[jax.Array, jax.Array]:
    """The tracker's reading of B finished worlds: ``(tool point (B, 3), orientation (B, 3)
    rotation vector rad)``, float32 (the settle's outputs' dtype).

    Args:
      statics: ``(anchors (B, n, 3), rest (B, n), EA (B,), mass (B,), com (B, 3))`` float32.
      pose: ``(r (B, 3), rot (B, 3, 3), stiffness (B, 6, 6))`` of the settle.
      z: (B, 6) standard normal draws of the tracker (position, then orientation).
      noise_scale: 1 (noise) or 0.
      consts: float64 ``(attachments (n, 3), tool (3,), tracker (3,), noise_base_m,
        noise_per_m, rad_per_m, radius_m)``: the robot's (``rad_per_m``: the orientation noise
        per metre of position noise, 0 without reflectors).
      pulley: the pulley law.
    """
    b = int(z.shape[0])
    block = b if b >= FAST_FROM else FINISH_BLOCK
    parts = (statics, pose, z)
    with jax.enable_x64(True):
        consts = tuple(jnp.asarray(np.array(c, dtype=np.float64)) for c in consts)
        outs = []
        for start in range(0, b, block):
            part = jax.tree_util.tree_map(lambda v, s=start: v[s : s + block], parts)
            size = int(part[2].shape[0])
            if size < block:  # pad with the last world, dropped below
                part = jax.tree_util.tree_map(
                    lambda v, p=block - size: jnp.concatenate([v, jnp.repeat(v[-1:], p, 0)]), part
                )
            m, w = _measure(*part, noise_scale, consts, pulley=pulley)
            outs.append((m[:size], w[:size]))
    if len(outs) == 1:
        return outs[0]
    return tuple(jnp.concatenate([o[i] for o in outs]) for i in range(2))
