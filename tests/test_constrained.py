"""Fully-constrained robots: the wrench-feasibility check against a brute-force tension LP
(SciPy's linprog), the tension controller (Pott's improved closed form and the stretch), the
[fully_constrained] config and its refusals, the statics and the MJX settle of IPAnema 3."""

from __future__ import annotations

import copy
import tomllib

import jax
import numpy as np
import pytest

from cablecal.errors import ConfigError
from cablecal.sim.config import load_robot, robot_from_dict
from cablecal.sim.constrained import workspace_margins
from cablecal.sim.wrench import gravity_wrench, structure_matrix, tension_margin

from .conftest import ROOT

IPANEMA = ROOT / "configs" / "ipanema3.toml"


def _cfg() -> dict:
    return tomllib.loads(IPANEMA.read_text())


def _random_poses(robot, n: int, seed: int, grow_m: float = 2.0, tilt_rad: float = 0.1):
    """Tool points in the workspace grown by ``grow_m`` (many infeasible), tilted orientations."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    lo = np.asarray(robot.workspace_lo_m) - grow_m
    hi = np.asarray(robot.workspace_hi_m) + grow_m
    x = rng.uniform(lo, hi, size=(n, 3))
    rot = Rotation.from_rotvec(rng.normal(size=(n, 3)) * tilt_rad).as_matrix()
    return x, rot


def _lp_feasible(a: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    from scipy.optimize import linprog

    m = a.shape[1]
    res = linprog(
        np.zeros(m), A_eq=a, b_eq=f, bounds=list(zip(lo, hi, strict=True)), method="highs"
    )
    return res.status == 0


@pytest.mark.fast
def test_structure_matrix_follows_the_conventions_at_a_tilted_pose():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_rotvec([0.3, -0.2, 0.4]).as_matrix()
    anchors, b, r = rng.normal(size=(8, 3)) * 5, rng.normal(size=(8, 3)) * 0.3, rng.normal(size=3)
    arms = b @ rot.T
    a = structure_matrix(anchors, r + arms, arms)
    for i in range(8):
        u = (anchors[i] - r - rot @ b[i]) / np.linalg.norm(anchors[i] - r - rot @ b[i])
        np.testing.assert_allclose(a[:, i], np.concatenate([u, np.cross(rot @ b[i], u)]))
    with jax.enable_x64(True):
        from cablecal.sim.tension import structure_matrix_jnp

        np.testing.assert_allclose(np.asarray(structure_matrix_jnp(anchors, r + arms, arms)), a)


@pytest.mark.fast
def test_feasibility_agrees_with_a_tension_lp():
    """400 random poses here (10,000 in benchmarks/constrained_bench.py): no pose accepted that
    the LP refuses, none refused that it accepts; the margins of both sides are far from 0."""
    robot = load_robot(IPANEMA)
    x, rot = _random_poses(robot, 400, 1)
    plat, ten = robot.platform, robot.tensions
    margin = workspace_margins(robot.anchors_m, plat, ten, x, 17.0, 0.1, rotation=rot)
    feasible = margin >= 0.0
    assert 0.2 < feasible.mean() < 0.9  # both kinds of poses are tested
    # the LP on the same structure matrices
    from cablecal.sim.constrained import _starts

    b = np.asarray(plat.attachments_m)
    arms = np.einsum("pij,nj->pni", rot, b)
    points = x[:, None, :] + arms
    a = structure_matrix(_starts(np.asarray(robot.anchors_m), points, 0.1), points, arms)
    total = float(plat.mass_kg) + 17.0
    com = float(plat.mass_kg) * np.asarray(plat.com_m) + 17.0 * np.asarray(plat.payload_com_m)
    f = gravity_wrench(np.full(len(x), total), rot @ (com / total))
    lp = np.array(
        [_lp_feasible(a[i], f[i], ten.tension_min_n, ten.tension_max_n) for i in range(len(x))]
    )
    assert np.array_equal(lp, feasible)
    again = tension_margin(a, f, ten.tension_min_n, ten.tension_max_n)
    np.testing.assert_allclose(again, margin, atol=1e-9)


@pytest.mark.fast
def test_margin_is_the_lp_optimum_and_six_cables_have_one_solution():
    """The margin is the max-margin LP's optimum; with 6 cables the tensions are A^-1 f."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(2)
    robot = load_robot(IPANEMA)
    x, rot = _random_poses(robot, 20, 3, grow_m=0.0)
    b = np.asarray(robot.platform.attachments_m)
    for m in (6, 7, 8):
        cols = rng.choice(8, size=m, replace=False) if m < 8 else np.arange(8)
        arms = np.einsum("pij,nj->pni", rot, b[cols])
        points = x[:, None, :] + arms
        a = structure_matrix(np.asarray(robot.anchors_m)[cols][None], points, arms)
        f = gravity_wrench(np.full(len(x), 47.0), np.zeros((len(x), 3)))
        lo, hi = np.full(m, 50.0), np.full(m, 4000.0)
        margin = tension_margin(a, f, lo, hi)
        for i in range(len(x)):
            c = np.zeros(m + 1)
            c[-1] = -1.0
            ub = np.block([[-np.eye(m), np.ones((m, 1))], [np.eye(m), np.ones((m, 1))]])
            res = linprog(
                c,
                A_ub=ub,
                b_ub=np.r_[-lo, hi],
                A_eq=np.c_[a[i], np.zeros(6)],
                b_eq=f[i],
                bounds=[(None, None)] * (m + 1),
                method="highs",
            )
            assert abs(-res.fun - margin[i]) < 1e-6 * 4000.0
        if m == 6:
            t = np.linalg.solve(a, f[..., None])[..., 0]
            np.testing.assert_allclose(margin, np.minimum(t - 50.0, 4000.0 - t).min(axis=1))


