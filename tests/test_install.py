"""The installed jax / flax / optax / MJX run every command: each command's modules import, and
a tiny fit -> evaluate -> export runs through the CLI (on the CPU here)."""

from __future__ import annotations

import importlib
import json
import pkgutil

import pytest

from cablecal.cli import app
from cablecal.data.dataset import make_meta, write_dataset

from .conftest import payload_field


def _all_modules() -> list[str]:
    import cablecal

    return sorted(
        m.name
        for m in pkgutil.walk_packages(cablecal.__path__, "cablecal.")
        if "__main__" not in m.name
    )


@pytest.mark.fast
@pytest.mark.parametrize("name", _all_modules())
def test_every_module_imports(name):
    """Every command's code (all of the package, model code included) imports on these versions."""
    importlib.import_module(name)


@pytest.mark.fast
def test_nnx_imports():
    from flax import nnx, serialization, struct  # noqa: F401  (what the model code uses)


def test_tiny_fit_evaluate_export(tmp_path, runner, monkeypatch):
    monkeypatch.setenv("CABLECAL_JAX_CACHE", "0")
    train, test = tmp_path / "train.csv", tmp_path / "test.csv"
    # 120 rows, 16-16, 2 networks: the training programs of test_reliability's model fixture
    # and test_plan's fits (5 folds of 128 bucketed rows, then 2 networks)
    write_dataset(train, payload_field(120, 1.0, 0), make_meta(payload_kg=1.0))
    write_dataset(test, payload_field(30, 1.0, 1), make_meta(payload_kg=1.0))
    fast = ["--hidden", "16,16", "--epochs", "30", "--l2", "0.01", "--ensemble", "2"]
    res = runner.invoke(app, ["fit", str(train), "--out", str(tmp_path / "m"), "--json", *fast])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "m" / "weights.msgpack").is_file()
    res = runner.invoke(app, ["evaluate", str(tmp_path / "m"), str(test), "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["n"] == 30 and rep["model"]["mae_mm"] < rep["raw"]["mae_mm"]
    table = tmp_path / "table.csv"
    res = runner.invoke(
        app, ["export", str(tmp_path / "m"), "--out", str(table), "--config", "default"]
    )
    assert res.exit_code == 0, res.output
    assert len(table.read_text().splitlines()) > 8
