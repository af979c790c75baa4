"""Learning curves: library sweep on tiny data and the `cablecal curve` CLI smoke test."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import write_dataset
from cablecal.learn.curve import learning_curve
from cablecal.learn.fit import fit_model

from .conftest import payload_field

FAST = {"hidden": (8, 8), "epochs": 40}


_make = payload_field


@pytest.fixture(scope="module")
def src(tmp_path_factory):
    d = tmp_path_factory.mktemp("curve") / "m1"
    fit_model(_make(60, 1.0, 0), out_dir=d, l2=0.01, **FAST)
    return d


@pytest.mark.slow  # 44 s of CPU in a full run; test_curve_cli_smoke runs the curve in make test
def test_learning_curve_library(src):
    seen = []
    r = learning_curve(
        _make(40, 2.0, 1),
        init=src,
        sizes=[3, 8, 1000],
        seeds=2,
        epochs=40,
        progress=lambda d, t, i: seen.append((d, t)),
    )
    assert r["sizes"] == [3, 8] and r["skipped"] == [1000]
    assert set(r["methods"]) == {"linear", "scratch", "offset", "affine", "head", "full", "auto"}
    for by_n in r["methods"].values():
        assert len(by_n["8"]["per_seed"]) == 2 and np.isfinite(by_n["8"]["mean"])
    assert seen[-1] == (4, 4) and r["test_rows"] == 16 and len(r["auto_choice"]["8"]) == 2


def test_curve_cli_smoke(src, tmp_path, runner, monkeypatch):
    monkeypatch.setenv("CABLECAL_JAX_CACHE", "0")
    csv = tmp_path / "b.csv"
    write_dataset(csv, _make(30, 2.0, 2))
    res = runner.invoke(
        app,
        [
            "curve",
            str(csv),
            "--out",
            str(tmp_path / "c.json"),
            "--sizes",
            "5,10",
            "--seeds",
            "1",
            "--hidden",
            "8,8",
            "--epochs",
            "30",
            "--ensemble",
            "1",
            "--plot",
            str(tmp_path / "c.png"),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert set(rep["methods"]) == {"linear", "scratch"}
    saved = json.loads((tmp_path / "c.json").read_text())
    assert saved["sizes"] == [5, 10] and saved["ensemble"] == 1
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    res = runner.invoke(
        app, ["curve", str(csv), "--out", str(tmp_path / "d.json"), "--sizes", "0,5"]
    )
    assert res.exit_code == 2
