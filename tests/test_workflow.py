"""The whole pipeline through the CLI, in-process: simulate -> fit -> evaluate -> export ->
verify -> summary, with exit codes, output files and --json keys checked at every step."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cablecal.cli import app
from cablecal.metrics import METRIC_KEYS


def _ok(args: list[str]) -> dict:
    res = CliRunner().invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("wf")
    out: dict = {"dir": d}
    out["sim"] = _ok(
        [
            "simulate",
            "--payload",
            "33",
            "--samples",
            "300",
            "--sampling",
            "sobol",
            "--seed",
            "0",
            "--out",
            str(d / "sim"),
        ]
    )
    out["test"] = _ok(
        [
            "simulate",
            "--payload",
            "33",
            "--samples",
            "200",
            "--sampling",
            "uniform",
            "--seed",
            "1",
            "--out",
            str(d / "test"),
            "--prefix",
            "test",
        ]
    )
    # the CV's own choice of L2 on these rows (0.01 of 1e-3..1) given; 300 rows and 16-16
    # networks (the default 5): the training programs of test_train's source fixture (3 folds
    # of 256 bucketed rows, then 5 networks of 384), not two programs of its own
    fit = ["fit", str(d / "sim" / "sim_33kg.csv"), "--out", str(d / "m33")]
    out["fit"] = _ok([*fit, "--l2", "0.01", "--hidden", "16,16"])
    out["eval"] = _ok(
        [
            "evaluate",
            str(d / "m33"),
            str(d / "test" / "test_33kg.csv"),
            "--plot",
            str(d / "err.png"),
        ]
    )
    out["export"] = _ok(
        ["export", str(d / "m33"), "--out", str(d / "table.csv"), "--max-rows", "10000"]
    )
    out["verify"] = _ok(
        [
            "verify",
            str(d / "table.csv"),
            "--payload",
            "33",
            "--model",
            str(d / "m33"),
            "--samples",
            "200",
            "--seed",
            "3",
        ]
    )
    return out


def test_simulate_output(pipeline):
    ds = pipeline["sim"]["datasets"]
    assert len(ds) == 1 and ds[0]["samples"] == 300 and ds[0]["settle_failures"] == 0
    assert Path(ds[0]["path"]).is_file()
    assert Path(ds[0]["path"]).with_suffix(".json").is_file()
    assert 10 < ds[0]["mean_error_mm"] < 100  # tens of mm, as a real robot


def test_evaluate_json_contract(pipeline):
    ev = pipeline["eval"]
    assert ev["n"] == 200
    for method in ("raw", "linear", "model"):
        assert set(METRIC_KEYS) <= set(ev[method])
    # the network beats the linear baseline by a wide margin, which beats raw
    assert ev["model"]["mae_mm"] < 0.25 * ev["linear"]["mae_mm"]
    assert ev["linear"]["mae_mm"] < ev["raw"]["mae_mm"]
    assert (pipeline["dir"] / "err.png").read_bytes()[:4] == b"\x89PNG"


def test_export_table(pipeline):
    ex = pipeline["export"]
    path = Path(ex["path"])
    header = path.read_text().splitlines()[0]
    assert header == (
        "target_x,target_y,target_z,command_x,command_y,command_z,cable_1,cable_2,cable_3,cable_4"
    )
    assert ex["rows"] == len(path.read_text().splitlines()) - 1
    assert ex["rows"] <= 10000 and ex["interp_mean_mm"] < 1.0


def test_closed_loop_reach_is_a_small_fraction_of_uncompensated(pipeline):
    vr = pipeline["verify"]
    assert vr["unsettled"] == 0
    assert vr["table_path"] == pipeline["export"]["path"]  # the path is not the table's metrics
    assert set(vr["table"]) == set(vr["uncompensated"])
    assert vr["table"]["mae_mm"] < 0.15 * vr["uncompensated"]["mae_mm"]
    assert vr["table"]["mae_mm"] < vr["linear"]["mae_mm"]
    assert abs(vr["table"]["mae_mm"] - vr["model"]["mae_mm"]) < 0.5


def test_closed_loop_on_reached_targets_measures_what_evaluate_does(pipeline):
    d = pipeline["dir"]
    args = ["verify", str(d / "table.csv"), "--payload", "33", "--model", str(d / "m33")]
    vr = _ok([*args, "--samples", "100", "--seed", "3", "--targets", "reached"])
    assert vr["targets"] == "reached" and vr["commands_drawn"] == 125
    assert "targets" not in pipeline["verify"]  # the default (box) JSON as before
    assert vr["unsettled"] == 0 and 60 <= vr["n"] <= 100
    assert set(vr["model"]) == set(pipeline["verify"]["model"])
    # the rests of commands in the box, as the test rows: the noise-free closed loop lands
    # within the model's evaluate figure (whose test rows carry the tracker's noise)
    assert vr["model"]["mae_mm"] < 1.1 * pipeline["eval"]["model"]["mae_mm"]
    assert vr["table"]["mae_mm"] < 0.1 * vr["uncompensated"]["mae_mm"]


def test_summary_of_results(pipeline, tmp_path):
    files = []
    for key in ("eval", "verify"):
        p = tmp_path / f"{key}.json"
        p.write_text(json.dumps(pipeline[key]))
        files.append(str(p))
    out = _ok(["summary", *files])
    methods = [(r["kind"], r["method"]) for r in out["rows"]]
    assert ("evaluate", "model") in methods and ("verify", "table") in methods
    res = CliRunner().invoke(app, ["summary", str(pipeline["dir"] / "err.png")])
    assert res.exit_code == 1 and "not valid JSON" in res.stderr


@pytest.mark.parametrize("fmt", ["json", "c"])
def test_export_other_formats(pipeline, tmp_path, fmt):
    out = tmp_path / f"table.{fmt if fmt == 'json' else 'h'}"
    res = _ok(
        [
            "export",
            str(pipeline["dir"] / "m33"),
            "--out",
            str(out),
            "--format",
            fmt,
            "--grid",
            "9,7,5",
        ]
    )
    assert res["grid"] == [9, 7, 5] and out.is_file()
    text = out.read_text()
    if fmt == "json":
        doc = json.loads(text)
        assert doc["shape"] == [9, 7, 5] and len(doc["rows"]) == 315 and doc["model_hash"]
    else:
        assert "static const float cablecal_table[CABLECAL_ROWS][CABLECAL_COLS]" in text
