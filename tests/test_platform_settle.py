"""The MJX settle of rigid-platform worlds (float32) against the float64 6-DOF oracle.

One compiled MJX program per robot, 8 worlds each: the true robot (anchors and platform with the
config's errors) holding 0.1 % less than its own IK at the commanded pose, 17 kg payload.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal.rotation import log_rotation
from cablecal.sim.config import load_robot
from cablecal.sim.platform import commanded_pose, mass_properties
from cablecal.sim.robot import pulley_geometry

PAYLOAD_KG = 17.0


def _worlds(robot):
    """Eight targets over the workspace and the true robot's worlds for them (float64 NumPy)."""
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    fr = np.array([[a, b, c] for a in (0.1, 0.9) for b in (0.15, 0.85) for c in (0.1, 0.9)])
    plat = robot.platform.true()
    anchors = np.asarray(robot.anchors_m) + np.asarray(robot.errors.anchor_offset_m)
    att = np.asarray(plat.attachments_m)
    radius = float(np.asarray(robot.pulley_radius_m))
    with jax.enable_x64(True):
        r_c, rot_c = (np.asarray(v) for v in commanded_pose(robot.platform, lo + (hi - lo) * fr))
        points = r_c[:, None, :] + np.einsum("bij,nj->bni", rot_c, att)
        ell = pulley_geometry(jnp.asarray(anchors), jnp.asarray(points), radius)[0]
        mass, com = (np.asarray(v) for v in mass_properties(plat, PAYLOAD_KG))
    rest = np.asarray(ell) * (1.0 - 0.001)
    return plat, anchors, att, radius, r_c, rot_c, rest, float(mass), com


def _oracle(robot, anchors, att, radius, r_c, rot_c, rest, mass, com):
    from cablecal.sim.platform_oracle import equilibrium, generalized_force, platform_statics

    ea = float(robot.cable_ea_n)
    with jax.enable_x64(True):

        def one(L, r0, rot0):
            s = platform_statics(anchors, L, ea, att, com, mass, radius)
            r, rot = equilibrium(r0, rot0, s, pulley=radius > 0, iterations=60)
            return r, rot, generalized_force(r, jnp.zeros(3), rot, s, pulley=radius > 0)

        r, rot, q = jax.jit(jax.vmap(one))(jnp.asarray(rest), jnp.asarray(r_c), jnp.asarray(rot_c))
        assert np.abs(np.asarray(q)).max() < 1e-8  # N, N m: the float64 balance is exact
        return np.asarray(r), np.asarray(rot)


@pytest.mark.parametrize("name", ["platform4", "cogiro"])
def test_platform_settle_matches_the_float64_oracle(name):
    from cablecal.sim import platform_settle as ps

    robot = load_robot(name)
    plat, anchors, att, radius, r_c, rot_c, rest, mass, com = _worlds(robot)
    r_o, rot_o = _oracle(robot, anchors, att, radius, r_c, rot_c, rest, mass, com)
    b, n = rest.shape
    with jax.enable_x64(False):
        model = ps.platform_model(robot)
        assert model.nsite == 2 * n and model.ntendon == n and model.nv == 6
        inertia = ps.combined_inertia(plat, PAYLOAD_KG)
        f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        worlds = (
            np.broadcast_to(anchors, (b, n, 3)),
            rest,
            np.full(b, float(robot.cable_ea_n)),
            np.full(b, mass),
            np.broadcast_to(com, (b, 3)),
        )
        pose = {"attachments_m": f32(att), "r0_m": f32(r_c), "rot0": f32(rot_c)}
        pose["inertia_kg_m2"] = f32(inertia)
        out = jax.jit(lambda *a, **kw: ps.platform_settle(robot, model, *a, **kw))(
            *map(f32, worlds), **pose
        )
        assert out.r_m.dtype == jnp.float32
    assert np.asarray(out.settled).all()
    steps = np.asarray(out.steps)
    assert steps.max() < robot.sim.max_steps
    tool = np.asarray(plat.tool_m)
    r_m, rot_m = np.asarray(out.r_m, np.float64), np.asarray(out.rot, np.float64)
    gap_um = 1e6 * np.linalg.norm(r_m + rot_m @ tool - (r_o + rot_o @ tool), axis=1)
    with jax.enable_x64(True):
        drot = log_rotation(jnp.asarray(np.einsum("bij,bkj->bik", rot_m, rot_o)))
    gap_urad = 1e6 * np.linalg.norm(np.asarray(drot), axis=1)
    # measured: platform4 0.7 um / 3.9 urad, cogiro 0.7 um / 1.1 urad (the float32 floor)
    assert gap_um.max() < 10.0, gap_um
    assert gap_urad.max() < 10.0, gap_urad
    if name == "platform4":  # underactuated: its rest orientation is the statics', far from level
        with jax.enable_x64(True):
            tilt = np.linalg.norm(np.asarray(log_rotation(jnp.asarray(rot_o))), axis=1)
        assert tilt.max() > 0.1
