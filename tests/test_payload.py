"""Payload-aware models end to end through the CLI: fit on several payloads, evaluate at a
payload, warm start, 3-D and 4-D export, verify at a payload between grid payloads, curve's
zero-shot row, and every refusal (exit 1, one line, nothing written)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, read_dataset, write_dataset
from cablecal.deploy.table import quadrilinear, read_table

FAST = ["--hidden", "16,16", "--epochs", "100", "--l2", "0.01", "--ensemble", "2"]


def _field(n: int, kg: float, seed: int) -> Dataset:
    """Rows inside the default robot's workspace whose error grows with the payload (m)."""
    rng = np.random.default_rng(seed)
    meas = rng.uniform([-3.3, -1.4, 0.05], [3.3, 1.4, 1.15], (n, 3))
    s = kg / 17.0
    err = np.stack(
        [
            0.002 * s * np.sin(meas[:, 0]),
            0.0015 * np.cos(meas[:, 1]),
            0.003 * s * (1 + 0.2 * np.cos(meas[:, 0])) + 0.0005 * s * s,
        ],
        1,
    )
    return Dataset(meas + err, meas)


def _write(path, kg, seed, n=60, column=False, record=True, **meta):
    ds = _field(n, kg, seed)
    if column:
        ds = Dataset(ds.target_m, ds.measured_m, payload_kg=np.full(n, float(kg)))
    side = {"payload_kg": kg} if record and not column else {}
    write_dataset(path, ds, make_meta(**{"robot_config_hash": "robot-a", **side, **meta}))
    return str(path)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("payload")
    paths = {kg: _write(d / f"p{kg}.csv", kg, i) for i, kg in enumerate((5, 11, 17, 33))}
    paths[40] = _write(d / "p40.csv", 40, 7, column=True)
    paths["none"] = _write(d / "nopayload.csv", 40, 8, record=False)
    return d, paths


@pytest.fixture(scope="module")
def model(files):
    from typer.testing import CliRunner

    d, p = files
    res = CliRunner().invoke(
        app, ["fit", p[5], p[11], p[17], p[33], "--out", str(d / "m"), "--json", *FAST]
    )
    assert res.exit_code == 0, res.output
    return d / "m", json.loads(res.stdout)


def _one_error_line(res, needle):
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.stderr
    assert needle in lines[0], lines[0]
    assert "Traceback" not in res.output


KG4 = [5.0, 11.0, 17.0, 33.0]
THREE = ((5, 61), (17, 83), (33, 40))


def test_fit_on_four_payloads_is_payload_aware(model):
    m, rep = model
    assert rep["payload_aware"] is True and rep["payloads_kg"] == KG4
    assert rep["strategy"] == "payload" and rep["rows"] == 240
    meta = json.loads((m / "model.json").read_text())
    assert meta["payload_aware"] is True and meta["payloads_kg"] == KG4
    assert meta["architecture"]["n_in"] == 4
    assert meta["architecture"]["payload_basis"] == "inverse"
    assert len(meta["input_scaler"]["mean"]) == 4 and len(meta["linear"]["A"]) == 4
    assert meta["cv"]["method"] == "3-fold + leave-one-payload-out (11, 17 kg)"
    assert meta["cv"]["payload_folds_kg"] == [11.0, 17.0]
    assert meta["options"]["payload_aware"] is True
    assert [f["payloads_kg"] for f in meta["training_files"]] == [[v] for v in KG4]


def test_three_payloads_are_validated_by_rows(runner, tmp_path):
    # 61 + 83 + 40 rows: 184 rows (5 folds of 256 bucketed rows) of mean payload 16.5 kg and
    # the nodes 5, 17, 33 kg, as the four-payload fit's (the node payloads over the mean are
    # constants of the training programs: these rows train with that fit's programs)
    p = [_write(tmp_path / f"p{kg}.csv", kg, i, n=n) for i, (kg, n) in enumerate(THREE)]
    args = ["fit", *p, "--out", str(tmp_path / "m3"), "--json", *FAST]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["payloads_kg"] == [5.0, 17.0, 33.0] and rep["cv"]["method"] == "5-fold"


@pytest.mark.slow
def test_one_file_stays_payload_free_unless_asked(files, runner, tmp_path):
    d, p = files
    res = runner.invoke(app, ["fit", p[17], "--out", str(tmp_path / "a"), "--json", *FAST])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "a" / "model.json").read_text())
    assert meta["payload_aware"] is False and meta["architecture"]["n_in"] == 3
    args = ["fit", p[17], "--out", str(tmp_path / "b"), "--payload-aware", "--json", *FAST]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "b" / "model.json").read_text())
    assert meta["payload_aware"] is True and meta["payloads_kg"] == [17.0]


