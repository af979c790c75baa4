"""`cablecal identify`: recovering known parameters, the CLI end to end, refusals."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.sim.config import load_robot

N = 48  # rows per payload
FIX = ["attach_offset_m,pulley_radius_m", "weight"]  # one free set: one compile for all tests
TRUE = {
    "anchor_m": np.array(
        [
            [0.002, -0.0015, 0.001],
            [-0.0015, 0.001, -0.002],
            [0.001, 0.002, 0.0015],
            [-0.002, -0.001, -0.001],
        ]
    ),
    "winch_scale": np.array([4e-4, -3e-4, 2e-4, -4e-4]),
    "winch_homing_m": np.array([0.0015, -0.001, 0.002, -0.0015]),
    "ea_rel": np.log(1.05),
    "attach_offset_m": np.zeros(3),
    "pulley_radius_m": 0.0,
    "weight_n_per_m": 0.0,
    "frame": np.zeros(6),
}


@pytest.fixture(scope="module")
def nominal(tmp_path_factory, default_config):
    """The default robot with cable weight 0.6 N/m and no [errors] (the nominal description)."""
    text = default_config.read_text().replace("ea_n = 6.0e4", "ea_n = 6.0e4\nweight_n_per_m = 0.6")
    text = text.split("[errors]")[0] + "[randomize" + text.split("[randomize", 1)[1]
    path = tmp_path_factory.mktemp("nominal") / "nominal.toml"
    path.write_text(text)
    return path


def _synthetic(robot, n, payload, seed, noise_m=20e-6):
    from cablecal.identify.model import Nominal, reached
    from cablecal.sim.robot import command_lengths

    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    t = rng.uniform(lo + [0.3, 0.2, 0.1], hi - [0.3, 0.2, 0.1], (n, 3))
    with jax.enable_x64(True):
        dev = {k: jnp.asarray(v, jnp.float64) for k, v in TRUE.items()}
        x = reached(
            Nominal.of(robot),
            dev,
            jnp.asarray(t),
            command_lengths(robot, jnp.asarray(t)),
            jnp.full(n, payload),
        )
    return Dataset(t, np.asarray(x) + rng.normal(0, noise_m, (n, 3)), np.full(n, payload))


@pytest.fixture(scope="module")
def data(tmp_path_factory, nominal):
    robot = load_robot(nominal)
    d = tmp_path_factory.mktemp("idata")
    paths = []
    for k, m in enumerate((5.0, 33.0)):
        p = d / f"sim_{m:g}kg.csv"
        write_dataset(p, _synthetic(robot, N, m, k), make_meta(kind="synthetic"))
        paths.append(p)
    return paths


def test_recovers_known_parameters(nominal, data, tmp_path):
    from cablecal.identify.run import identify_robot

    rep = identify_robot(
        data, config=nominal, out=tmp_path / "r.toml", fix=FIX, frame="none", folds=0
    )
    est = {p["name"]: p for p in rep["parameters"]}
    robot = load_robot(nominal)
    for i in range(4):
        for j, ax in enumerate("xyz"):
            p = est[f"anchor_m[{i}].{ax}"]
            truth = robot.anchors_m[i, j] + TRUE["anchor_m"][i, j]
            assert abs(p["estimate"] - truth) < 2e-4, p  # 0.2 mm
        assert abs(est[f"winch_homing_m[{i}]"]["estimate"] - TRUE["winch_homing_m"][i]) < 1e-4
        assert abs(est[f"winch_scale[{i}]"]["estimate"] - TRUE["winch_scale"][i]) < 2e-5
    assert abs(est["ea_n"]["estimate"] / (6e4 * 1.05) - 1) < 2e-3
    assert est["ea_n"]["se"] > 0 and not est["weight_n_per_m"]["free"]
    assert rep["metrics"]["fit"]["physics"]["mae_mm"] < 0.05  # noise is 0.02 mm
    assert rep["metrics"]["fit"]["linear"]["mae_mm"] > 1.0
    # the common anchor z shift and the homing offsets are what the data cannot separate
    assert any("cannot determine" in w or "correlated" in w for w in rep["warnings"])


def test_cli_end_to_end(nominal, data, tmp_path, runner):
    out = tmp_path / "robot.toml"
    args = ["identify", *map(str, data), "--config", str(nominal), "--out", str(out)]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--frame", "none", "--folds", "2", "--json"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    for key in ("parameters", "metrics", "warnings", "frame", "sigma_mm", "data", "out"):
        assert key in rep
    assert {"fit", "cv"} == set(rep["metrics"])
    assert {"raw", "linear", "physics"} <= set(rep["metrics"]["cv"])
    assert {"name", "estimate", "nominal", "se"} <= set(rep["parameters"][0])
    robot = load_robot(out)  # a normal robot config
    assert not np.any(np.asarray(robot.errors.winch_homing_m))
    assert float(robot.cable_weight_n_per_m) == pytest.approx(0.6)
    side = json.loads(out.with_name("robot.toml.json").read_text())
    for key in ("data", "parameters", "metrics", "physics", "options", "config_hash"):
        assert key in side
    assert side["data"][0]["sha256"] and side["data"][0]["commands"] == "nominal_ik"
    # evaluate with the identified config: the physics-only prediction beside raw
    ev = runner.invoke(app, ["evaluate", str(out), str(data[1]), "--json"])
    assert ev.exit_code == 0, ev.output
    ev = json.loads(ev.stdout)
    assert {"raw", "physics"} <= set(ev) and ev["physics"]["mae_mm"] < 0.05


def _one_line_error(res, needle, tmp_path, before):
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.stderr
    assert needle in lines[0], lines[0]
    assert sorted(tmp_path.iterdir()) == before  # nothing written


def test_refusals(nominal, data, tmp_path, runner):
    robot = load_robot(nominal)
    few = tmp_path / "few.csv"
    write_dataset(few, _synthetic(robot, 5, 17.0, 9), make_meta())
    outside = tmp_path / "outside.csv"
    ds = _synthetic(robot, 20, 17.0, 8)
    ds.target_m[3] = [0.0, 0.0, 1.5]
    write_dataset(outside, ds, make_meta())
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    (model_dir / "model.json").write_text("{}")
    tracker = tmp_path / "tracker.csv"
    write_dataset(tracker, _synthetic(robot, 20, 17.0, 7), make_meta(frame="tracker"))
    before = sorted(tmp_path.iterdir())
    out = str(tmp_path / "r.toml")
    cfg = ["--config", str(nominal)]
    cases = [
        (["identify", str(few), *cfg, "--out", out], "need at least"),
        (["identify", str(outside), *cfg, "--out", out], "leaves the nominal workspace"),
        (["identify", str(data[0]), "--config", str(model_dir), "--out", out], "model directory"),
        (["identify", str(tracker), *cfg, "--out", out, "--frame", "none"], "--frame"),
        (["identify", str(data[0]), *cfg, "--out", out, "--fix", "bogus"], "unknown parameter"),
        (["identify", str(data[0]), *cfg, "--out", out, "--prior", "anchor_m=-1"], "--prior"),
        (["identify", str(data[0]), *cfg, "--out", str(tmp_path / "r.txt")], "--out"),
        (["identify", str(data[0]), *cfg, "--out", out, "--samples", "0"], "--samples"),
        (["identify", str(data[0]), *cfg, "--out", out, "--samples", "5"], "need at least"),
    ]
    for args, needle in cases:
        _one_line_error(runner.invoke(app, args), needle, tmp_path, before)


def test_diverging_solve_is_refused(nominal, data, tmp_path, runner):
    args = [
        "identify",
        *map(str, data),
        "--config",
        str(nominal),
        "--out",
        str(tmp_path / "r.toml"),
    ]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--frame", "none", "--folds", "0"]
    res = runner.invoke(app, [*args, "--max-iterations", "1"])
    _one_line_error(res, "did not converge", tmp_path, [])


def test_fit_with_physics_prior(nominal, data, tmp_path, runner):
    """`fit --physics`: the identified physics under the network; the nominal one needs the
    residual network; export works on such a model; a model directory is refused."""
    ident = tmp_path / "robot.toml"
    args = ["identify", *map(str, data), "--config", str(nominal), "--out", str(ident)]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--frame", "none", "--folds", "2"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    scores = {}
    for name, physics in (("ident", ident), ("nominal", nominal)):
        out = tmp_path / f"m_{name}"
        fit = ["fit", str(data[1]), "--out", str(out), "--physics", str(physics)]
        res = runner.invoke(app, [*fit, "--samples", "24", "--seed", "1", "--json"])
        assert res.exit_code == 0, res.output
        rep = json.loads(res.stdout)
        assert {"physics", "scratch", "physics+scratch"} <= set(rep["cv"]["candidates_mm"])
        ev = runner.invoke(app, ["evaluate", str(out), str(data[1]), "--json"])
        assert ev.exit_code == 0, ev.output
        ev = json.loads(ev.stdout)
        scores[name] = (rep["strategy"], ev["physics"]["mae_mm"], ev["model"]["mae_mm"], ev)
    strategy, phys_mm, model_mm, ev = scores["ident"]
    assert strategy.startswith("physics") and model_mm < 0.06 and phys_mm < 0.06
    assert model_mm < ev["linear"]["mae_mm"] / 10
    strategy, phys_mm, model_mm, _ = scores["nominal"]  # [errors] unknown to the physics
    assert strategy != "physics" and model_mm < 0.7 * phys_mm
    table = tmp_path / "table.csv"
    res = runner.invoke(
        app,
        ["export", str(tmp_path / "m_ident"), "--out", str(table), "--config", str(nominal)]
        + ["--grid", "6,5,4"],
    )
    assert res.exit_code == 0, res.output
    assert len(table.read_text().splitlines()) > 6 * 5 * 4
    bad = [
        "fit",
        str(data[1]),
        "--out",
        str(tmp_path / "x"),
        "--physics",
        str(tmp_path / "m_ident"),
    ]
    res = runner.invoke(app, bad)
    assert res.exit_code == 1 and "--physics" in res.stderr and not (tmp_path / "x").exists()