@pytest.mark.fast
def test_qp_distribution_holds_the_workspace_within_the_limits():
    """On the workspace's grid (each payload), the controller's tensions (the QP) balance the
    wrench and stay within the limits, also where Pott's improved closed form does not."""
    from cablecal.sim.tension import controller_tensions
    from cablecal.sim.wrench import grid_poses

    robot = load_robot(IPANEMA)
    grid = grid_poses(np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m), 5)
    with jax.enable_x64(True):
        for payload in robot.payloads_kg:
            ten = robot.tensions.replace(payload_kg=np.float64(payload))
            t, ok = controller_tensions(robot.platform, ten, grid, np.asarray(robot.anchors_m))
            _, ok_cf = controller_tensions(
                robot.platform, ten.replace(method="improved-closed-form"), grid, robot.anchors_m
            )
            assert bool(np.all(ok)), payload
            assert np.all(np.asarray(ok) | ~np.asarray(ok_cf))
            t = np.asarray(t)
            assert t.min() >= 100.0 - 1e-6 and t.max() <= 3000.0 + 1e-6
            b = np.asarray(robot.platform.attachments_m)
            a = structure_matrix(
                np.asarray(robot.anchors_m),
                grid[:, None] + b,
                np.broadcast_to(b, (len(grid), 8, 3)),
            )
            total = 30.0 + payload
            com = payload * np.asarray(robot.platform.payload_com_m) / total
            f = gravity_wrench(np.full(len(grid), total), np.broadcast_to(com, (len(grid), 3)))
            np.testing.assert_allclose(np.einsum("pij,pj->pi", a, t), f, atol=1e-6)


@pytest.mark.fast
def test_nominal_robot_on_the_tension_commands_rests_at_the_commanded_pose():
    """The nominal robot (no errors) holding the tension controller's lengths sits at the
    commanded pose (the float64 oracle with the pulley law), each cable at its distribution's
    tension: the stretch is the one the distribution asked for."""
    from cablecal.sim.platform import commanded_pose, mass_properties
    from cablecal.sim.platform_oracle import equilibrium, platform_statics
    from cablecal.sim.robot import command_lengths, pulley_geometry
    from cablecal.sim.tension import controller_tensions

    robot = load_robot(IPANEMA)
    x = np.array([[0.0, 0.0, 1.2], [3.5, -2.5, 0.6], [-3.8, 2.8, 1.9]])
    with jax.enable_x64(True):
        plat = jax.tree_util.tree_map(lambda v: np.array(v, np.float64), robot.platform)
        rest = np.asarray(command_lengths(robot, x))
        for i in range(len(x)):
            r0, rot0 = commanded_pose(plat, x[i])
            total, com = mass_properties(plat, 17.0)
            s = platform_statics(
                robot.anchors_m, rest[i], robot.cable_ea_n, plat.attachments_m, com, total, 0.1
            )
            r, rot = equilibrium(r0, rot0, s, pulley=True, iterations=60)
            assert np.abs(np.asarray(r) - x[i]).max() < 1e-9
            assert np.abs(np.asarray(rot) - np.eye(3)).max() < 1e-9
        pts = x[:, None, :] + np.asarray(plat.attachments_m)
        length, exit_m = pulley_geometry(robot.anchors_m, pts, 0.1)
        t, _ = controller_tensions(plat, robot.tensions, x, exit_m)
        held = 1.2e5 / rest * (np.asarray(length) - rest)
        np.testing.assert_allclose(held, np.asarray(t), rtol=1e-9)


