"""The values of the physics being identified: the nominal robot's (a pytree) and the true robot's.

Every parameter is a deviation from the nominal robot config (:mod:`cablecal.identify.params`);
:func:`true_values` adds them (the pulley radius and the cable weight kept >= 0) and
:func:`paid_out_m` is what the true winches pay out for commanded lengths. Shared by the
point-mass physics (:mod:`cablecal.models.physics`) and the platform's
(:mod:`cablecal.models.platform_physics`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cablecal.programs import stored_call
from cablecal.sim.rig import layer_length_m
from cablecal.sim.robot import Robot, command_lengths

__all__ = ["Nominal", "WEIGHT_FLOOR_N_PER_M", "winch_reference_m", "paid_out_m", "true_values"]
__all__ += ["RIG_GROUPS", "NEWTON_TOL_M", "COMMAND_ROWS", "damped_newton", "in_blocks"]
__all__ += ["mount_compliance_m_per_n"]


@struct.dataclass
class Nominal:
    """The nominal robot's physical values (the deviations are added to them); a pytree.

    Attributes:
      anchors_m: (n, 3) pulley entry points (m).
      attach_offset_m: (3,) attachment point relative to the tracked point (m).
      pulley_radius_m: () pulley radius (m).
      ea_n: () cable axial stiffness (N).
      weight_n_per_m: () cable weight per metre (N/m).
      winch_reference_m: (n,) commanded lengths at the workspace centre (m): where the
        ``winch_curve`` term is zero and flat.
    """

    anchors_m: jax.Array
    attach_offset_m: jax.Array
    pulley_radius_m: jax.Array
    ea_n: jax.Array
    weight_n_per_m: jax.Array
    winch_reference_m: jax.Array

    @classmethod
    def of(cls, robot: Robot) -> Nominal:
        """The nominal values of a robot config (its ``[errors]`` are not included)."""
        return cls(
            anchors_m=jnp.asarray(robot.anchors_m),
            attach_offset_m=jnp.asarray(robot.attach_offset_m),
            pulley_radius_m=jnp.asarray(robot.pulley_radius_m),
            ea_n=jnp.asarray(robot.cable_ea_n),
            weight_n_per_m=jnp.asarray(robot.cable_weight_n_per_m),
            winch_reference_m=winch_reference_m(robot),
        )


WEIGHT_FLOOR_N_PER_M = 1e-4
"""Cable weight the model never goes below (N/m). A weightless slack cable carries nothing, so
at weight 0 a slack cable's force has no derivative with respect to the weight, while any
weight makes it pull in proportion (the derivative the solver needs to leave the bound). A
slack cable of 1e-4 N/m pulls with about a millinewton: well under a micrometre of position."""


def winch_reference_m(robot: Robot) -> jax.Array:
    """(n,) the commanded cable lengths at the workspace centre (m)."""
    centre = 0.5 * (jnp.asarray(robot.workspace_lo_m) + jnp.asarray(robot.workspace_hi_m))
    return command_lengths(robot, centre[None])[0]


def paid_out_m(tv: dict[str, jax.Array], ref_m: jax.Array, lengths_m: jax.Array) -> jax.Array:
    """(..., n) rest lengths the true winches pay out for commanded ``lengths_m`` (m):
    ``(1 + scale) * L + homing + curve * (L - ref)^2``, plus the drum layers' length
    (:func:`cablecal.sim.rig.layer_length_m`) where ``tv`` has ``drum``."""
    d = lengths_m - ref_m
    out = (1.0 + tv["winch_scale"]) * lengths_m + tv["winch_homing_m"] + tv["winch_curve"] * d * d
    if "drum" in tv:
        return out + layer_length_m(lengths_m, *tv["drum"])
    return out


def _at_least(x: jax.Array, lo: float) -> jax.Array:
    """``max(x, lo)`` with the derivative of ``x``: the solver keeps a bounded value >= 0 (up to
    rounding), and at the bound the derivative is the one-sided one into the feasible side."""
    return x + jax.lax.stop_gradient(jnp.maximum(x, lo) - x)


def true_values(nom: Nominal, dev: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """The true robot's values: anchors (n, 3), offset (3,), radius, ea, weight, and the
    winches' scale, homing and curve; with the rig groups (:data:`RIG_GROUPS`) in ``dev`` also
    ``compliance_m_per_n`` (n,) (each mount's plus the frame's, kept >= 0) and ``drum``
    (``(changeover_m (n,), step (n,), layer_m, smooth_m)``, the nominal ``drum_geometry`` plus
    the deviations)."""
    return {
        "anchors_m": jnp.asarray(nom.anchors_m) + dev["anchor_m"],
        "attach_offset_m": jnp.asarray(nom.attach_offset_m) + dev["attach_offset_m"],
        "pulley_radius_m": _at_least(nom.pulley_radius_m + dev["pulley_radius_m"], 0.0),
        "ea_n": nom.ea_n * jnp.exp(dev["ea_rel"]),
        "weight_n_per_m": _at_least(
            nom.weight_n_per_m + dev["weight_n_per_m"], WEIGHT_FLOOR_N_PER_M
        ),
        "winch_scale": dev["winch_scale"],
        "winch_homing_m": dev["winch_homing_m"],
        "winch_curve": dev["winch_curve"],
    } | _rig_values(dev)


RIG_GROUPS = (
    "compliance_m_per_n",
    "frame_compliance_m_per_n",
    "drum_changeover_m",
    "drum_step",
    "compliance_3x3_m_per_n",
)
"""The groups of a large rig's physics (:mod:`cablecal.sim.rig`), present in a deviation dict
only where a config or an identification has them; ``drum_geometry`` (the nominal drum:
change-overs (n), steps (n), layer length, smoothing width) comes with the drum's two.
``compliance_3x3_m_per_n`` (n, 6: xx, yy, zz, xy, xz, yz) is each mount's symmetric 3 x 3
compliance (identify only): the mount yields ``C f`` under its cable's pull ``f``, and along
the cable that is ``u^T C u`` per newton of tension (``u`` the cable's direction at the
commanded point), in series with the cable as the compliance along it is (it may be < 0, a
cable stiffer than the one EA in that direction; the series compliance is kept above a tenth of
the cable's own); its part across the cable moves the cable's line by well under a micrometre
per newton and is left out."""


def _rig_values(dev: dict[str, jax.Array]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if "compliance_m_per_n" in dev or "frame_compliance_m_per_n" in dev:
        c = dev.get("compliance_m_per_n", 0.0) + dev.get("frame_compliance_m_per_n", 0.0)
        out["compliance_m_per_n"] = _at_least(jnp.asarray(c), 0.0)
    if "compliance_3x3_m_per_n" in dev:
        out["compliance_3x3"] = jnp.asarray(dev["compliance_3x3_m_per_n"])
    if "drum_geometry" in dev:
        g, n = dev["drum_geometry"], (dev["drum_geometry"].shape[0] - 2) // 2
        change = g[:n] + dev.get("drum_changeover_m", 0.0)
        out["drum"] = (change, g[n : 2 * n] + dev.get("drum_step", 0.0), g[2 * n], g[2 * n + 1])
    return out


def mount_compliance_m_per_n(tv: dict[str, Any], point_m: jax.Array) -> jax.Array | None:
    """(n,) each mount's compliance along its cable (m/N) for the attachment point ``point_m``
    (3,): ``compliance_m_per_n`` plus ``u^T C u`` of ``compliance_3x3`` (``u`` from the point to
    the anchor; it may be < 0: a cable stiffer than EA along that direction, EA being one for
    all cables); None without either."""
    c = tv.get("compliance_m_per_n")
    if "compliance_3x3" not in tv:
        return c
    k = tv["compliance_3x3"]
    u = tv["anchors_m"] - point_m[None]
    u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    along = k[:, 0] * x * x + k[:, 1] * y * y + k[:, 2] * z * z
    along = along + 2.0 * (k[:, 3] * x * y + k[:, 4] * x * z + k[:, 5] * y * z)
    return along + (0.0 if c is None else c)


NEWTON_TOL_M = 1e-10
"""The command inversion stops once a row's Newton step is below this (m); on the simulated
robot 3 steps reach 2e-11 m, 4 steps the float64 limit."""


def damped_newton(
    target_m: jax.Array,
    reached_and_jacobian: Callable[[jax.Array], tuple[jax.Array, jax.Array]],
    iterations: int,
) -> jax.Array:
    """(3,) the command ``c`` with ``reached(c) = target_m``: Newton from ``c = target_m``,
    steps of at most 5 cm, at most ``iterations`` of them, fewer once a step is below
    :data:`NEWTON_TOL_M`. ``reached_and_jacobian(c)`` -> ``(reached (3,), d reached / dc (3, 3))``.
    """

    def step(state: tuple) -> tuple:
        k, c, _ = state
        x, j = reached_and_jacobian(c)
        d = jnp.linalg.solve(j, target_m - x)
        size = jnp.linalg.norm(d)
        return k + 1, c + d * jnp.minimum(1.0, 0.05 / (size + 1e-30)), size

    def going(state: tuple) -> jax.Array:
        return (state[0] < iterations) & (state[2] > NEWTON_TOL_M)

    start = (jnp.int32(0), target_m, jnp.asarray(jnp.inf, target_m.dtype))
    return jax.lax.while_loop(going, step, start)[1]


COMMAND_ROWS = 64
"""Rows per call of the command inversion: a request is cut into blocks of this many (the last
padded with copies of its last row), so every request runs one compiled program, whatever its
number of rows (identify's fit and folds, evaluate, the prior's chunks). Each row's Newton
solve is its own, so the padding changes no row's command beyond float64 rounding (a row's
last bits already varied with the number of rows sent together, ~1e-14 m). Small blocks: the
padding costs at most 63 rows, and a block's Newton loop runs as long as its slowest row."""


