"""The platform settle's fast predictor (`sim/platform_predict.py`): the unrolled LDL^T solve
against NumPy, its lifted pivots a descent direction, and the fast schedule's pose against the
float64 oracle of the same worlds."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal.sim import platform_predict as pp


def _solve(k, q):
    return pp.ldl_solve(pp.ldl_factor(k), q)


def _spd(rng, scales):
    a = rng.normal(size=(6, 6))
    s = np.diag(scales)
    return s @ (a @ a.T + 6 * np.eye(6)) @ s


def test_ldl_solves_a_badly_scaled_positive_definite_system():
    rng = np.random.default_rng(0)
    k = _spd(rng, [1e3, 1e3, 1e3, 1.0, 1.0, 0.1])  # N/m against N m/rad, as the stiffness
    q = rng.normal(size=6)
    with jax.enable_x64(True):
        x = jax.jit(_solve)(jnp.asarray(k), jnp.asarray(q))
        np.testing.assert_allclose(np.asarray(x), np.linalg.solve(k, q), rtol=1e-9)
    x32 = jax.jit(_solve)(jnp.asarray(k, jnp.float32), jnp.asarray(q, jnp.float32))
    np.testing.assert_allclose(np.asarray(x32), np.linalg.solve(k, q), rtol=2e-4)


def test_lifted_pivots_step_down_an_indefinite_energy():
    rng = np.random.default_rng(1)
    vec = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    k = vec @ np.diag([5.0, 3.0, 1.0, 0.5, -0.2, -2.0]) @ vec.T  # two negative curvatures
    with jax.enable_x64(True):
        solve = jax.jit(_solve)
        for _ in range(5):
            q = rng.normal(size=6)  # the generalised force -dE/dq
            d = np.asarray(solve(jnp.asarray(k), jnp.asarray(q)))
            assert np.isfinite(d).all() and float(q @ d) > 0.0  # E falls along d


@pytest.mark.slow  # 23 s (platform4), the GPU-sized path; the LDL^T unit tests stay in make test
@pytest.mark.parametrize("name", ["platform4", "cogiro"])
def test_fast_schedule_lands_at_the_oracle_rest(name):
    from cablecal.rotation import log_rotation
    from cablecal.sim.config import load_robot
    from cablecal.sim.platform import commanded_pose, mass_properties
    from cablecal.sim.platform_oracle import equilibrium, platform_statics
    from cablecal.sim.statics import payload_key
    from cablecal.sim.worlds import oracle_worlds

    robot = load_robot(name)
    plat = robot.platform.true()
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    cmd = lo + (hi - lo) * np.random.default_rng(2).uniform(size=(8, 3))
    radius = float(np.asarray(robot.pulley_radius_m))

    @jax.jit
    def worlds(cmd, key):  # the settle's world draws and the predictor's start
        c, world, rest, _ = oracle_worlds(robot, cmd, 17.0, key, True)
        mass, com = jax.vmap(lambda m: mass_properties(plat, m))(world.mass_kg)
        att = jnp.asarray(plat.attachments_m, jnp.float32)
        st = jax.vmap(lambda a, L, e, cc, m: platform_statics(a, L, e, att, cc, m, radius))(
            world.anchors_m, rest, world.ea_n, com.astype(jnp.float32), mass
        )
        return st, *commanded_pose(robot.platform, c)

    st, r0, rot0 = worlds(jnp.asarray(cmd, jnp.float32), payload_key(0, 17.0))
    plan = pp.fast_plan(robot.n_cables)
    if plan.tail:  # the tail's 1/8 of 8 worlds would be one: half of them through the tail
        plan = dataclasses.replace(plan, tail_fraction=0.5)
    r, rot = jax.jit(lambda s, a, b: pp.predict_pose_fast(s, a, b, radius > 0, plan))(st, r0, rot0)
    with jax.enable_x64(True):
        st64 = jax.tree_util.tree_map(lambda v: jnp.asarray(np.asarray(v, np.float64)), st)
        f64 = [jnp.asarray(np.asarray(v, np.float64)) for v in (r0, rot0)]
        one = lambda s, a, b: equilibrium(a, b, s, pulley=radius > 0, iterations=60)  # noqa: E731
        r_ref, rot_ref = jax.vmap(one)(st64, *f64)
        gap_rad = log_rotation(jnp.asarray(np.asarray(rot, np.float64)) @ rot_ref.swapaxes(-1, -2))
    gap_um = 1e6 * np.linalg.norm(np.asarray(r, np.float64) - np.asarray(r_ref), axis=1)
    gap_urad = 1e6 * np.linalg.norm(np.asarray(gap_rad), axis=1)
    assert gap_um.max() < 10.0 and gap_urad.max() < 30.0, (gap_um, gap_urad)
