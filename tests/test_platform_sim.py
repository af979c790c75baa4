"""Platform robots through `reach` and `simulate`: the MJX settle (`sim/platform_settle.py`) and
its float64 finish (`sim/platform_finish.py`) of the worlds `reach` draws (winch, anchor and
platform errors) against the float64 oracle of the same worlds, within 2 um / 5 urad (the
issue's bound: 10 um / 10 urad); the finish at the statics of its own inputs; the tracker's
noise on position and orientation."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from cablecal.sim.config import load_robot

PAYLOAD_KG = 17.0


def _targets(robot, n: int, seed: int) -> np.ndarray:
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    return lo + (hi - lo) * np.random.default_rng(seed).uniform(size=(n, 3))


NAMES = ["platform4", pytest.param("cogiro", marks=pytest.mark.slow)]
_SETTLED: dict = {}


def _settled(name: str):
    """(robot, 16 targets, their noise-free reach): one chunk program of 16 worlds, compiled
    once for both checks below (the first of them pays for it)."""
    from cablecal.sim.settle import reach

    if name not in _SETTLED:
        robot = load_robot(name)
        x = _targets(robot, 16, 0)
        _SETTLED[name] = robot, x, reach(robot, x, PAYLOAD_KG, seed=3, noise=False, max_chunk=16)
    return _SETTLED[name]


@pytest.mark.parametrize("name", NAMES)
def test_the_tracker_adds_noise_to_the_tool_point_and_the_orientation(name):
    """Noise on the tool point and, through the reflectors, on the orientation (the same
    program: the noise scale is an argument)."""
    from cablecal.sim.settle import reach

    robot, x, res = _settled(name)
    noisy = reach(robot, x, PAYLOAD_KG, seed=3, noise=True, max_chunk=16)
    d_um = 1e6 * np.abs(noisy.measured_m - res.measured_m)
    d_urad = 1e6 * np.abs(noisy.rotation_rad - res.rotation_rad)
    assert 5.0 < d_um.mean() < 200.0 and 5.0 < d_urad.mean() < 2000.0


@pytest.mark.parametrize("name", NAMES)
def test_reach_agrees_with_the_oracle_of_the_same_worlds(name):
    from cablecal.rotation import exp_rotvec, log_rotation
    from cablecal.sim.platform_reach import platform_oracle_reach

    robot, x, res = _settled(name)
    assert res.settled.all() and res.rotation_rad is not None
    tool, w = platform_oracle_reach(robot, x, PAYLOAD_KG, seed=3)
    with jax.enable_x64(True):
        drot = log_rotation(exp_rotvec(res.rotation_rad) @ np.swapaxes(exp_rotvec(w), -1, -2))
    gap_um = 1e6 * np.linalg.norm(res.measured_m - tool, axis=1)
    gap_urad = 1e6 * np.linalg.norm(np.asarray(drot), axis=1)
    # what is left is the oracle's own float32 inputs: its rest lengths, computed outside the
    # settle's program, differ by an ulp (4.8e-7 m), which turns platform4 by ~1.5 urad
    assert gap_um.max() < 2.0, gap_um
    assert gap_urad.max() < 5.0, gap_urad
    if name == "platform4":  # underactuated: the statics set its orientation, far from level
        assert np.linalg.norm(w, axis=1).max() > 0.1


def test_simulate_writes_a_platform_dataset_with_its_orientation(runner, tmp_path):
    import json

    from cablecal.cli import app
    from cablecal.data.dataset import read_dataset

    args = ["simulate", "--config", "platform4", "--payload", "17", "--samples", "8"]
    res = runner.invoke(app, [*args, "--seed", "1", "--out", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.output
    row = json.loads(res.output)["datasets"][0]
    assert row["samples"] == 8 and row["settle_failures"] == 0
    ds = read_dataset(tmp_path / "sim_17kg.csv")
    assert ds.measured_rot_rad is not None and ds.measured_rot_rad.shape == (8, 3)
    assert ds.target_rot_rad is None  # the robot's own commanded orientation (identity)
    # the statics tilt the 4-cable platform and move its tool point by centimetres
    assert np.linalg.norm(ds.measured_rot_rad, axis=1).mean() > 0.05
    assert 10.0 < row["mean_error_mm"] < 500.0


def test_the_finish_ends_at_the_statics_of_its_inputs():
    """The float64 finish from the MJX rest: the generalised force of the statics the settle
    was given is ~0 there (float64 rounding, not float32's), and the MJX rest alone is within
    the basin's reach of it (um, tens of urad: what the finish takes away)."""
    from cablecal.rotation import log_rotation
    from cablecal.sim.platform_finish import finish_pose
    from cablecal.sim.platform_oracle import generalized_force, platform_statics
    from cablecal.sim.platform_reach import platform_chunk_fn
    from cablecal.sim.statics import payload_key

    robot, x, _ = _settled("platform4")  # its chunk program, compiled above, is reused
    settle = platform_chunk_fn(robot, noise=False, randomize_worlds=True, max_steps=None).settle
    key = payload_key(3, PAYLOAD_KG)
    statics, pose, _, settled, _ = settle(
        key, np.arange(16, dtype=np.int32), x.astype(np.float32), np.float32(PAYLOAD_KG)
    )
    assert np.asarray(settled).all()
    att = np.array(robot.platform.true().attachments_m, np.float64)
    radius = float(np.asarray(robot.pulley_radius_m))
    with jax.enable_x64(True):
        r, rot = jax.jit(lambda *a: finish_pose(*a, attachments_m=att, radius_m=radius))(
            *statics, *pose
        )
        f64 = [np.asarray(v, np.float64) for v in statics]
        q = jax.vmap(
            lambda a, L, e, m, c, rr, R: generalized_force(
                rr, np.zeros(3), R, platform_statics(a, L, e, att, c, m, radius), pulley=radius > 0
            )
        )(*f64, r, rot)
        turn = log_rotation(np.asarray(pose[1], np.float64) @ np.swapaxes(np.asarray(rot), 1, 2))
    force_n = np.abs(np.asarray(q)).max()
    assert force_n < 1e-6, force_n  # the settle's float32 rest: ~1e-2 N
    moved_um = 1e6 * np.linalg.norm(np.asarray(pose[0], np.float64) - np.asarray(r), axis=1)
    turned_urad = 1e6 * np.linalg.norm(np.asarray(turn), axis=1)
    assert moved_um.max() < 20.0 and turned_urad.max() < 100.0, (moved_um, turned_urad)
