"""Platform robots through `reach` and `simulate`: the MJX settle (`sim/platform_settle.py`) of
the worlds `reach` draws (winch, anchor and platform errors) against the float64 oracle of the
same worlds, within 10 um / 10 urad; the tracker's noise on position and orientation."""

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
    assert gap_um.max() < 10.0, gap_um
    assert gap_urad.max() < 10.0, gap_urad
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
