"""``cablecal simulate`` end to end, in-process (CliRunner); worlds that do not settle:
flagged by ``reach()``, reported and never written by ``simulate``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import read_dataset
from cablecal.sim.simulate import format_kg

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "default.toml")


def _run(runner, out: Path, *extra: str):
    args = ["simulate", "--config", CONFIG, "--samples", "40", "--seed", "0", "--out", str(out)]
    return runner.invoke(app, [*args, *extra])


@pytest.mark.fast
def test_format_kg():
    assert format_kg(5) == "5kg" and format_kg(2.5) == "2.5kg" and format_kg(17.0) == "17kg"


@pytest.mark.slow
def test_simulate_writes_datasets_and_json(runner, tmp_path):
    out = tmp_path / "sim"
    res = _run(runner, out, "--payload", "5", "--payload", "2.5", "--json")
    assert res.exit_code == 0, res.stderr
    summary = json.loads(res.stdout)
    rows = summary["datasets"]
    assert [r["payload_kg"] for r in rows] == [5.0, 2.5]
    for r in rows:
        assert set(r) == {
            "payload_kg",
            "path",
            "samples",
            "mean_error_mm",
            "max_error_mm",
            "settle_failures",
        }
        assert r["samples"] + r["settle_failures"] == 40
        assert 0 < r["mean_error_mm"] <= r["max_error_mm"]
    for name in ("sim_5kg", "sim_2.5kg"):
        assert (out / f"{name}.csv").is_file() and (out / f"{name}.json").is_file()
    ds = read_dataset(out / "sim_5kg.csv")
    assert len(ds) == rows[0]["samples"] and ds.cables_m.shape[1] == 4
    assert ds.meta["payload_kg"] == 5.0 and ds.meta["seed"] == 0


def test_same_seed_same_bytes_and_prefix(runner, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _run(runner, a, "--payload", "5", "--sampling", "sobol").exit_code == 0
    res = _run(runner, b, "--payload", "5", "--sampling", "sobol", "--prefix", "test")
    assert res.exit_code == 0
    assert "payload" in res.stdout and "5 kg" in res.stdout  # the table
    assert (a / "sim_5kg.csv").read_bytes() == (b / "test_5kg.csv").read_bytes()
    c = tmp_path / "c"
    assert (
        runner.invoke(
            app,
            [
                "simulate",
                "--config",
                CONFIG,
                "--samples",
                "40",
                "--seed",
                "1",
                "--payload",
                "5",
                "--sampling",
                "sobol",
                "--out",
                str(c),
            ],
        ).exit_code
        == 0
    )
    assert (c / "sim_5kg.csv").read_bytes() != (a / "sim_5kg.csv").read_bytes()


def test_grid_sampling(runner, tmp_path):
    res = _run(
        runner, tmp_path, "--payload", "5", "--sampling", "grid", "--grid", "4,3,2", "--json"
    )
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["datasets"][0]["samples"] == 24


@pytest.fixture(scope="module")
def impatient(tmp_path_factory) -> Path:
    """The default robot with a budget of one settle check (10 steps) from one predictor step:
    no world settles."""
    text = Path(CONFIG).read_text()
    text = text.replace("max_steps = 600", "max_steps = 10").replace(
        "predictor_iterations = 12", "predictor_iterations = 1"
    )
    cfg = tmp_path_factory.mktemp("impatient") / "impatient.toml"
    cfg.write_text(text)
    return cfg


def test_settle_detection_flags_too_few_steps(impatient):
    """reach() flags the worlds still moving when the budget ends (simulate's settle: the
    program serves the next test)."""
    from cablecal.sim import settle as sim
    from cablecal.sim.config import load_robot
    from cablecal.sim.sampling import sample_targets

    robot = load_robot(impatient)
    targets = sample_targets(robot.workspace_lo_m, robot.workspace_hi_m, 96, "uniform", seed=3)
    res = sim.reach(robot, targets, 17.0, noise=True)
    assert (~res.settled).sum() > 96 // 2
    assert np.all(res.steps == robot.sim.check_every)


def test_unsettled_worlds_are_reported_and_never_written(runner, tmp_path, impatient):
    out = tmp_path / "sim"
    res = runner.invoke(
        app,
        [
            "simulate",
            "--config",
            str(impatient),
            "--payload",
            "5",
            "--samples",
            "40",
            "--out",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.stderr
    row = json.loads(res.stdout)["datasets"][0]
    assert row["settle_failures"] > 0
    assert "did not settle" in res.stderr
    if row["path"] is not None:
        assert len(read_dataset(row["path"])) == row["samples"] == 40 - row["settle_failures"]
    else:
        assert not (out / "sim_5kg.csv").exists()


@pytest.mark.fast
@pytest.mark.parametrize(
    "args",
    [
        ["--samples", "0"],
        ["--payload", "-3"],
        ["--config", "no/such/config.toml"],
        ["--sampling", "random"],
        ["--sampling", "grid", "--grid", "4,4"],
        ["--prefix", "a/b"],
    ],
)
def test_bad_input_fails_cleanly_and_writes_nothing(runner, tmp_path, args):
    out = tmp_path / "sim"
    base = ["simulate", "--config", CONFIG, "--samples", "8", "--out", str(out)]
    res = runner.invoke(app, base + args)
    assert res.exit_code != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) >= 1 and "Traceback" not in res.stderr
    assert not out.exists()


@pytest.mark.fast
def test_bad_config_key_is_one_line(runner, tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(Path(CONFIG).read_text().replace("ea_n = 6.0e4", "ea_n = -1"))
    res = runner.invoke(app, ["simulate", "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert res.exit_code == 1
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "cable.ea_n" in lines[0]
    assert not (tmp_path / "o").exists()
