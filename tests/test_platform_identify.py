"""Platform robots in `identify`: the forward physics against the oracle, its derivatives, the
inverse, recovering planted platform deviations, refusals."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.models.physics import Physics, commands_for, nominal_of
from cablecal.models.platform_physics import gauge_projector, reached_pose
from cablecal.sim.config import load_robot
from cablecal.sim.platform import commanded_pose, mass_properties
from cablecal.sim.platform_oracle import equilibrium, platform_statics
from cablecal.sim.robot import command_lengths

from .platform_pose import scaled_pose

N = 32


def _f64(tree):
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), tree)


def _zero_dev(robot):
    dev = Physics.of_config(robot).deviations
    return {k: np.zeros_like(np.asarray(v, np.float64)) for k, v in dev.items()}


def _targets(robot, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    return rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo), (n, 3))


@jax.jit
def _pose(nom, dev, t, lengths, m):
    return reached_pose(nom, dev, t, lengths, m)


def _forward(robot, dev, t, payload):
    """(tool (n, 3), rotation vector (n, 3)) of the robot with deviations ``dev`` (float64)."""
    r64 = _f64(robot)
    t = jnp.asarray(t, jnp.float64)
    dev = {k: jnp.asarray(v, jnp.float64) for k, v in dev.items()}
    m = jnp.full(len(t), payload, jnp.float64)
    tool, w = _pose(nominal_of(r64), dev, t, command_lengths(r64, t), m)
    return np.asarray(tool), np.asarray(w)


def test_zero_deviations_are_the_oracle():
    robot = load_robot("platform4")
    t = _targets(robot, 4, 0)
    with jax.enable_x64(True):
        tool, w = _forward(robot, _zero_dev(robot), t, 17.0)
        r64 = _f64(robot)
        plat = r64.platform
        radius = float(np.asarray(robot.pulley_radius_m))

        def one(x, lengths):
            r0, rot0 = commanded_pose(plat, x)
            total, com = mass_properties(plat, jnp.asarray(17.0))
            s = platform_statics(r64.anchors_m, lengths, r64.cable_ea_n, plat.attachments_m,
                                 com, total, radius)  # fmt: skip
            r, rot = equilibrium(r0, rot0, s, pulley=radius > 0, iterations=60)
            return r + rot @ plat.tool_m

        x = jnp.asarray(t)
        want = jax.jit(jax.vmap(one))(x, command_lengths(r64, x))
    assert np.abs(np.asarray(want) - tool).max() < 1e-10
    assert np.abs(w).max() > 0.01  # the platform tilts: an output of the statics


@pytest.mark.slow
def test_derivatives_match_finite_differences():
    robot = load_robot("platform4")
    t = _targets(robot, 2, 1)
    base = Physics.of_config(robot).deviations
    keys = [("attachment_m", (1, 0)), ("tool_m", (2,)), ("com_m", (0,)), ("anchor_m", (2, 2)),
            ("winch_homing_m", (3,)), ("ea_rel", ())]  # fmt: skip
    with jax.enable_x64(True):
        r64 = _f64(robot)
        nom = nominal_of(r64)
        lengths = command_lengths(r64, jnp.asarray(t))
        m = jnp.full(2, 17.0)

        def out(theta):
            dev = {k: jnp.asarray(v, jnp.float64) for k, v in base.items()}
            for j, (k, at) in enumerate(keys):
                dev[k] = dev[k].at[at].add(theta[j])
            tool, w = reached_pose(nom, dev, jnp.asarray(t), lengths, m)
            return jnp.concatenate([tool.reshape(-1), w.reshape(-1)])

        f = jax.jit(out)
        jac = np.asarray(jax.jit(jax.jacfwd(out))(jnp.zeros(len(keys))))
        h = 1e-6
        for j in range(len(keys)):
            e = jnp.zeros(len(keys)).at[j].set(h)
            fd = (np.asarray(f(e)) - np.asarray(f(-e))) / (2 * h)
            scale = np.abs(fd).max() + 1e-3
            assert np.abs(jac[:, j] - fd).max() < 1e-5 * scale, keys[j]


def test_commands_for_inverts_the_platform_forward_map():
    """The command inversion of the identify physics returns the commands of the rows its
    forward map reached: 12 rows at the platform's own orientation, through the forward map's
    posed program of test_rot_spread (the same compiled program; at the own orientation it is
    the map of unposed rows, to float64 rounding)."""
    from cablecal.identify.orientation import orientation_scale_m

    robot = load_robot("cogiro")
    physics = Physics.of_config(robot)  # the true platform's offsets
    n = 12
    t = _targets(robot, n, 2)
    own = np.repeat(np.asarray(robot.platform.command_rotvec_rad, np.float64)[None], n, axis=0)
    with jax.enable_x64(True):
        r64, tj, wj = _f64(robot), jnp.asarray(t), jnp.asarray(own)
        dev = {k: jnp.asarray(v, jnp.float64) for k, v in physics.deviations.items()}
        args = (tj, command_lengths(r64, tj, rotvec_rad=wj), jnp.full(n, 17.0), wj)
        scale = jnp.asarray(orientation_scale_m(robot))
        tool = np.asarray(scaled_pose(nominal_of(r64), dev, *args, scale)).reshape(n, 6)[:, :3]
    assert np.linalg.norm(tool - t, axis=1).mean() > 1e-3  # the robot misses its targets
    cmd = commands_for(physics, tool, np.full(len(t), 17.0))
    assert np.abs(cmd - t).max() < 1e-9  # the command that reached them


def _planted(robot):
    """Platform deviations of a few mm, already in the identification's gauge (the attachment
    offsets' rigid motion projected out), and the rest of the robot nominal."""
    rng = np.random.default_rng(5)
    p = robot.platform
    raw = np.concatenate([rng.normal(0, 1.5e-3, 3 * robot.n_cables), [4e-4, -3e-4, 5e-4]])
    g = gauge_projector(np.asarray(p.attachments_m), np.asarray(p.tool_m)) @ raw
    dev = _zero_dev(robot)
    dev["attachment_m"], dev["tool_m"] = g[:-3].reshape(-1, 3), g[-3:]
    dev["com_m"] = np.array([2e-3, -1e-3, 3e-3])
    return dev


