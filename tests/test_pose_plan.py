"""Measurement-pose planning: the greedy pick, the targets file, plan -> simulate --targets ->
identify, and the refusals (one line, nothing written)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.targets import read_targets, targets_to_csv
from cablecal.errors import InputError
from cablecal.identify.design import Candidates, greedy_pick, information, standard_errors

pytestmark = pytest.mark.fast


def _pool(m: int = 200, p: int = 6, k: int = 3, seed: int = 0) -> Candidates:
    """A synthetic pool: most rows see only the first unknowns weakly, a few see them all."""
    rng = np.random.default_rng(seed)
    jac = rng.standard_normal((m, k, p)) * 0.3
    jac[:, :, p // 2 :] *= 0.05
    strong = rng.choice(m, m // 10, replace=False)
    jac[strong] = rng.standard_normal((len(strong), k, p)) * 2.0
    groups = tuple(["anchor_m"] * (p // 2) + ["winch_homing_m"] * (p - p // 2))
    return Candidates(
        target_m=rng.random((m, 3)),
        rot_rad=None,
        jacobian=jac,
        reachable=np.ones(m, bool),
        names=tuple(f"u{i}" for i in range(p)),
        groups=groups,
        scale=np.full(p, 0.01),
        prior=np.ones(p),
        sigma_m=1e-5,
        gauge=None,
        orientation=False,
    )


def test_greedy_logdet_rises_and_beats_uniform():
    pool = _pool()
    chosen, logdet = greedy_pick(pool, 20, criterion="d")
    assert len(set(chosen.tolist())) == 20
    assert np.all(np.diff(logdet) >= 0)
    # the running log-det is the information's own
    assert logdet[-1] == pytest.approx(np.linalg.slogdet(information(pool, chosen))[1], rel=1e-9)
    uniform = [np.linalg.slogdet(information(pool, np.arange(s, s + 20)))[1] for s in (0, 50, 100)]
    assert logdet[-1] > max(uniform)
    a_chosen, _ = greedy_pick(pool, 20, criterion="a-anchors")
    se_a = standard_errors(pool, a_chosen)["anchor_m"]["rms_mm"]
    se_u = standard_errors(pool, np.arange(20))["anchor_m"]["rms_mm"]
    assert se_a < se_u


def test_greedy_refuses_bad_criterion_and_too_many_rows():
    pool = _pool(m=30)
    with pytest.raises(InputError) as e:
        greedy_pick(pool, 5, criterion="e")
    assert e.value.param == "criterion"
    unreachable = Candidates(**{**pool.__dict__, "reachable": np.arange(30) < 4})
    with pytest.raises(InputError) as e:
        greedy_pick(unreachable, 5)
    assert e.value.param == "samples" and "only 4 of the 30" in e.value.message


def test_targets_file_round_trip_and_refusals(tmp_path):
    t = np.array([[0.1, 0.2, 0.5], [-1.0, 0.5, 0.8]])
    w = np.array([[0.01, 0.0, -0.02], [0.0, 0.03, 0.0]])
    p = tmp_path / "t.csv"
    p.write_text(targets_to_csv(t, w))
    got_t, got_w, sha = read_targets(p)
    assert np.array_equal(got_t, t) and np.array_equal(got_w, w) and len(sha) == 64
    p.write_text("target_x,target_yy,target_z\n0,0,0.5\n")
    with pytest.raises(InputError, match=r"t.csv:1: missing column 'target_y', did you mean"):
        read_targets(p)
    p.write_text("target_x,target_y,target_z,target_rx\n0,0,0.5,0\n")
    with pytest.raises(InputError, match="whole triple"):
        read_targets(p)


def _one_line(result) -> str:
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    assert result.exit_code != 0 and len(lines) == 1, result.output
    return lines[0]


def test_cli_refusals_write_nothing(runner, tmp_path):
    out = tmp_path / "poses.csv"
    r = runner.invoke(app, ["plan", "--criterion", "c", "--out", str(out)])
    assert r.exit_code == 2 and "--criterion" in r.output
    r = runner.invoke(
        app, ["plan", "--config", "default", "--rot-spread-mrad", "100", "--out", str(out)]
    )
    assert "--rot-spread-mrad" in _one_line(r)
    r = runner.invoke(app, ["plan", "--samples", "5", "--out", str(tmp_path / "poses.txt")])
    assert "--out" in _one_line(r)
    bad = tmp_path / "bad.csv"
    bad.write_text("target_x,target_z\n0,0.5\n")
    sim = tmp_path / "sim"
    r = runner.invoke(app, ["simulate", "--targets", str(bad), "--out", str(sim)])
    assert "missing column 'target_y'" in _one_line(r)
    good = tmp_path / "good.csv"
    good.write_text("target_x,target_y,target_z\n0,0,0.5\n")
    args = ["simulate", "--targets", str(good), "--samples", "3", "--out", str(sim)]
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and "--samples" in r.output
    far = tmp_path / "far.csv"
    far.write_text("target_x,target_y,target_z\n0,0,0.5\n9,0,0.5\n")
    r = runner.invoke(app, ["simulate", "--targets", str(far), "--out", str(sim)])
    assert "--targets" in _one_line(r) and "row 2" in r.output
    posed = tmp_path / "posed.csv"
    posed.write_text("target_x,target_y,target_z,target_rx,target_ry,target_rz\n0,0,0.5,0,0,0\n")
    r = runner.invoke(app, ["simulate", "--targets", str(posed), "--out", str(sim)])
    assert "does not command its orientation" in _one_line(r)
    assert not out.exists() and not sim.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "bad.csv",
        "far.csv",
        "good.csv",
        "posed.csv",
    ]


@pytest.mark.slow
def test_plan_simulate_identify_end_to_end(runner, tmp_path):
    """A 12-row plan of the default robot, simulated at its targets and identified."""
    out = tmp_path / "poses.csv"
    args = ["plan", "--samples", "12", "--candidates", "4", "--payload", "17", "--seed", "3"]
    r = runner.invoke(app, [*args, "--frame", "none", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    plan = json.loads(r.stdout)
    pred = plan["predicted"]
    assert plan["samples"] == 12 and plan["pool"] == 48
    assert pred["plan"]["logdet"] > pred["uniform"]["logdet"]
    t, w, _ = read_targets(out)
    assert t.shape == (12, 3) and w is None
    sim = tmp_path / "sim"
    args = ["simulate", "--targets", str(out), "--payload", "17", "--seed", "3"]
    r = runner.invoke(app, [*args, "--out", str(sim)])
    assert r.exit_code == 0, r.output
    data = sim / "sim_17kg.csv"
    meta = json.loads(data.with_suffix(".json").read_text())
    assert meta["sampler"] == "targets" and meta["targets_file"] == str(out)
    ds = np.loadtxt(data, delimiter=",", skiprows=1)
    assert np.allclose(ds[:, :3], t)
    ident = tmp_path / "id.toml"
    r = runner.invoke(
        app,
        ["identify", str(data), "--config", "default", "--frame", "none", "--folds", "0",
         "--out", str(ident), "--json"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["metrics"]["fit"]["physics"]["mae_mm"] < 0.1