def test_evaluate_needs_a_payload_and_warns_outside_the_range(model, files, runner):
    m, _ = model
    _, p = files
    res = runner.invoke(app, ["evaluate", str(m), p[17], "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["payload_kg"] == 17.0 and rep["payload_extrapolation_kg"] == 0.0
    assert rep["payloads_kg"] == KG4 and rep["model"]["mae_mm"] < rep["raw"]["mae_mm"]
    _one_error_line(runner.invoke(app, ["evaluate", str(m), p["none"]]), "--payload")
    res = runner.invoke(app, ["evaluate", str(m), p["none"], "--payload", "40", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["payload_extrapolation_kg"] == pytest.approx(7.0)
    assert "extrapolation" in res.stderr and "7 kg" in res.stderr
    _one_error_line(runner.invoke(app, ["evaluate", str(m), p[17], "--payload", "20"]), "20 kg")


@pytest.mark.slow
def test_warm_start_outside_the_range(model, files, runner, tmp_path):
    m, _ = model
    _, p = files
    out = tmp_path / "w"
    args = ["fit", p[40], "--out", str(out), "--init", str(m), "--samples", "20", "--json"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["payload_aware"] is True and rep["payloads_kg"] == [40.0]
    assert any("outside the source's payloads" in w for w in rep["warnings"])
    meta = json.loads((out / "model.json").read_text())
    assert meta["architecture"]["n_in"] == 4 and meta["source_payloads_kg"] == KG4
    # the source as it is, and read as the payload-free model at its nearest payload (33 kg)
    near = {f"at 33kg: {k}" for k in ("offset", "affine", "head", "full", "scratch")}
    assert (
        set(meta["cv"]["candidates_mm"]) == {"offset", "affine", "head", "full", "payload"} | near
    )
    assert meta["source_read_at_payload_kg"] is None  # the payload-aware reading won here
    out2 = tmp_path / "w2"
    args = ["fit", p[40], "--out", str(out2), "--init", str(m), "--samples", "20"]
    res = runner.invoke(app, [*args, "--transfer", "affine", "--json"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["evaluate", str(out2), p[40], "--json"])
    assert res.exit_code == 0, res.output
    # affine on the source read at 33 kg scored better here: a payload-free model of 40 kg
    meta2 = json.loads((out2 / "model.json").read_text())
    assert meta2["source_read_at_payload_kg"] == 33.0 and meta2["payload_aware"] is False
    assert meta2["payload_kg"] == 40.0 and meta2["strategy"] == "affine"


def test_export_4d_table_rows_columns_and_verify_between_grid_payloads(model, runner, tmp_path):
    m, _ = model
    t4 = tmp_path / "t4.csv"
    args = ["export", str(m), "--out", str(t4), "--grid", "3,3,2", "--payloads", "4,8,12"]
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["rows"] == 54 and rep["payloads_kg"] == [4.0, 8.0, 12.0]
    lines = t4.read_text().splitlines()
    assert lines[0] == (
        "target_x,target_y,target_z,payload_kg,command_x,command_y,command_z,"
        "cable_1,cable_2,cable_3,cable_4"
    )
    rows = np.loadtxt(t4, delimiter=",", skiprows=1)
    assert rows.shape == (54, 11)
    np.testing.assert_allclose(rows[:, 3], np.repeat([4.0, 8.0, 12.0], 18))
    assert rows[1, 0] > rows[0, 0] and rows[1, 1] == rows[0, 1]  # x fastest
    assert rows[3, 1] > rows[0, 1] and rows[9, 2] > rows[0, 2]  # then y, then z
    np.testing.assert_allclose(rows[18:36, :3], rows[:18, :3])  # then the payload
    t = read_table(t4)
    assert t.shape == (3, 3, 2) and t.payloads_kg.tolist() == [4.0, 8.0, 12.0]
    # between grid payloads the table is linear in the payload
    pts = np.array([[0.3, -0.2, 0.5], [1.1, 0.7, 0.9]])
    mid = quadrilinear(t.lo_m, t.hi_m, t.shape, t.payloads_kg, t.command_m, pts, 10.0)
    a = quadrilinear(t.lo_m, t.hi_m, t.shape, t.payloads_kg, t.command_m, pts, 8.0)
    b = quadrilinear(t.lo_m, t.hi_m, t.shape, t.payloads_kg, t.command_m, pts, 12.0)
    np.testing.assert_allclose(mid, (a + b) / 2, atol=1e-12)
    tj = tmp_path / "t4.json"
    res = runner.invoke(app, [*args[:3], str(tj), *args[4:], "--format", "json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(tj.read_text())
    assert doc["payloads_kg"] == [4.0, 8.0, 12.0] and "payload_kg" in doc["columns"]
    assert doc["order"] == "x fastest, then y, then z, then payload"
    res = runner.invoke(app, ["verify", str(t4), "--payload", "10", "--samples", "16", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["payload_kg"] == 10.0 and rep["table_payloads_kg"] == [4.0, 8.0, 12.0]
    assert rep["n"] + rep["unsettled"] == 16


def test_export_3d_at_one_payload_and_refusals(model, runner, tmp_path):
    m, _ = model
    t3 = tmp_path / "t3.csv"
    res = runner.invoke(
        app, ["export", str(m), "--out", str(t3), "--grid", "3,3,2", "--payload", "25"]
    )
    assert res.exit_code == 0, res.output
    assert t3.read_text().splitlines()[0].startswith("target_x,target_y,target_z,command_x")
    assert read_table(t3).payloads_kg is None and len(read_table(t3).target_m) == 18
    bad = tmp_path / "bad.csv"
    base = ["export", str(m), "--out", str(bad), "--grid", "3,3,2"]
    _one_error_line(runner.invoke(app, base), "--payload")
    _one_error_line(runner.invoke(app, [*base, "--payloads", "4,12,8"]), "--payloads")
    _one_error_line(runner.invoke(app, [*base, "--payloads", "4,4"]), "increasing")
    _one_error_line(runner.invoke(app, [*base, "--payload", "4", "--payloads", "4,8"]), "not both")
    assert not bad.exists()


def test_bad_inputs_one_line_and_nothing_written(model, files, runner, tmp_path):
    m, _ = model
    d, p = files
    out = tmp_path / "x"
    mixed_frame = _write(tmp_path / "f.csv", 25, 3, frame="tracker")
    _one_error_line(runner.invoke(app, ["fit", p[5], mixed_frame, "--out", str(out)]), "frame")
    mm = _write(tmp_path / "mm.csv", 25, 3)
    side = json.loads((tmp_path / "mm.json").read_text())
    (tmp_path / "mm.json").write_text(json.dumps({**side, "units": "mm"}))
    _one_error_line(runner.invoke(app, ["fit", p[5], mm, "--out", str(out)]), "units")
    other = _write(tmp_path / "o.csv", 17, 4, robot_config_hash="robot-b")
    res = runner.invoke(app, ["fit", p[5], p[17], other, "--out", str(out)])
    _one_error_line(res, "robot_config_hash")
    res = runner.invoke(app, ["fit", p[5], p["none"], "--out", str(out)])
    _one_error_line(res, "no payload")
    res = runner.invoke(app, ["fit", p["none"], "--out", str(out), "--init", str(m)])
    _one_error_line(res, "payload-aware")
    clash = tmp_path / "c.csv"
    ds = _field(20, 5, 1)
    write_dataset(
        clash,
        Dataset(ds.target_m, ds.measured_m, payload_kg=np.full(20, 5.0)),
        make_meta(payload_kg=9.0),
    )
    _one_error_line(runner.invoke(app, ["fit", p[17], str(clash), "--out", str(out)]), "conflicts")
    assert not out.exists()
    assert read_dataset(p[40]).payload_kg is not None  # the column form is accepted above


@pytest.mark.slow
def test_curve_has_a_zero_shot_row(model, files, runner, tmp_path):
    m, _ = model
    _, p = files
    args = ["curve", p[40], "--init", str(m), "--sizes", "8", "--seeds", "1"]
    res = runner.invoke(app, [*args, "--epochs", "40", "--out", str(tmp_path / "c.json"), "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert "zero-shot" in rep["methods"] and rep["zero_shot"]["payload_kg"] == 40.0
    assert rep["zero_shot"]["payload_extrapolation_kg"] == pytest.approx(7.0)
    assert rep["methods"]["zero-shot"]["8"]["mean"] == pytest.approx(rep["zero_shot"]["mae_mm"])
    assert {"linear", "scratch", "offset", "affine", "head", "full", "auto"} <= set(rep["methods"])