@pytest.mark.slow
def test_identify_recovers_planted_platform_deviations(tmp_path, runner):
    robot = load_robot("platform4")
    dev = _planted(robot)
    t = _targets(robot, N, 3)
    with jax.enable_x64(True):
        tool, _ = _forward(robot, dev, t, 17.0)
    data = tmp_path / "p4.csv"
    write_dataset(data, Dataset(t, tool, np.full(N, 17.0)), make_meta(kind="synthetic"))
    out = tmp_path / "p4_id.toml"
    fix = "anchor,winch_scale,winch_homing,winch_curve,ea,pulley"
    args = ["identify", str(data), "--config", "platform4", "--out", str(out), "--fix", fix]
    res = runner.invoke(app, [*args, "--frame", "none", "--folds", "0", "--loss", "l2", "--json"])
    assert res.exit_code == 0, res.output
    assert out.exists() and out.with_name("p4_id.toml.json").exists()
    rep = json.loads(res.stdout)
    assert any(w.startswith("platform: the attachment points fix") for w in rep["warnings"])
    got = {k: np.asarray(v) for k, v in rep["physics"]["deviations"].items()}
    assert np.abs(got["attachment_m"] - dev["attachment_m"]).max() < 1e-5
    assert np.abs(got["tool_m"] - dev["tool_m"]).max() < 1e-5
    ident = load_robot(out)  # the identified [platform] carries them as its values
    want = np.asarray(robot.platform.attachments_m) + dev["attachment_m"]
    assert np.abs(np.asarray(ident.platform.attachments_m) - want).max() < 1e-5
    assert not np.any(np.asarray(ident.platform.errors.attachment_offset_m))


