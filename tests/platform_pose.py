"""The platform identification's forward map at each row's commanded orientation, jitted once
for the tests that need it: ``test_rot_spread``'s Jacobian of a common shift and
``test_platform_identify``'s inverse check, both on 12 CoGiRo rows, so one program (compiled by
whichever runs first, loaded from the run's compile cache by the other) serves both."""

from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.jit
def scaled_pose(nom, dev, t, lengths, m, rot, scale):
    """(N * 6,) each row's tool point (m) and ``scale`` x its orientation (rotation vector)."""
    from cablecal.models.platform_physics import reached_pose

    tool, w = reached_pose(nom, dev, t, lengths, m, rotvec_rad=rot)
    return jnp.concatenate([tool, scale * w], axis=1).reshape(-1)
