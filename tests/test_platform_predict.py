"""The platform settle's fast predictor (`sim/platform_predict.py`): the unrolled LDL^T solve
against NumPy, its lifted pivots a descent direction, and the fast schedule's pose against the
float64 oracle of the same worlds."""

from __future__ import annotations

import dataclasses
import itertools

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


def _worlds_and_oracle(name: str, n: int):
    """``n`` of the settle's worlds of ``name`` (17 kg): the float32 statics, the commanded start
    pose, the pulley flag, and the float64 oracle's rest (60 Newton steps) of the same worlds."""
    from cablecal.sim.config import load_robot
    from cablecal.sim.platform import commanded_pose, mass_properties
    from cablecal.sim.platform_oracle import equilibrium, platform_statics
    from cablecal.sim.statics import payload_key
    from cablecal.sim.worlds import oracle_worlds

    robot = load_robot(name)
    plat = robot.platform.true()
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    cmd = lo + (hi - lo) * np.random.default_rng(2).uniform(size=(n, 3))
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
    with jax.enable_x64(True):
        st64 = jax.tree_util.tree_map(lambda v: jnp.asarray(np.asarray(v, np.float64)), st)
        f64 = [jnp.asarray(np.asarray(v, np.float64)) for v in (r0, rot0)]
        one = lambda s, a, b: equilibrium(a, b, s, pulley=radius > 0, iterations=60)  # noqa: E731
        r_ref, rot_ref = jax.vmap(one)(st64, *f64)
    return robot, st, r0, rot0, radius > 0, (np.asarray(r_ref), np.asarray(rot_ref))


def _gaps(r, rot, ref) -> tuple[np.ndarray, np.ndarray]:
    """Origin (um) and orientation (urad) gaps of float32 poses to the oracle's ``ref``."""
    from cablecal.rotation import log_rotation

    with jax.enable_x64(True):
        rot64 = jnp.asarray(np.asarray(rot, np.float64))
        w = log_rotation(rot64 @ jnp.asarray(ref[1]).swapaxes(-1, -2))
    gap_um = 1e6 * np.linalg.norm(np.asarray(r, np.float64) - ref[0], axis=1)
    return gap_um, 1e6 * np.linalg.norm(np.asarray(w), axis=1)


def _box_worlds():
    """8 worlds of an 8-cable crossed platform in a 4 x 3 x 3 m box (straight cables, 20 kg),
    float64: the statics, the start pose (cables 0.2 % short of reaching it) and the oracle's
    rest (60 Newton steps)."""
    from cablecal.sim.platform_oracle import equilibrium, platform_statics

    box = np.array(list(itertools.product([-2.0, 2.0], [-1.5, 1.5], [0.0, 3.0])))
    att = 0.15 * np.sign(box) * np.array([1, 1, 0]) + 0.1 * np.sign(box[:, 2:] - 1.5) * [0, 0, 1]
    r0 = np.random.default_rng(0).uniform([-1, -0.7, 0.8], [1, 0.7, 2.2], size=(8, 3))
    rest = np.linalg.norm(box[None] - (r0[:, None] + att[None]), axis=-1) * (1 - 2e-3)
    com = np.array([0.0, 0.0, -0.05])

    @jax.jit
    def worlds(rest, r0):  # one program: the statics, the start, the oracle's rest
        one = lambda L: platform_statics(jnp.asarray(box), L, 2e5, jnp.asarray(att), com, 20.0)  # noqa: E731
        st = jax.vmap(one)(rest)
        rot0 = jnp.broadcast_to(jnp.eye(3, dtype=rest.dtype), (8, 3, 3))
        ref = jax.vmap(lambda s, a, b: equilibrium(a, b, s, iterations=60))(st, r0, rot0)
        return st, r0, rot0, ref

    return worlds(jnp.asarray(rest), jnp.asarray(r0))


def test_curvature_acceptance_keeps_newtons_convergence():
    # 4 LDL^T steps from 2.5-7 mm off land at the float64 oracle's rest to rounding with the
    # new acceptance (a slope of up to half |slope(0)|); with the oracle's rule (slope <= 0: the
    # full step that passes the minimum by a third-order amount is refused, 1/2 taken) the
    # error only halved a step: 30 um left after these 4 steps (float32 on robot worlds: the
    # slow test below, tests/test_platform_sim.py)
    from cablecal.rotation import log_rotation

    plan = pp.PredictorPlan(steps=4, line_search=2, accept=0.5)
    with jax.enable_x64(True):
        st, r0, rot0, (r_ref, rot_ref) = _box_worlds()
        r, rot = jax.jit(lambda s, a, b: pp.predict_pose_fast(s, a, b, False, plan))(st, r0, rot0)
        w = np.asarray(log_rotation(np.asarray(rot) @ np.swapaxes(np.asarray(rot_ref), -1, -2)))
    r0, r, r_ref = (np.asarray(v) for v in (r0, r, r_ref))
    assert np.linalg.norm(r0 - r_ref, axis=1).min() > 2e-3  # a real start gap
    assert np.linalg.norm(r - r_ref, axis=1).max() < 1e-12
    assert np.linalg.norm(w, axis=1).max() < 1e-12


@pytest.mark.slow  # 23 s (platform4), the GPU-sized path; the LDL^T unit tests stay in make test
@pytest.mark.parametrize("name", ["platform4", "cogiro"])
def test_fast_schedule_lands_at_the_oracle_rest(name):
    robot, st, r0, rot0, pulley, ref = _worlds_and_oracle(name, 8)
    plan = pp.fast_plan(robot.n_cables)
    if plan.tail:  # the tail's 1/8 of 8 worlds would be one: half of them through the tail
        plan = dataclasses.replace(plan, tail_fraction=0.5)
    r, rot = jax.jit(lambda s, a, b: pp.predict_pose_fast(s, a, b, pulley, plan))(st, r0, rot0)
    gap_um, gap_urad = _gaps(r, rot, ref)
    assert gap_um.max() < 10.0 and gap_urad.max() < 30.0, (gap_um, gap_urad)
