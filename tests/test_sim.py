"""The MJX settle against the static oracle; settle detection; randomisation; sharding."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cablecal.sim import statics
from cablecal.sim.config import load_robot
from cablecal.sim.sampling import sample_targets

ROOT = Path(__file__).resolve().parents[1]
N = 96
PAYLOADS = (5.0, 17.0, 33.0)


@pytest.fixture(scope="module")
def targets(robot):
    return sample_targets(robot.workspace_lo_m, robot.workspace_hi_m, N, "uniform", seed=3)


@pytest.fixture(scope="module")
def settled(robot, targets):
    """reach() without noise for three payloads: one compiled function shared by the tests."""
    from cablecal.sim import settle as sim

    return {m: sim.reach(robot, targets, m, seed=1, noise=False) for m in PAYLOADS}


@pytest.mark.parametrize("payload", PAYLOADS)
def test_mjx_agrees_with_static_oracle(robot, targets, settled, payload):

    res = settled[payload]
    assert res.measured_m.shape == (N, 3) and res.settled.shape == (N,)
    assert res.settled.all()
    oracle = statics.oracle_reach(robot, targets, payload, seed=1)
    gap_mm = np.linalg.norm(res.measured_m - oracle, axis=1) * 1e3
    assert gap_mm.max() <= 0.1, f"max MJX-oracle gap {gap_mm.max():.4f} mm"
    # and the errors themselves are realistic (mm to cm), mostly a sag
    err = np.linalg.norm(targets - res.measured_m, axis=1) * 1e3
    assert 5.0 < err.mean() < 100.0


def test_payload_changes_the_error(settled):
    z5 = settled[5.0].measured_m[:, 2]
    z33 = settled[33.0].measured_m[:, 2]
    assert np.mean(z5 - z33) > 5e-3  # heavier payload sags more (m)


def test_reach_is_deterministic_and_seeded(robot, targets):
    from cablecal.sim import settle as sim

    a = sim.reach(robot, targets[:50], 17.0, seed=4, noise=False)
    b = sim.reach(robot, targets[:50], 17.0, seed=4, noise=False)
    np.testing.assert_array_equal(a.measured_m, b.measured_m)


def test_reach_reports_progress_before_and_after_every_chunk(robot, targets):
    from cablecal.sim import settle as sim

    assert sim.chunk_size(100_000) == sim.CPU_MAX_CHUNK  # the CPU default
    assert sim.chunk_size(100_000, max_chunk=sim.MAX_CHUNK) == sim.MAX_CHUNK
    assert sim.chunk_size(10) == sim.chunk_size(sim.MIN_CHUNK) == sim.MIN_CHUNK  # one program
    calls = []
    c = sim.MIN_CHUNK  # the settled fixture's chunk: its compiled program serves this test
    t = np.resize(targets, (2 * c + 8, 3))  # 3 chunks
    sim.reach(robot, t, 17.0, seed=1, noise=False, max_chunk=c, progress=lambda *a: calls.append(a))
    n = len(t)
    assert [(d, k, i["chunk"]) for d, k, i in calls] == [
        (0, n, "1/3"),
        (c, n, "2/3"),
        (2 * c, n, "3/3"),
        (n, n, "3/3"),
    ]
    assert all(i["unsettled"] == 0 for _, _, i in calls)


@pytest.mark.fast
def test_reach_rejects_bad_input(robot):
    from cablecal.errors import InputError
    from cablecal.sim import settle as sim

    with pytest.raises(InputError):
        sim.reach(robot, np.zeros((0, 3)), 5.0)
    with pytest.raises(InputError):
        sim.reach(robot, np.zeros((4, 3)), -1.0)


@pytest.fixture(scope="module")
def family_worlds():
    """8 randomised worlds of the family robot one predictor step off their rest (so they need
    different settle times), and their settle on the CPU's single copy of the step."""
    import jax
    import jax.numpy as jnp

    from cablecal.sim import sag, worlds
    from cablecal.sim import settle as sim
    from cablecal.sim.robot import command_lengths

    fam = load_robot(ROOT / "configs" / "family.toml")
    fam = fam.replace(sim=dataclasses.replace(fam.sim, predictor_iterations=1))
    _, mjx_model = worlds.make_mjx_model(fam)
    cmd = jnp.asarray(sample_targets(fam.workspace_lo_m, fam.workspace_hi_m, 8, "uniform"))
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    model_b, in_axes = sag.world_models(
        mjx_model,
        keys,
        robot=fam,
        payload_kg=17.0,
        lengths_m=command_lengths(fam, cmd),
        command_m=cmd,
    )
    settled = jax.jit(lambda m: sim.settle(m, in_axes, fam))(model_b)
    return fam, model_b, in_axes, settled


def test_randomize_draws_per_world_fields(family_worlds):
    fam, model_b, in_axes, (x, ok, steps) = family_worlds
    assert in_axes.body_mass == 0 and in_axes.tendon_stiffness == 0
    assert in_axes.geom_size is None
    mass = np.asarray(model_b.body_mass)[:, 1]
    assert mass.shape == (8,) and np.std(mass) > 0.0  # payload spread
    assert np.std(np.asarray(model_b.tendon_stiffness)[:, 0]) > 0.0  # EA spread
    assert np.asarray(ok).all() and np.all(np.isfinite(np.asarray(x)))
    assert np.asarray(steps).max() > fam.sim.check_every  # some worlds are stragglers