def in_blocks(
    name: str, run: Callable[..., Any], fixed: tuple, reached_m: np.ndarray, payload_kg: np.ndarray
) -> np.ndarray:
    """(N, 3) ``run(*fixed, reached, payload)`` over blocks of :data:`COMMAND_ROWS` rows, each a
    stored program (:func:`cablecal.programs.stored_call` under ``name``); call it inside
    ``jax.enable_x64(True)`` with float64 ``fixed`` arguments.

    Args:
      name: the stored program's name.
      run: the jitted inversion of one block.
      fixed: its leading arguments (robot, nominal values, deviations).
      reached_m: (N, 3) points to reach (m).
      payload_kg: (N,) payloads (kg).
    """
    n = reached_m.shape[0]
    if n == 0:
        return np.zeros((0, 3))
    size = -(-n // COMMAND_ROWS) * COMMAND_ROWS
    p_all = np.concatenate([reached_m, np.repeat(reached_m[-1:], size - n, axis=0)])
    m_all = np.concatenate([payload_kg, np.repeat(payload_kg[-1:], size - n, axis=0)])
    parts = [
        np.asarray(
            stored_call(
                name,
                run,
                *fixed,
                jnp.asarray(p_all[i : i + COMMAND_ROWS]),
                jnp.asarray(m_all[i : i + COMMAND_ROWS]),
            )
        )
        for i in range(0, size, COMMAND_ROWS)
    ]
    return np.concatenate(parts)[:n]