@pytest.mark.fast
def test_tension_commands_at_a_commanded_orientation():
    """``command_lengths(..., rotvec_rad=)``: the nominal IPAnema 3 holding the tension
    controller's lengths for a tilted command rests at that pose; on a robot with the straight
    controller it is the platform IK at that orientation (what a posed command sends)."""
    from cablecal.rotation import exp_rotvec
    from cablecal.sim.platform import mass_properties
    from cablecal.sim.platform_oracle import equilibrium, platform_statics
    from cablecal.sim.robot import command_lengths, ik

    robot = load_robot(IPANEMA)
    x = np.array([[1.0, 0.5, 1.2], [-2.0, -1.0, 0.8]])
    w = np.array([[0.05, -0.03, 0.02], [-0.02, 0.04, -0.06]])
    with jax.enable_x64(True):
        plat = jax.tree_util.tree_map(lambda v: np.array(v, np.float64), robot.platform)
        rest = np.asarray(command_lengths(robot, x, rotvec_rad=w))
        for i in range(len(x)):
            rot_cmd = np.asarray(exp_rotvec(w[i]))
            total, com = mass_properties(plat, 17.0)
            s = platform_statics(
                robot.anchors_m, rest[i], robot.cable_ea_n, plat.attachments_m, com, total, 0.1
            )
            r, rot = equilibrium(x[i], np.eye(3), s, pulley=True, iterations=60)
            assert np.abs(np.asarray(r) - x[i]).max() < 1e-9
            assert np.abs(np.asarray(rot) - rot_cmd).max() < 1e-9
        cogiro = load_robot("cogiro")
        np.testing.assert_array_equal(
            np.asarray(command_lengths(cogiro, x, rotvec_rad=w)),
            np.asarray(ik(cogiro, x, pulley=cogiro.controller_pulley, rotvec_rad=w)),
        )


@pytest.mark.fast
def test_point_mass_and_suspended_configs_keep_their_canonical_form(default_config):
    """An explicit ``controller.lengths = "straight"`` is the default: the canonical form (and
    the hash that model directories record) is what it was; the old anchor checks still run."""
    cfg = tomllib.loads(default_config.read_text())
    plain = robot_from_dict(copy.deepcopy(cfg))
    cfg["controller"]["lengths"] = "straight"
    assert robot_from_dict(cfg).config_hash == plain.config_hash
    assert plain.tensions is None and '"lengths"' not in plain.config_json
    cfg["frame"]["anchors_m"][0][2] = -1.0
    with pytest.raises(ConfigError, match="above the workspace top"):
        robot_from_dict(cfg)
    cfg["controller"]["lengths"] = "tension"
    cfg["frame"]["anchors_m"][0][2] = 3.0
    with pytest.raises(ConfigError, match="'controller.lengths'.*fully_constrained"):
        robot_from_dict(cfg)


@pytest.mark.fast
def test_ipanema_loads_with_anchors_below_the_workspace():
    robot = load_robot("ipanema3")
    assert robot.n_cables == 8 and robot.tensions.lengths == "tension"
    assert np.asarray(robot.anchors_m)[:, 2].min() < np.asarray(robot.workspace_lo_m)[2]
    assert '"lengths": "tension"' in robot.config_json
    assert load_robot(IPANEMA).config_hash == robot.config_hash


@pytest.mark.fast
@pytest.mark.parametrize(
    "edit, pattern",
    [
        (
            lambda c: c["fully_constrained"].update(tension_max_n=150.0),
            r"key 'fully_constrained.tension_max_n': no pose of the workspace holds .* pose \[",
        ),
        (
            lambda c: c["workspace"].update(lo_m=[-5.0, -5.0, 0.3]),
            r"keys 'workspace.lo_m'/'workspace.hi_m': the workspace corner "
            r"\[-5, -5, 0.3\] m is not ",
        ),
        (
            lambda c: (
                c["frame"].update(anchors_m=c["frame"]["anchors_m"][:5]),
                c["platform"].update(attachments_m=c["platform"]["attachments_m"][:5]),
            ),
            r"key 'frame.anchors_m': a fully-constrained layout needs at least 6 cables",
        ),
        (
            lambda c: c["fully_constrained"].update(tension_min_n=[100.0] * 7),
            r"key 'fully_constrained.tension_min_n' must be one number or one per cable",
        ),
        (
            lambda c: c["fully_constrained"].update(tension_method="lp"),
            r"key 'fully_constrained.tension_method' must be one of",
        ),
        (lambda c: c.pop("platform"), r"section 'fully_constrained' needs a \[platform\]"),
    ],
)
def test_bad_fully_constrained_configs_name_the_key(edit, pattern):
    cfg = _cfg()
    if "anchors" in pattern or "6 cables" in pattern:
        cfg.pop("errors")
        cfg["platform"] = {k: v for k, v in cfg["platform"].items() if k != "attachment_offset_m"}
    edit(cfg)
    with pytest.raises(ConfigError, match=pattern):
        robot_from_dict(cfg, source="ipa.toml")


