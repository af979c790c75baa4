"""`cablecal fit` end to end in-process: exit codes, files, --json keys, refusals."""

from __future__ import annotations

import json

import pytest

from cablecal.cli import app
from cablecal.data.dataset import make_meta, write_dataset

from .conftest import payload_field


def _write(path, n, mass, seed):
    write_dataset(path, payload_field(n, mass, seed), make_meta(payload_kg=mass))
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fitcli")
    return d, _write(d / "a.csv", 120, 1.0, 0), _write(d / "b.csv", 50, 2.0, 1)


FAST = ["--hidden", "16,16", "--ensemble", "2", "--epochs", "60", "--l2", "0.01"]
"""120 rows, 16-16, 2 networks: the training programs of test_reliability's model fixture and
test_plan's fits (5 folds of 128 bucketed rows, then 2 networks)."""


def test_fit_json_then_warm_start(files, runner, monkeypatch):
    monkeypatch.setenv("CABLECAL_JAX_CACHE", "0")
    d, a, b = files
    res = runner.invoke(app, ["fit", str(a), "--out", str(d / "ma"), "--json", *FAST])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    for key in ("out", "rows", "rows_train", "strategy", "cv", "metrics", "seconds"):
        assert key in rep
    assert set(rep["metrics"]) == {"train", "val"}
    assert {"raw", "linear", "model"} <= set(rep["metrics"]["train"])
    assert {"raw_mae_mm", "linear_mae_mm", "model_mae_mm"} <= set(rep["metrics"]["val"])
    for f in ("model.json", "weights.msgpack", "history.json"):
        assert (d / "ma" / f).is_file()
    meta = json.loads((d / "ma" / "model.json").read_text())
    assert meta["payload_kg"] == 1.0 and meta["data_sha256"]
    res = runner.invoke(
        app,
        [
            "fit",
            str(b),
            "--out",
            str(d / "mb"),
            "--init",
            str(d / "ma"),
            "--transfer",
            "offset",
            "--samples",
            "20",
            "--seed",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "model" in res.stdout and "val" in res.stdout
    meta = json.loads((d / "mb" / "model.json").read_text())
    assert meta["strategy"] == "offset" and meta["rows_train"] == 20
    assert meta["source_model"]["path"] == str(d / "ma")


def test_fit_refusals(files, runner):
    d, a, b = files
    res = runner.invoke(app, ["fit", str(b), "--out", str(d / "x"), "--transfer", "magic"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["fit", str(b), "--out", str(d / "x"), "--samples", "51"])
    assert res.exit_code == 1 and "--samples" in res.output
    res = runner.invoke(app, ["fit", str(b), "--out", str(d / "x"), "--init", str(d / "none")])
    assert res.exit_code == 1 and "not found" in res.output
    res = runner.invoke(app, ["fit", str(b), "--out", str(d / "x"), "--hidden", "a,b"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["fit", str(d / "nope.csv"), "--out", str(d / "x")])
    assert res.exit_code == 1
    assert not (d / "x").exists()


@pytest.mark.fast
def test_fit_help(runner):
    res = runner.invoke(app, ["fit", "--help"])
    assert res.exit_code == 0
    for flag in ("--init", "--transfer", "--samples", "--ensemble", "--loss", "--hidden"):
        assert flag in res.output


def test_fit_writes_its_compile_cache_where_told_not_into_home(
    files, runner, tmp_path, monkeypatch
):
    """The persistent JAX cache goes to CABLECAL_JAX_CACHE; a test run never touches ~."""
    d, a, _ = files
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    res = runner.invoke(app, ["fit", str(a), "--out", str(tmp_path / "m"), "--json", *FAST])
    assert res.exit_code == 0, res.output
    assert list(home.iterdir()) == []


def test_fit_epochs_not_a_multiple_of_the_chunk(files, runner, tmp_path):
    """--epochs 75 trains exactly 75 iterations (it was rounded up to the chunk of 50). FAST's
    networks otherwise: the L-BFGS programs of the fits above (any number of iterations)."""
    d, a, _ = files
    args = ["fit", str(a), "--out", str(tmp_path / "m"), "--json", *FAST[:4]]
    res = runner.invoke(app, [*args, "--epochs", "75", "--l2", "0.01"])
    assert res.exit_code == 0, res.output
    hist = json.loads((tmp_path / "m" / "history.json").read_text())
    assert hist["final"]["step"][-1] == 75
    assert json.loads((tmp_path / "m" / "model.json").read_text())["hyper"]["steps"] == 75


def test_fit_batch_flag_trains_minibatch_adam(files, runner, tmp_path):
    d, a, _ = files
    args = ["fit", str(a), "--out", str(tmp_path / "m"), "--json", "--hidden", "8,8"]
    res = runner.invoke(
        app, [*args, "--optimizer", "adam", "--batch", "16", "--epochs", "20", "--l2", "0.01"]
    )
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "m" / "model.json").read_text())["options"]["batch"] == 16