def _spring_stepper(mjx, robot):
    """``sag.stepper``'s stand-in: a damped spring per world instead of the MJX step (the
    settle's scheduling, not its physics). Its stiffness and rest point read the world's
    payload mass, cable stiffnesses and anchors, so a world run with another world's fields
    rests elsewhere, after other steps; the worlds settle after 70-140 steps."""
    import jax.numpy as jnp

    def step(model, data):
        w = model.body_mass[1] + 1e-4 * jnp.sum(model.tendon_stiffness) + jnp.sum(model.site_pos)
        k = 40.0 + 40.0 * (1.0 + jnp.sin(3.0 * w))
        rest = 1e-3 * (1.0 + 0.5 * jnp.cos(w + jnp.arange(data.qpos.shape[0])))
        qvel = data.qvel + 0.01 * (-k * (data.qpos - rest) - 12.0 * data.qvel)
        return data.replace(qpos=data.qpos + 0.01 * qvel, qvel=qvel)

    return step


def test_settle_in_rounds_equals_the_all_worlds_first_phase(family_worlds, monkeypatch):
    """The CPU's single-copy settle (first check and stragglers in rounds of one world here)
    runs every world exactly as the all-worlds first phase with a 4-world straggler batch: the
    rounds checked on the family's 8 worlds with a damped spring as the step (two programs of
    a few seconds; with the MJX step, 19 s of compile on 2 cores, in make test-slow below)."""
    import jax

    from cablecal.sim import sag
    from cablecal.sim import settle as sim

    fam, model_b, in_axes, _ = family_worlds
    monkeypatch.setattr(sag, "stepper", _spring_stepper)
    x, ok, steps = jax.jit(lambda m: sim.settle(m, in_axes, fam))(model_b)
    x2, ok2, steps2 = jax.jit(
        lambda m: sim.settle(m, in_axes, fam, tail_fraction=0.5, first_in_rounds=False)
    )(model_b)
    steps = np.asarray(steps)
    assert np.asarray(ok).all() and len(set(steps.tolist())) > 2  # stragglers in rounds
    np.testing.assert_array_equal(np.asarray(steps2), steps)
    np.testing.assert_array_equal(np.asarray(ok2), np.asarray(ok))
    np.testing.assert_allclose(np.asarray(x2), np.asarray(x), atol=1e-6)


@pytest.mark.slow  # the all-worlds program of the MJX step: 19 s of compile on 2 cores
def test_settle_in_rounds_equals_the_all_worlds_first_phase_on_mjx(family_worlds):
    """The same on the MJX step: the CPU's single-copy settle runs every world exactly as the
    all-worlds first phase with a 4-world straggler batch."""
    import jax

    from cablecal.sim import settle as sim

    fam, model_b, in_axes, (x, ok, steps) = family_worlds
    x2, ok2, steps2 = jax.jit(
        lambda m: sim.settle(m, in_axes, fam, tail_fraction=0.5, first_in_rounds=False)
    )(model_b)
    np.testing.assert_array_equal(np.asarray(steps2), np.asarray(steps))
    np.testing.assert_array_equal(np.asarray(ok2), np.asarray(ok))
    np.testing.assert_allclose(np.asarray(x2), np.asarray(x), atol=1e-6)


@pytest.mark.slow
def test_world_axis_is_sharded_over_devices(robot, targets, settled):
    """The settle's worlds over 4 host devices: the positions of the one-device settle."""
    code = textwrap.dedent(
        f"""
        import json, sys, jax, numpy as np
        from cablecal.sim.config import load_robot
        from cablecal.sim.sampling import sample_targets
        from cablecal.sim import settle as sim
        r = load_robot(sys.argv[1])
        t = sample_targets(r.workspace_lo_m, r.workspace_hi_m, {N}, "uniform", seed=3)
        res = sim.reach(r, t, 17.0, seed=1, noise=False)
        print(json.dumps({{"ndev": len(jax.devices()), "m": res.measured_m.tolist(),
                          "ok": bool(res.settled.all())}}))
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    env["JAX_PLATFORMS"] = "cpu"
    cfg = str(ROOT / "configs" / "default.toml")
    out = subprocess.run(
        [sys.executable, "-c", code, cfg], env=env, capture_output=True, text=True, check=True
    )
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["ndev"] == 4 and got["ok"]
    # the same worlds as the settled fixture's 17 kg ones (checked against the oracle above)
    one = settled[17.0].measured_m
    # float32 rounding of 512-world device batches against one 2,048 batch: 2.4e-6 m measured
    assert np.abs(np.asarray(got["m"]) - one).max() < 1e-5
    oracle = statics.oracle_reach(robot, targets, 17.0, seed=1)
    assert np.abs(np.asarray(got["m"]) - oracle).max() < 1e-4


def test_cpu_settle_step_makes_no_lapack_cholesky_calls(robot):
    """On the CPU the mass matrix is factorised in plain JAX (sparse LDL), not by LAPACK.

    Batched LAPACK calls of more than 22,223 3x3 matrices block an XLA:CPU pool thread while
    they wait for their sub-tasks, and mjx.step has two such chains that run concurrently: a
    deadlock on two cores. Only the predictor's single LU solve may remain.
    """
    import jax

    from cablecal.sim import settle as sim

    assert jax.devices()[0].platform == "cpu"
    n = 256
    fn = sim.batch_fn(robot, n, noise=True, randomize_worlds=True, max_steps=None)
    args = (
        statics.payload_key(0, 33.0),
        np.arange(n, dtype=np.int32),
        np.zeros((n, 3), np.float32),
        np.float32(33.0),
    )
    text = str(jax.make_jaxpr(fn)(*args))
    assert "cholesky" not in text  # the dense MJX path: cho_factor / cho_solve every step
    assert text.count("custom_linear_solve") <= 1  # jnp.linalg.solve in the predictor
