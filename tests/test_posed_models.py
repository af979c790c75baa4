"""Error models of the commanded orientation: rows of a platform robot commanded at orientations
of their own give models whose inputs include each row's commanded orientation (6 inputs, 7 with
the payload); rows at one orientation keep the models of before; a model of positions only
refuses such rows in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.errors import InputError
from cablecal.learn.fit import train_model
from cablecal.learn.options import FitOptions
from cablecal.models.inputs import inputs_of
from cablecal.models.linear import fit_linear
from cablecal.models.modeldir import load_compensator

FIX = Path(__file__).resolve().parent / "fixtures" / "models_0_1_0"
SMALL = {"hidden": (16, 16), "ensemble": 1, "epochs": 150, "folds": 2, "l2": 1e-4}
FLAGS = ["--ensemble", "1", "--hidden", "16,16", "--folds", "2", "--l2", "1e-4"]


def _field(p, rot):
    """An error field (m) of the position and the commanded orientation: mm-sized, smooth."""
    e = 1e-3 * np.stack([np.sin(2 * p[:, 0]), np.cos(p[:, 1]), 0.5 * p[:, 2]], axis=1)
    return e + 0.02 * np.stack([rot[:, 1], -rot[:, 0], rot[:, 2] + rot[:, 0]], axis=1)


def _rows(n, seed, spread_rad=0.2, *, orientation=True):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1.0, 1.0, (n, 3))
    rot = rng.uniform(-spread_rad, spread_rad, (n, 3))
    e = _field(p, rot)
    w = 0.1 * rot[:, ::-1] * 1e-2  # a small orientation error (rad) that follows the command
    return Dataset(
        p + e,
        p,
        np.full(n, 17.0),
        target_rot_rad=rot if orientation else None,
        measured_rot_rad=rot + w if orientation else None,
    )


def test_inputs_put_the_orientation_after_the_position_and_the_payload_last():
    p, rot = np.zeros((2, 3)), np.ones((2, 3))
    assert inputs_of(6, p, rot_rad=rot).shape == (2, 6)
    x = inputs_of(7, p, 17.0, rot)
    assert x.shape == (2, 7) and np.all(x[:, 3:6] == 1.0) and np.all(x[:, 6] == 17.0)
    assert np.array_equal(inputs_of(3, p, 17.0, rot), p)  # a model of positions ignores both
    with pytest.raises(InputError) as exc:
        inputs_of(6, p)
    assert exc.value.param == "rot_rad"


def test_the_linear_baseline_is_affine_in_the_orientation():
    rng = np.random.default_rng(0)
    p, rot = rng.normal(size=(50, 3)), rng.normal(size=(50, 3)) * 0.1
    e = p @ rng.normal(size=(3, 3)) * 1e-3 + rot @ rng.normal(size=(3, 3)) * 1e-2 + 1e-3
    lin = fit_linear(np.concatenate([p, rot], axis=1), e)
    assert lin.n_in == 6
    assert np.abs(lin.error_m(p, rot_rad=rot) - e).max() < 1e-9


@pytest.mark.slow  # two cold fits: ~40 CPU-s of compilation (one program set per input count)
def test_a_network_of_the_orientation_fits_what_a_network_of_positions_cannot():
    """The same rows and field: the 6-input network leaves under a third of the 3-input one's
    test error (the orientation's share of the field is what the level model cannot see)."""
    train, test = _rows(200, 0), _rows(200, 1)
    o = FitOptions(**SMALL)
    posed = train_model(train, options=o).compensator()
    level = train_model(_rows(200, 0, orientation=False), options=o).compensator()
    assert posed.reads_orientation and posed.network.n_in == 6 and not level.reads_orientation
    mae_posed = np.abs(test.error_m - posed.error_m(test.measured_m, rot_rad=test.target_rot_rad))
    mae_level = np.abs(test.error_m - level.error_m(test.measured_m))
    assert mae_posed.mean() < 0.33 * mae_level.mean(), (mae_posed.mean(), mae_level.mean())


def _write(tmp_path, name, ds):
    return write_dataset(tmp_path / name, ds, make_meta(kind="synthetic"))


@pytest.mark.slow  # a cold fit of both models (position, orientation): ~40 CPU-s of compiling
def test_fit_and_evaluate_take_rows_at_orientations_of_their_own(tmp_path, runner):
    data = _write(tmp_path, "posed.csv", _rows(60, 0))
    args = ["fit", str(data), "--out", str(tmp_path / "m"), *FLAGS, "--epochs", "40", "--json"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["architecture"]["n_in"] == 6 and meta["orientation"]["architecture"]["n_in"] == 6
    assert meta["inputs"][3:] == ["rx_rad", "ry_rad", "rz_rad"] and len(meta["linear"]["A"]) == 6
    assert meta["default_rot_rad"] == [0.0, 0.0, 0.0]
    res = runner.invoke(app, ["evaluate", str(tmp_path / "m"), str(data), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    for name in ("raw", "linear", "model"):
        assert {"mae_mm", "mae_rot_mrad"} <= set(out[name]), out[name]
    assert out["model"]["mae_mm"] < out["raw"]["mae_mm"]


def test_a_model_of_positions_refuses_rows_at_orientations_of_their_own(tmp_path, runner):
    """A level-row model (the 0.1.0 fixture: old model directories still load) on spread rows
    (evaluate), and a warm start from it on them (fit, curve): one line each, nothing written."""
    level = FIX / "plain"
    comp = load_compensator(level)
    p = np.zeros((2, 3)) + [0.5, 0.5, 1.0]
    assert not comp.reads_orientation and comp.default_rot_rad is None
    assert np.array_equal(comp.error_m(p, rot_rad=np.ones(3)), comp.error_m(p))
    posed = _write(tmp_path, "posed.csv", _rows(40, 1))
    before = sorted(tmp_path.iterdir())
    for args, words in (
        (["evaluate", str(level), str(posed), "--plot", str(tmp_path / "p.png")],
         "reads positions only"),
        (["fit", str(posed), "--init", str(level), "--out", str(tmp_path / "w")],
         "warm start keeps its source's inputs"),
        (["curve", str(posed), "--test", str(posed), "--init", str(level),
          "--sizes", "20", "--seeds", "1", "--out", str(tmp_path / "c.json")],
         "warm start keeps its source's inputs"),
    ):  # fmt: skip
        res = runner.invoke(app, args)
        assert res.exit_code != 0, res.output
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and words in lines[0], lines
    assert sorted(tmp_path.iterdir()) == before


def test_orientation_mrad_is_refused_for_a_model_of_positions(tmp_path, runner):
    """export --orientation-mrad of a point-mass (positions-only) model: one line, no table."""
    out = tmp_path / "t.json"
    res = runner.invoke(app, ["export", str(FIX / "plain"), "--out", str(out),
                              "--grid", "2,2,2", "--orientation-mrad", "100,0,0"])  # fmt: skip
    assert res.exit_code != 0, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "orientation-mrad" in lines[0] and "positions only" in lines[0]
    assert not out.exists() and not list(tmp_path.iterdir())


def test_a_table_is_written_at_one_commanded_orientation():
    """The orientation a table of a model of the orientation is written at: the given one (mrad
    -> rad), else the model's default; the robot commanded at it."""
    from types import SimpleNamespace

    from cablecal.deploy.posecmd import at_orientation, table_rot_rad
    from cablecal.sim.config import load_robot

    robot = load_robot("cogiro")
    model = SimpleNamespace(reads_orientation=True, default_rot_rad=np.array([0.0, 0.01, 0.0]))
    assert np.allclose(table_rot_rad(model, robot, None), [0.0, 0.01, 0.0])
    w = table_rot_rad(model, robot, [100.0, 0.0, -50.0])
    assert np.allclose(w, [0.1, 0.0, -0.05])
    assert np.allclose(at_orientation(robot, w).platform.command_rotvec_rad, w)
    with pytest.raises(InputError) as exc:
        table_rot_rad(model, robot, [1.0, 2.0])
    assert exc.value.param == "orientation_mrad"
    with pytest.raises(InputError) as exc:
        table_rot_rad(model, load_robot("default"), None)  # a point-mass robot config
    assert exc.value.param == "config"
    assert table_rot_rad(SimpleNamespace(reads_orientation=False), robot, None) is None


@pytest.mark.slow  # a cold fit (~20 CPU-s of compiling) and three small exports on CoGiRo
def test_export_writes_a_model_of_the_orientation_at_one_orientation(tmp_path, runner):
    """The table's JSON, C header and CSV sidecar record the orientation it was written at;
    the model's commands at 100 mrad differ from those at the platform's own."""
    from cablecal.deploy.table import read_table
    from cablecal.sim.config import load_robot

    robot = load_robot("cogiro")
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    ds = _rows(60, 0)
    mid, half = (lo + hi) / 2, (hi - lo) / 4
    ds = Dataset(ds.target_m * half + mid, ds.measured_m * half + mid, ds.payload_kg,
                 target_rot_rad=ds.target_rot_rad)  # fmt: skip
    data = _write(tmp_path, "posed.csv", ds)
    res = runner.invoke(app, ["fit", str(data), "--out", str(tmp_path / "m"), *FLAGS,
                              "--epochs", "30"])  # fmt: skip
    assert res.exit_code == 0, res.output
    tables = {}
    off = ["100,0,0"]
    for name, fmt, at in (("own.json", "json", []), ("off.json", "json", off),
                          ("off.h", "c", off), ("off.csv", "csv", off)):  # fmt: skip
        args = ["export", str(tmp_path / "m"), "--config", "cogiro", "--grid", "3,3,2",
                "--out", str(tmp_path / name), "--format", fmt, "--json"]  # fmt: skip
        res = runner.invoke(app, args + (["--orientation-mrad", *at] if at else []))
        assert res.exit_code == 0, res.output
        tables[name] = json.loads(res.stdout)
    assert tables["own.json"]["command_rotvec_rad"] == [0.0, 0.0, 0.0]
    assert tables["off.json"]["command_rotvec_rad"] == pytest.approx([0.1, 0.0, 0.0])
    assert "command_rotvec_rad" in (tmp_path / "off.h").read_text()
    own, off = read_table(tmp_path / "own.json"), read_table(tmp_path / "off.json")
    assert off.meta["command_rotvec_rad"] == pytest.approx([0.1, 0.0, 0.0])
    assert read_table(tmp_path / "off.csv").meta["command_rotvec_rad"] == pytest.approx([0.1, 0, 0])
    assert np.abs(off.command_m - own.command_m).max() > 1e-4  # 0.02 m/rad x 0.1 rad


def test_the_orientation_command_of_a_model_of_the_orientation_is_its_own_fixed_point():
    """c = w(t, exp(-c) R_cmd) and the position command t + e(t, exp(-c) R_cmd), on the model."""
    from types import SimpleNamespace

    from cablecal.deploy.posecmd import model_pose_commands
    from cablecal.models.orientation import compose_rotvecs

    w0 = np.array([0.004, -0.002, 0.001])
    turn = lambda t, kg, rot_rad: w0 + 0.1 * (rot_rad - [0.1, 0.0, 0.0])  # noqa: E731
    rotation = SimpleNamespace(error_m=turn, linear_error_m=turn)
    err = lambda t, kg, rot_rad: 0.02 * np.asarray(rot_rad) + 0 * t  # noqa: E731
    model = SimpleNamespace(rotation=rotation, error_m=err, linear_error_m=err)
    t = np.zeros((2, 3)) + [1.0, 2.0, 1.5]
    c, cmd = model_pose_commands(SimpleNamespace(comp=model, payload_kg=17.0), t, [0.1, 0, 0],
                                 iterations=8)  # fmt: skip
    posed = compose_rotvecs(-c, np.broadcast_to([0.1, 0.0, 0.0], (2, 3)))
    assert np.abs(c - turn(t, 17.0, posed)).max() < 1e-9
    assert np.abs(cmd - (t + 0.02 * posed)).max() < 1e-12
