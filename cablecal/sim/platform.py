"""A rigid platform on the cables: its description (a pytree) and its pose geometry.

A robot with a ``[platform]`` section carries one :class:`Platform`; without it the robot is the
point mass (every cable ends at ``target + attach_offset_m``) and nothing here runs.

Frames (``docs/DESIGN.md``, "Platform robots"): the platform frame is fixed to the platform; the
attachment points ``b_i``, the centre of mass ``c``, the tool point ``t`` (what targets and the
tracker refer to) and the reflectors ``p_j`` are given in it. A pose ``(r, R)`` maps a platform
point ``b`` to ``r + R b``. A target is the tool point's commanded position ``x`` with the
commanded orientation ``R_cmd`` (``exp(command_rotvec_rad)``, identity unless the config gives
one); the platform origin is then ``r = x - R_cmd t``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cablecal.rotation import exp_rotvec

__all__ = [
    "Platform",
    "PlatformErrors",
    "commanded_pose",
    "attachment_points_m",
    "tool_point_m",
    "mass_properties",
]


@struct.dataclass
class PlatformErrors:
    """How the physical platform deviates from its nominal description (platform frame, m).

    Attributes:
      attachment_offset_m: (n, 3) true attachment point = nominal + offset.
      tool_offset_m: (3,) true tool point = nominal + offset.
      com_offset_m: (3,) true centre of mass = nominal + offset.
    """

    attachment_offset_m: jax.Array
    tool_offset_m: jax.Array
    com_offset_m: jax.Array


@struct.dataclass
class Platform:
    """A rigid platform with one attachment point per cable.

    Attributes:
      attachments_m: (n, 3) nominal attachment points b_i, platform frame (m).
      mass_kg: () the platform's own mass (kg); the payload adds to it.
      com_m: (3,) the platform's centre of mass, platform frame (m).
      inertia_kg_m2: (3, 3) the platform's inertia about its centre of mass (kg m^2; the MJX
        worlds' dynamics, not the statics).
      tool_m: (3,) the tool point, platform frame (m): targets and measured positions are its.
      payload_com_m: (3,) the payload's centre of mass, platform frame (m).
      reflectors_m: (k, 3) reflector points for pose measurement, platform frame (m); k may be 0.
      command_rotvec_rad: (3,) the commanded orientation as a rotation vector (rad).
      errors: the true platform's deviations from nominal.
      controller_attachments: whether the controller's IK uses the attachment points and the
        commanded orientation (False: it commands the point-mass lengths to
        ``target + attach_offset_m``, so the platform's geometry is an error it never models).
    """

    attachments_m: jax.Array
    mass_kg: jax.Array
    com_m: jax.Array
    inertia_kg_m2: jax.Array
    tool_m: jax.Array
    payload_com_m: jax.Array
    reflectors_m: jax.Array
    command_rotvec_rad: jax.Array
    errors: PlatformErrors
    controller_attachments: bool = struct.field(pytree_node=False, default=True)

    @property
    def n_attachments(self) -> int:
        """Number of attachment points (one per cable)."""
        return int(np.shape(self.attachments_m)[0])

    def true(self) -> Platform:
        """The physical platform: nominal geometry plus :attr:`errors` (errors then zero)."""
        e = self.errors
        zero = PlatformErrors(
            attachment_offset_m=jnp.zeros_like(e.attachment_offset_m),
            tool_offset_m=jnp.zeros_like(e.tool_offset_m),
            com_offset_m=jnp.zeros_like(e.com_offset_m),
        )
        return self.replace(
            attachments_m=self.attachments_m + e.attachment_offset_m,
            tool_m=self.tool_m + e.tool_offset_m,
            com_m=self.com_m + e.com_offset_m,
            errors=zero,
        )


def commanded_pose(
    platform: Platform, target_m: jax.Array, rotvec_rad: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """The platform pose the controller aims at for tool-point targets.

    Args:
      platform: the platform (its tool point and commanded orientation).
      target_m: (..., 3) tool-point targets, robot frame (m).
      rotvec_rad: (..., 3) commanded orientations per target (rad); None: the platform's
        ``command_rotvec_rad`` for every target.

    Returns:
      ``(r, R)``: (..., 3) platform origins (m) and (..., 3, 3) orientations.
    """
    target_m = jnp.asarray(target_m)
    w = platform.command_rotvec_rad if rotvec_rad is None else rotvec_rad
    rot = jnp.broadcast_to(exp_rotvec(jnp.asarray(w, target_m.dtype)), (*target_m.shape, 3))
    r = target_m - jnp.einsum("...ij,j->...i", rot, jnp.asarray(platform.tool_m, target_m.dtype))
    return r, rot


def attachment_points_m(r_m: jax.Array, rot: jax.Array, attachments_m: jax.Array) -> jax.Array:
    """(..., n, 3) world positions ``r + R b_i`` of the attachment points at poses (..., 3/3x3)."""
    return r_m[..., None, :] + jnp.einsum("...ij,nj->...ni", rot, attachments_m)


def tool_point_m(r_m: jax.Array, rot: jax.Array, tool_m: jax.Array) -> jax.Array:
    """(..., 3) the tool point's world position ``r + R t`` at poses (..., 3 / 3x3) (m)."""
    return r_m + jnp.einsum("...ij,j->...i", rot, tool_m)


def mass_properties(platform: Platform, payload_kg: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The platform with its payload: total mass (kg) and centre of mass (3,), platform frame."""
    m_p = jnp.asarray(platform.mass_kg)
    m_l = jnp.asarray(payload_kg)
    total = m_p + m_l
    com = (m_p * platform.com_m + m_l * platform.payload_com_m) / jnp.maximum(total, 1e-30)
    return total, com