@pytest.mark.fast
def test_a_platform_group_on_a_point_mass_is_refused(tmp_path, runner):
    robot = load_robot("default")
    t = _targets(robot, 20, 4)
    data = tmp_path / "pm.csv"
    write_dataset(data, Dataset(t, t, np.full(20, 17.0)), make_meta())
    before = sorted(tmp_path.iterdir())
    out = str(tmp_path / "r.toml")
    for extra, flag in (
        (["--fix", "attachment_m"], "--fix"),
        (["--prior", "tool=0.001"], "--prior"),
    ):
        res = runner.invoke(app, ["identify", str(data), "--out", out, *extra])
        assert res.exit_code == 1, res.output
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and flag in lines[0] and "no [platform]" in lines[0], res.stderr
    assert sorted(tmp_path.iterdir()) == before


def _noisy_pose_rows(robot, dev, n, seed):
    """Targets, measured tool points and orientations of the robot with ``dev``, with the
    tracker's noise of the config (position sigma per row, orientation sigma / baseline)."""
    from cablecal.data.orientation import matrix_to_rotvec, rotvec_to_matrix
    from cablecal.identify.orientation import orientation_scale_m

    t = _targets(robot, n, seed)
    with jax.enable_x64(True):
        tool, w = _forward(robot, dev, t, 17.0)
    rng = np.random.default_rng(seed + 100)
    dist = np.linalg.norm(tool - np.asarray(robot.tracker_m), axis=1)
    sigma = float(robot.noise_base_m) + float(robot.noise_per_m) * dist
    tool = tool + sigma[:, None] * rng.normal(size=(n, 3))
    noise = (sigma / orientation_scale_m(robot))[:, None] * rng.normal(size=(n, 3))
    rot = matrix_to_rotvec(rotvec_to_matrix(noise) @ rotvec_to_matrix(w))
    return t, tool, rot


@pytest.mark.slow  # two identifications of CoGiRo (their compiles): ~100 s of CPU on 2 cores
def test_identify_fits_the_measured_orientation(tmp_path, runner):
    """CoGiRo tilts only 2-17 mrad: from positions alone its attachment points are weak
    (from 40 rows a standard error of ~3 mm, against ~0.3 mm with the orientation fitted too).
    Planted attachment offsets of ~2 mm are recovered within 1 mm only with the orientation."""
    robot = load_robot("cogiro")
    p = robot.platform
    rng = np.random.default_rng(11)
    raw = np.concatenate([rng.normal(0, 2e-3, 3 * robot.n_cables), [0.0, 0.0, 0.0]])
    g = gauge_projector(np.asarray(p.attachments_m), np.asarray(p.tool_m)) @ raw
    dev = _zero_dev(robot)
    dev["attachment_m"], dev["tool_m"] = g[:-3].reshape(-1, 3), g[-3:]
    n = 40
    t, tool, rot = _noisy_pose_rows(robot, dev, n, 21)
    fix = "anchor,winch_scale,winch_homing,winch_curve,ea,pulley"
    errs = {}
    for name, r in (("pose", rot), ("position", None)):
        data = tmp_path / f"{name}.csv"
        ds = Dataset(t, tool, np.full(n, 17.0), measured_rot_rad=r)
        write_dataset(data, ds, make_meta(kind="synthetic"))
        out = tmp_path / f"{name}.toml"
        args = ["identify", str(data), "--config", "cogiro", "--out", str(out), "--fix", fix]
        res = runner.invoke(app, [*args, "--frame", "none", "--folds", "2", "--json"])
        assert res.exit_code == 0, res.output
        rep = json.loads(res.stdout)
        got = np.asarray(rep["physics"]["deviations"]["attachment_m"])
        errs[name] = np.linalg.norm(got - dev["attachment_m"], axis=1).max()
        side = json.loads(out.with_name(f"{name}.toml.json").read_text())
        if r is None:
            assert "orientation" not in rep and "rotation_residual_rad" not in side["cv_residuals"]
            continue
        o = rep["orientation"]
        assert any(w.startswith("orientation: the measured orientation is fitted") for w in
                   rep["warnings"])  # fmt: skip
        assert abs(o["scale_m_per_rad"] - 0.7071) < 1e-3 and 0.6 < o["noise_ratio"] < 1.6
        # the physics' orientation leaves the reflectors' noise (~0.1 mrad a component)
        assert o["fit"]["physics"]["mae_rot_mrad"] < 0.25 < o["fit"]["raw"]["mae_rot_mrad"]
        assert o["cv"]["physics"]["mae_rot_mrad"] < 0.3
        assert len(side["cv_residuals"]["rotation_residual_rad"]) == n
    assert errs["pose"] < 1e-3 < errs["position"], errs