@pytest.mark.fast
def test_simulate_refuses_an_infeasible_workspace_in_one_line(runner, tmp_path):
    from cablecal.cli import app

    cfg = IPANEMA.read_text().replace("hi_m = [5.0, 3.0, 2.0]", "hi_m = [5.0, 3.0, 3.1]")
    bad = tmp_path / "bad.toml"
    bad.write_text(cfg)
    out = tmp_path / "out"
    res = runner.invoke(
        app, ["simulate", "--config", str(bad), "--samples", "4", "--out", str(out)]
    )
    assert res.exit_code != 0
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "workspace.hi_m" in lines[0] and "corner [" in lines[0], res.output
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
def test_settle_agrees_with_the_oracle_and_no_cable_goes_slack():
    """IPAnema 3 through `reach` (true robot: anchor, winch and platform errors; the tension
    controller's lengths): the MJX settle within 10 um / 10 urad of the float64 oracle of the
    same worlds, and no cable slack at rest (33 kg: the controller's distribution holds 17)."""
    from cablecal.rotation import exp_rotvec, log_rotation
    from cablecal.sim.platform_reach import platform_oracle_reach
    from cablecal.sim.settle import reach
    from cablecal.sim.wrench import grid_poses

    robot = load_robot("ipanema3")
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    x = np.concatenate(
        [grid_poses(lo, hi, 2), lo + (hi - lo) * np.random.default_rng(0).uniform(size=(4, 3))]
    )
    for payload in (33.0,):
        res = reach(robot, x, payload, seed=3, noise=False, max_chunk=16)
        assert res.settled.all()
        tool, w = platform_oracle_reach(robot, x, payload, seed=3)
        with jax.enable_x64(True):
            drot = log_rotation(exp_rotvec(res.rotation_rad) @ np.swapaxes(exp_rotvec(w), -1, -2))
            tension = _rest_tensions(robot, x, payload, tool, w)
        assert 1e6 * np.linalg.norm(res.measured_m - tool, axis=1).max() < 10.0
        assert 1e6 * np.linalg.norm(np.asarray(drot), axis=1).max() < 10.0
        assert tension.min() > 0.0, tension.min()


def _rest_tensions(robot, x, payload, tool, w):
    """(N, n) cable tensions (N) of the same worlds at the oracle's rest poses."""
    from cablecal.rotation import exp_rotvec
    from cablecal.sim.robot import pulley_geometry
    from cablecal.sim.statics import payload_key
    from cablecal.sim.worlds import oracle_worlds

    with jax.enable_x64(False):
        _, world, rest, _ = oracle_worlds(robot, x, payload, payload_key(3, payload), True)
        anchors, rest, ea = (np.asarray(v, np.float64) for v in (world.anchors_m, rest, world.ea_n))
    plat = robot.platform.true()
    rot = np.asarray(exp_rotvec(np.asarray(w)))
    r = tool - rot @ np.asarray(plat.tool_m, np.float64)
    pts = r[:, None, :] + np.einsum("pij,nj->pni", rot, np.asarray(plat.attachments_m, np.float64))
    length = np.asarray(pulley_geometry(anchors, pts, 0.1)[0])
    return ea[:, None] / rest * (length - rest)


@pytest.mark.slow  # 52 s (its settle compiles): the platform simulate and tension tests stay
def test_simulate_writes_an_ipanema_dataset(runner, tmp_path):
    import json

    from cablecal.cli import app
    from cablecal.data.dataset import read_dataset

    args = ["simulate", "--config", "ipanema3", "--payload", "17", "--samples", "8", "--seed", "1"]
    res = runner.invoke(app, [*args, "--out", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.output
    row = json.loads(res.output)["datasets"][0]
    assert row["samples"] == 8 and row["settle_failures"] == 0
    ds = read_dataset(tmp_path / "sim_17kg.csv")
    assert ds.measured_rot_rad is not None and ds.measured_rot_rad.shape == (8, 3)
    # the calibration errors the controller does not know: millimetres, a few mrad
    assert 0.5 < row["mean_error_mm"] < 50.0
