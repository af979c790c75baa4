"""The orientation error model: fit, evaluate, export (CSV / JSON / C) and verify on a platform
robot, and the refusals (a position-only table format, data without a commanded orientation)."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, read_dataset
from cablecal.deploy.table import (
    Table,
    grid_targets,
    interpolate_rotation,
    read_table,
    write_table,
)
from cablecal.errors import InputError
from cablecal.models.orientation import (
    CORRECTION_COLUMNS,
    compose_rotvecs,
    orientation_errors_rad,
    residual_rad,
)

from .c_consumer import run_c_consumer


def _rot_table(four: bool = False) -> Table:
    lo, hi, shape = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.0]), (3, 3, 2)
    t = grid_targets(lo, hi, shape)
    kg = np.array([5.0, 20.0]) if four else None
    t = np.tile(t, (2, 1)) if four else t
    n = len(t)
    rot = 1e-3 * np.stack([np.sin(t[:, 0]), t[:, 1] * t[:, 2], np.arange(n) / n], axis=1)
    return Table(lo, hi, shape, t, t + 1e-3, np.ones((n, 8)), np.zeros(n, bool), {}, kg, None, rot)


@pytest.mark.fast
def test_errors_compose_as_the_conventions_say():
    rng = np.random.default_rng(0)
    w, cmd = rng.normal(0, 0.3, (5, 3)), rng.normal(0, 0.3, (5, 3))
    meas = compose_rotvecs(w, cmd)  # R_meas = exp(w) R_cmd
    ds = Dataset(np.zeros((5, 3)), np.zeros((5, 3)), measured_rot_rad=meas, target_rot_rad=cmd)
    np.testing.assert_allclose(orientation_errors_rad(ds), w, atol=1e-12)
    np.testing.assert_allclose(residual_rad(w, w), 0.0, atol=1e-12)
    w, small = 5e-3 * rng.normal(size=(5, 3)), 1e-4 * rng.normal(size=(5, 3))
    np.testing.assert_allclose(residual_rad(w + small, w), small, atol=1e-6)  # few mrad: w - w


@pytest.mark.fast
def test_measured_orientation_without_a_commanded_one_is_refused():
    ds = Dataset(np.zeros((2, 3)), np.zeros((2, 3)), measured_rot_rad=np.zeros((2, 3)))
    ds = dataclasses.replace(ds, source="real.csv")
    with pytest.raises(InputError, match=r"^real\.csv: .*'target_rx,target_ry,target_rz'"):
        orientation_errors_rad(ds)


@pytest.mark.fast
def test_fit_refuses_orientations_without_a_commanded_one(runner, tmp_path):
    """An imported file with measured_r* and neither target_r* nor a robot's sidecar: one line
    naming the missing columns, no model written."""
    head = "target_x,target_y,target_z,measured_x,measured_y,measured_z"
    rows = [f"{i * 0.1},0,1,{i * 0.1},0.001,1.002,0.001,0,0.002" for i in range(12)]
    (tmp_path / "r.csv").write_text(
        f"{head},measured_rx,measured_ry,measured_rz\n" + "\n".join(rows) + "\n"
    )
    res = runner.invoke(app, ["fit", str(tmp_path / "r.csv"), "--out", str(tmp_path / "m")])
    assert res.exit_code != 0 and not (tmp_path / "m").exists()
    assert "'target_rx,target_ry,target_rz'" in res.output
    assert len(res.output.strip().splitlines()) == 1


@pytest.mark.slow
def test_posed_reach_at_the_robots_own_orientation_is_reach():
    """The per-row commanded orientation leaves the worlds as ``reach`` settles them."""
    from cablecal.sim.config import load_robot
    from cablecal.sim.platform_reach import posed_reach
    from cablecal.sim.settle import reach

    robot = load_robot("platform4")
    rng = np.random.default_rng(3)
    cmd = rng.uniform(robot.workspace_lo_m, robot.workspace_hi_m, (6, 3))
    w = np.tile(np.asarray(robot.platform.command_rotvec_rad, float), (6, 1))
    ref = reach(robot, cmd, 17.0, seed=4, noise=True)
    tool, rot, ok = posed_reach(robot, cmd, w, 17.0, seed=4, noise=True)
    np.testing.assert_allclose(tool, ref.measured_m, atol=1e-9)
    np.testing.assert_allclose(rot, ref.rotation_rad, atol=1e-9)
    assert ok.all() and np.asarray(ref.settled).all()


@pytest.mark.fast
@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_a_table_with_orientation_columns_reads_back_as_format_2(tmp_path, fmt):
    t = _rot_table()
    path = write_table(t, tmp_path / f"t.{fmt}", fmt)
    back = read_table(path)
    np.testing.assert_allclose(back.rotation_rad, t.rotation_rad, atol=1e-12)
    np.testing.assert_allclose(back.cables_m, t.cables_m)
    doc = json.loads((tmp_path / "t.csv.json" if fmt == "csv" else path).read_text())
    assert doc["format_version"] == 2 and doc["columns"][-3:] == list(CORRECTION_COLUMNS)
    pts = np.random.default_rng(1).uniform(-1, 1, (7, 3)) * [1, 1, 0.5] + [0, 0, 0.5]
    np.testing.assert_allclose(interpolate_rotation(back, pts), interpolate_rotation(t, pts))
    plain = write_table(dataclasses.replace(t, rotation_rad=None), tmp_path / "p.json", "json")
    assert json.loads(plain.read_text())["format_version"] == 1
    with pytest.raises(InputError, match="no orientation columns"):
        interpolate_rotation(read_table(plain), pts)


@pytest.mark.fast
@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize("four", [False, True], ids=["3d", "4d"])
def test_the_c_consumer_reads_the_orientation_columns(tmp_path, four):
    t = _rot_table(four)
    rng = np.random.default_rng(2)
    pts = rng.uniform([-1.2, -1.2, -0.1], [1.2, 1.2, 1.1], (20, 3))
    kg = rng.uniform(2.0, 24.0, 20)
    call = (  # a controller reads both: the command and the orientation correction
        "cablecal_command4(pts[i], kg[i], c); cablecal_rotation4(pts[i], kg[i], w);"
        if four
        else "cablecal_command(pts[i], c); cablecal_rotation(pts[i], w);"
    )
    c_vals = run_c_consumer(tmp_path, t, pts, kg, call, "w", "%.9e")
    at = (kg.astype(np.float32).astype(float),) if four else ()
    np.testing.assert_allclose(c_vals, interpolate_rotation(t, pts, *at), atol=2e-9)


@pytest.fixture(scope="module")
def cogiro(tmp_path_factory):
    """A small cogiro training set, a test set and the model fitted on it (via the CLI)."""
    from typer.testing import CliRunner

    runner, d = CliRunner(), tmp_path_factory.mktemp("cogiro")
    for prefix, n, seed in (("train", 60, 1), ("test", 24, 2)):
        args = ["simulate", "--config", "cogiro", "--payload", "20", "--samples", str(n)]
        res = runner.invoke(app, [*args, "--seed", str(seed), "--out", str(d), "--prefix", prefix])
        assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["fit", str(d / "train_20kg.csv"), "--out", str(d / "m"), "--json"])
    assert res.exit_code == 0, res.output
    return d, json.loads(res.output)


@pytest.mark.slow  # 79 s (a cogiro simulate and fit); RESULTS "Test suite" lists what stays
def test_fit_and_evaluate_report_the_orientation(cogiro, runner):
    d, fit = cogiro
    assert (d / "m" / "orientation.msgpack").is_file()
    val = fit["orientation"]["metrics"]["val"]
    assert val["model_mae_mrad"] < 0.25 * val["raw_mae_mrad"]
    res = runner.invoke(app, ["evaluate", str(d / "m"), str(d / "test_20kg.csv"), "--json"])
    assert res.exit_code == 0, res.output
    ev = json.loads(res.output)
    # 60 rows, tracker noise of ~0.1 mrad per axis on the test rows: well below raw and linear
    assert ev["model"]["mae_rot_mrad"] < 0.5 < ev["raw"]["mae_rot_mrad"]
    assert ev["model"]["mae_rot_mrad"] < ev["linear"]["mae_rot_mrad"]
    assert {"mae_rot_x_mrad", "mae_rot_y_mrad", "mae_rot_z_mrad"} <= set(ev["linear"])
    # a test file without orientation columns: the position figures and a note
    ds = read_dataset(d / "test_20kg.csv")
    plain = d / "plain.csv"
    plain.write_text(
        "target_x,target_y,target_z,measured_x,measured_y,measured_z\n"
        + "\n".join(
            ",".join(f"{v:.9g}" for v in r) for r in np.hstack([ds.target_m, ds.measured_m])
        )
        + "\n"
    )
    res = runner.invoke(app, ["evaluate", str(d / "m"), str(plain), "--json"])
    assert res.exit_code == 0, res.output
    ev2 = json.loads(res.stdout)
    assert "mae_rot_mrad" not in ev2["model"]
    assert ev2["model"]["mae_mm"] == pytest.approx(ev["model"]["mae_mm"], rel=1e-4)
    assert any("measured_rx,measured_ry,measured_rz" in w for w in ev2["warnings"])


@pytest.mark.slow
def test_export_and_verify_close_the_loop_on_the_orientation(cogiro, runner, tmp_path):
    d, _ = cogiro
    out = tmp_path / "t.csv"
    args = ["export", str(d / "m"), "--config", "cogiro", "--out", str(out), "--grid", "9,9,5"]
    res = runner.invoke(app, [*args, "--table-format", "1"])
    assert res.exit_code != 0 and not out.exists()
    assert "--table-format:" in res.output and "correction_rx" in res.output
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["table_format_version"] == 2
    assert read_table(out).rotation_rad is not None
    args = ["verify", str(out), "--config", "cogiro", "--payload", "20", "--model", str(d / "m")]
    res = runner.invoke(app, [*args, "--samples", "16", "--json"])
    assert res.exit_code == 0, res.output
    v = json.loads(res.stdout)
    assert v["orientation_commanded"] and v["orientation_reference"] == "commanded"
    for m in ("table", "model"):  # the commanded exp(-w) R_cmd removes most of the error
        assert v[m]["mae_rot_mrad"] < 0.25 * v["uncompensated"]["mae_rot_mrad"]
    # the report shows export's recorded check of such a table (its commands were solved with
    # the orientation command, which the report cannot redo without the robot config)
    page = tmp_path / "r.html"
    res = runner.invoke(app, ["report", str(d / "m"), "--table", str(out), "--out", str(page)])
    assert res.exit_code == 0, res.output
    data = re.search(r'<script type="application/json" id="report-data">(.*?)</script>',
                     page.read_text(), re.S)  # fmt: skip
    table = json.loads(data.group(1).replace("<\\/", "</"))["table"]
    assert "interpolation" not in table and "orientation columns" in table["note"]
    assert "interp_max_mm" not in table["recorded"] and "within_tolerance" not in table  # CSV


def test_the_orientation_prior_travels_in_model_json():
    from cablecal.models.orientprior import OrientationPrior, is_orientation_prior
    from cablecal.models.physics import Physics
    from cablecal.models.prior import PhysicsPrior
    from cablecal.sim.config import load_robot

    prior = OrientationPrior(PhysicsPrior.identified(Physics.of_config(load_robot("cogiro"))))
    d = json.loads(json.dumps(prior.to_dict()))
    assert is_orientation_prior(d) and not is_orientation_prior(prior.prior.to_dict())
    back = OrientationPrior.from_dict(d)
    assert back.prior.use_frame and back.prior.physics.robot.platform is not None
    dev = back.prior.physics.deviations
    want = prior.prior.physics.deviations
    assert all(np.array_equal(np.asarray(dev[k]), np.asarray(want[k])) for k in want)


@pytest.mark.slow
def test_fit_physics_puts_the_orientation_model_on_the_physics(cogiro, runner, tmp_path):
    """identify + fit --physics from 30 rows: the orientation model stands on the physics'
    orientation (model.json), loads, evaluates at or below the 60-row model from scratch, and
    exports and verifies."""
    from cablecal.models.modeldir import load_compensator
    from cablecal.models.orientprior import OrientationPrior

    d, _ = cogiro
    train, robot = str(d / "train_20kg.csv"), str(tmp_path / "r.toml")
    res = runner.invoke(app, ["identify", train, "--config", "cogiro", "--samples", "30",
                              "--frame", "none", "--folds", "2", "--out", robot])  # fmt: skip
    assert res.exit_code == 0, res.output
    m = str(tmp_path / "mp")
    res = runner.invoke(app, ["fit", train, "--samples", "30", "--physics", robot, "--out", m,
                              "--json"])  # fmt: skip
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "mp" / "model.json").read_text())["orientation"]
    assert meta["cv"]["prior_gate"] is not None
    comp = load_compensator(m)
    on_prior = meta.get("physics") is not None
    assert isinstance(comp.rotation.prior, OrientationPrior) == on_prior
    ev = {}
    for name in ("m", "mp"):
        res = runner.invoke(app, ["evaluate", str(d / name if name == "m" else m),
                                  str(d / "test_20kg.csv"), "--json"])  # fmt: skip
        assert res.exit_code == 0, res.output
        ev[name] = json.loads(res.stdout)["model"]["mae_rot_mrad"]
    assert ev["mp"] < 1.05 * ev["m"], ev
    out = tmp_path / "t.csv"
    res = runner.invoke(app, ["export", m, "--config", "cogiro", "--out", str(out), "--grid",
                              "5,5,3"])  # fmt: skip
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["verify", str(out), "--config", "cogiro", "--payload", "20",
                              "--model", m, "--samples", "8", "--json"])  # fmt: skip
    assert res.exit_code == 0, res.output