def test_the_pose_residual_rows_and_their_scale():
    from cablecal.identify.orientation import _vee_residual, orientation_rows, stack_pose
    from cablecal.identify.rows import Rows
    from cablecal.rotation import exp_rotvec, log_rotation

    # the solver's rows: the positions, then the orientations; the Jacobian's rows likewise
    r = np.arange(4 * 6, dtype=float).reshape(4, 6)  # 3 rows and one of padding
    j = np.arange(4 * 6 * 2, dtype=float).reshape(24, 2)
    r2, j2 = stack_pose(r, j, 3)
    assert r2.shape == (6, 3) and np.array_equal(r2[:3], r[:3, :3])
    assert np.array_equal(r2[3:], r[:3, 3:])
    assert np.array_equal(j2[:9], j.reshape(4, 6, 2)[:3, :3].reshape(9, 2))
    assert np.array_equal(j2[9:], j.reshape(4, 6, 2)[:3, 3:].reshape(9, 2))
    # vee(E - E^T) / 2 is log E to third order in its angle
    a, b = jnp.asarray([[0.01, -0.02, 0.005]]), jnp.asarray([[0.0102, -0.0197, 0.0049]])
    ra, rb = jax.vmap(exp_rotvec)(a), jax.vmap(exp_rotvec)(b)
    exact = log_rotation(jnp.einsum("nij,nkj->nik", ra, rb))
    assert np.abs(np.asarray(_vee_residual(ra, rb) - exact)).max() < 1e-9
    # CoGiRo's reflectors: 0.707 m from their centroid; a point mass has no orientation
    n = 5
    rows = Rows(np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, 17.0), np.zeros((n, 8)),
                np.zeros(n, int), "robot", [], measured_rot_rad=np.zeros((n, 3)))  # fmt: skip
    used, notes = orientation_rows(load_robot("cogiro"), rows, stations=False)
    assert abs(used.orientation_scale_m - 0.5**0.5) < 1e-12 and "fitted too" in notes[0]
    kept, notes = orientation_rows(load_robot("cogiro"), rows, stations=True)
    assert kept.measured_rot_rad is None and "stations" in notes[0]
    kept, notes = orientation_rows(load_robot("default"), rows, stations=False)
    assert kept.orientation_scale_m is None and "point mass" in notes[0]
    # with the orientation measured only a translation of the platform points is a gauge
    p = load_robot("cogiro").platform
    b, t = np.asarray(p.attachments_m), np.asarray(p.tool_m)
    turn = np.cross([0.0, 0.0, 1e-3], np.concatenate([b, t[None]]) - b.mean(axis=0)).ravel()
    shift = np.tile([1e-3, -2e-3, 5e-4], len(b) + 1)
    for rotation, kept_turn in ((True, 0.0), (False, 1.0)):
        proj = gauge_projector(b, t, rotation)
        assert np.abs(proj @ shift).max() < 1e-15
        assert np.abs(proj @ turn - kept_turn * turn).max() < 1e-15
