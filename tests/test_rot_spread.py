"""Rows commanded at orientations of their own (``simulate --rot-spread-mrad``): the draws, the
simulated rest against the float64 oracle, the refusals, identify's rows and physics at each
row's orientation (rows at the platform's own unchanged), and what the spread makes
identifiable: an anchor and its attachment point moved by the same vector."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, read_dataset, write_dataset
from cablecal.identify.rows import load_rows, posed_orientations
from cablecal.sim.config import load_robot
from cablecal.sim.robot import command_lengths
from cablecal.sim.sampling import sample_orientations

from .platform_pose import scaled_pose


def _targets(robot, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    return rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo), (n, 3))


@pytest.mark.fast
def test_the_orientations_are_a_seeded_ball_about_the_platforms_own():
    from cablecal.data.orientation import matrix_to_rotvec, rotvec_to_matrix

    own = np.array([0.0, 0.02, -0.01])
    w = sample_orientations(own, 4000, 100.0, seed=3)
    assert np.array_equal(w, sample_orientations(own, 4000, 100.0, seed=3))
    assert not np.array_equal(w, sample_orientations(own, 4000, 100.0, seed=4))
    d = matrix_to_rotvec(rotvec_to_matrix(w) @ rotvec_to_matrix(own).T)  # exp(d) = R R_own^T
    angle = np.linalg.norm(d, axis=1)
    assert angle.max() <= 0.1 + 1e-9 and angle.max() > 0.099
    # uniform in the ball: the angle's cube uniform (median radius 0.1 * 0.5^(1/3))
    assert abs(np.median(angle) - 0.1 * 0.5 ** (1 / 3)) < 0.002
    assert np.abs(d.mean(axis=0)).max() < 0.004  # no preferred direction
    assert np.array_equal(sample_orientations(own, 5, 0.0), np.repeat(own[None], 5, axis=0))


@pytest.mark.fast
def test_a_spread_is_refused_where_the_robot_does_not_command_its_orientation(tmp_path, runner):
    before = sorted(tmp_path.iterdir())
    for config, why in (
        ("default", "point mass"),
        ("platform4", "does not command its orientation"),
    ):
        out = tmp_path / config
        args = ["simulate", "--config", config, "--samples", "4", "--out", str(out)]
        res = runner.invoke(app, [*args, "--rot-spread-mrad", "50"])
        assert res.exit_code == 1, res.output
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "--rot-spread-mrad" in lines[0] and why in lines[0], lines
    res = runner.invoke(app, ["simulate", "--config", "cogiro", "--samples", "4", "--out",
                              str(tmp_path / "neg"), "--rot-spread-mrad", "-1"])  # fmt: skip
    assert res.exit_code == 1 and "--rot-spread-mrad" in res.stderr
    assert sorted(tmp_path.iterdir()) == before


def _posed_file(tmp_path, robot, n, spread_mrad, *, cables: bool, name="posed.csv"):
    t = _targets(robot, n, 5)
    own = np.asarray(robot.platform.command_rotvec_rad, np.float64)
    rot = sample_orientations(own, n, spread_mrad, seed=5)
    with jax.enable_x64(True):
        lengths = np.asarray(command_lengths(robot, jnp.asarray(t), rotvec_rad=jnp.asarray(rot)))
    ds = Dataset(t, t, np.full(n, 17.0), cables_m=lengths if cables else None, target_rot_rad=rot)
    return write_dataset(tmp_path / name, ds, make_meta(kind="synthetic")), rot, lengths


@pytest.mark.fast
def test_identify_rows_command_each_row_at_its_orientation(tmp_path):
    robot = load_robot("cogiro")
    path, rot, lengths = _posed_file(tmp_path, robot, 6, 100.0, cables=False)
    rows = load_rows([path], robot)
    assert rows.files[0]["commands"] == "nominal_ik"
    assert np.abs(rows.posed_rot_rad - rot).max() < 1e-9
    assert np.abs(rows.lengths_m - lengths).max() < 1e-9  # not the lengths at the own one
    with jax.enable_x64(True):
        level = np.asarray(command_lengths(robot, jnp.asarray(rows.target_m)))
    assert np.abs(rows.lengths_m - level).max() > 1e-2
    # the columns at the platform's own orientation: the rows of a file without them, to the bit
    t = rows.target_m
    own = np.broadcast_to(np.asarray(robot.platform.command_rotvec_rad), t.shape)
    a = write_dataset(tmp_path / "own.csv", Dataset(t, t, np.full(6, 17.0), target_rot_rad=own),
                      make_meta())  # fmt: skip
    b = write_dataset(tmp_path / "bare.csv", Dataset(t, t, np.full(6, 17.0)), make_meta())
    ra, rb = load_rows([a], robot), load_rows([b], robot)
    assert ra.posed_rot_rad is None and np.array_equal(ra.lengths_m, rb.lengths_m)
    # a robot that does not command its orientation: no posed rows
    assert posed_orientations(load_robot("platform4"), rot) is None


@pytest.mark.slow  # the posed chunk program and the float64 oracle of cogiro: ~25 s of CPU
def test_simulate_writes_the_orientations_and_rests_at_them(tmp_path):
    from cablecal.sim.platform_reach import platform_oracle_reach, posed_reach
    from cablecal.sim.simulate import simulate_datasets

    robot = load_robot("cogiro")
    rep = simulate_datasets(robot, out_dir=tmp_path, payloads_kg=[17.0], samples=8, seed=2,
                            rot_spread_mrad=80.0)  # fmt: skip
    assert rep["rot_spread_mrad"] == 80.0 and rep["datasets"][0]["settle_failures"] == 0
    ds = read_dataset(rep["datasets"][0]["path"])
    own = np.asarray(robot.platform.command_rotvec_rad)
    rot = sample_orientations(own, 8, 80.0, seed=2)
    assert np.array_equal(ds.target_rot_rad, rot) and ds.meta["rot_spread_mrad"] == 80.0
    t32 = ds.target_m.astype(np.float32)
    cables = np.asarray(command_lengths(robot, t32, rotvec_rad=rot.astype(np.float32)))
    assert np.abs(ds.cables_m - cables).max() < 1e-8
    # the worlds rest where the float64 oracle puts them commanded at those orientations
    tool, w, ok = posed_reach(robot, ds.target_m, rot, 17.0, seed=2, noise=False)
    want_tool, want_w = platform_oracle_reach(robot, ds.target_m, 17.0, seed=2, rotvec_rad=rot)
    assert ok.all()
    assert np.abs(tool - want_tool).max() < 10e-6 and np.abs(w - want_w).max() < 10e-6
    # they are turned by the command (~80 mrad), not at the platform's own orientation
    assert np.linalg.norm(want_w - own, axis=1).max() > 0.03
    # the measured rows: the same worlds with the tracker's noise (~0.1 mm)
    assert np.abs(ds.measured_m - want_tool).max() < 1e-3


def _common_shift_jacobian(robot, rot, cable, h=1e-4):
    """(6n, 3) the derivative (central differences, float64) of the rows' tool points and
    orientations (scaled to metres by the reflectors' baseline) in a shift of cable
    ``cable``'s anchor and attachment point by one vector, through the identify physics; the
    rows commanded at ``rot`` (n, 3)."""
    from cablecal.identify.orientation import orientation_scale_m
    from cablecal.models.physics import Physics, nominal_of

    n = len(rot)
    t = _targets(robot, n, 9)
    base = Physics.of_config(robot).deviations
    with jax.enable_x64(True):
        r64 = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), robot)
        dev0 = {k: jnp.zeros_like(jnp.asarray(v, jnp.float64)) for k, v in base.items()}
        tj, wj = jnp.asarray(t), jnp.asarray(rot)
        args = (tj, command_lengths(r64, tj, rotvec_rad=wj), jnp.full(n, 17.0), wj)
        scale = jnp.asarray(orientation_scale_m(robot))

        def pose(v):
            dev = dict(dev0)
            dev["anchor_m"] = dev0["anchor_m"].at[cable].add(v)
            dev["attachment_m"] = dev0["attachment_m"].at[cable].add(v)
            return np.asarray(scaled_pose(nominal_of(r64), dev, *args, scale))

        cols = [(pose(h * e) - pose(-h * e)) / (2 * h) for e in np.eye(3)]
    return np.stack(cols, axis=1)


def test_a_spread_separates_an_anchor_from_its_attachment_point():
    """An anchor and its attachment point moved by the same v change the cable by (I - R) v:
    on CoGiRo's level rows (a few mrad of tilt) that shift barely moves the tool point or the
    orientation (what it moves comes from the moment arm); rows commanded 200 mrad apart see
    it several times better in its weakest direction."""
    robot = load_robot("cogiro")
    n = 12
    own = np.asarray(robot.platform.command_rotvec_rad, np.float64)
    level = np.linalg.svd(
        _common_shift_jacobian(robot, np.repeat(own[None], n, axis=0), 2), compute_uv=False
    )
    rot = sample_orientations(own, n, 200.0, seed=1)
    spread = np.linalg.svd(_common_shift_jacobian(robot, rot, 2), compute_uv=False)
    # the weakest direction's response (m per m of shift, over the rows)
    assert spread[-1] > 4 * level[-1], (level, spread)
