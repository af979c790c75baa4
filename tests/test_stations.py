"""Measurement stations in ``identify``: one tracker frame per station, fitted jointly with the
robot physics, recovers a planted second station frame; ``evaluate`` and the physics prior use
the rows' stations; old single-frame physics loads as before; bad station input is refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import tests.test_identify as _ti
from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, read_dataset, write_dataset
from cablecal.models.physics import Physics
from cablecal.models.sidecar import sidecar_of
from cablecal.sim.config import load_robot
from tests.test_identify import FIX, N, _one_line_error, _synthetic

SCALE_B = 0.98  # station B's readings: robot = SCALE_B * measured + OFFSET_B
OFFSET_B = np.array([1e-3, 0.0, -24e-3])
FIXTURES = Path(__file__).parent / "fixtures" / "models_0_1_0"
nominal = _ti.nominal  # the nominal robot fixture of the identify tests


@pytest.fixture(scope="module")
def campaign(nominal, tmp_path_factory):
    """N rows at station A (the robot frame) and N at station B (offset and scaled), 33 kg;
    the same rows again without the station column."""
    robot = load_robot(nominal)
    a, b = _synthetic(robot, N, 33.0, 11), _synthetic(robot, N, 33.0, 12)
    meas_b = (b.measured_m - OFFSET_B) / SCALE_B
    t = np.concatenate([a.target_m, b.target_m])
    m = np.concatenate([a.measured_m, meas_b])
    st = np.array(["A"] * N + ["B"] * N)
    d = tmp_path_factory.mktemp("stations")
    kg = np.full(2 * N, 33.0)
    with_st = write_dataset(d / "campaign.csv", Dataset(t, m, kg, station=st), make_meta())
    bare = write_dataset(d / "bare.csv", Dataset(t, m, kg), make_meta())
    return with_st, bare


def _run(runner, nominal_path, data, out, *extra, folds=2):
    args = ["identify", str(data), "--config", str(nominal_path), "--out", str(out)]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--folds", str(folds), "--json", *extra]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def _relative(frames):
    """Station B's frame relative to A's: (scale, rotation, translation m) of A^-1 o B."""
    ra, ta, sa = (np.asarray(frames["A"][k]) for k in ("rotation", "translation_m", "scale"))
    rb, tb, sb = (np.asarray(frames["B"][k]) for k in ("rotation", "translation_m", "scale"))
    return float(sb / sa), ra.T @ rb, ra.T @ (tb - ta) / sa


@pytest.fixture(scope="module")
def identified(nominal, campaign, tmp_path_factory):
    from typer.testing import CliRunner

    d = tmp_path_factory.mktemp("st-ident")
    runner = CliRunner()
    with_st = _run(runner, nominal, campaign[0], d / "st.toml")
    without = _run(runner, nominal, campaign[1], d / "one.toml", folds=0)
    return d / "st.toml", with_st, without


def test_station_frames_recover_the_planted_transform(identified):
    _, rep, without = identified
    st = rep["stations"]
    assert st["source"] == "column" and set(st["frames"]) == {"A", "B"}
    assert st["station_frame"] == "similarity"  # auto: the CV prefers the scale
    cv = st["cv_physics_mae_mm"]
    assert cv["similarity"] < 0.5 * cv["rigid"], cv
    scale, rot, tr = _relative(st["frames"])
    print(
        f"recovered: scale {scale:.6f}, translation {np.round(tr * 1e3, 4)} mm, "
        f"rotation {np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1))):.2e} deg"
    )
    assert abs(scale / SCALE_B - 1) < 2e-3  # 0.2 %
    assert np.abs(tr - OFFSET_B).max() < 0.5e-3  # 0.5 mm
    assert np.abs(rot - np.eye(3)).max() < 1e-3
    # the physics' CV error falls to the tracker noise (0.02 mm) with stations; one frame for
    # both stations cannot fit even the rows it is fitted to
    cv_st = rep["metrics"]["cv"]["physics"]["mae_mm"]
    fit_one = without["metrics"]["fit"]["physics"]["mae_mm"]
    print(f"physics MAE: {cv_st:.4f} mm with stations (CV), {fit_one:.3f} mm without (fit)")
    assert cv_st < 0.05
    assert fit_one > 1.0 and fit_one > 20 * cv_st
    assert "stations" not in without  # data without stations: one frame, as before


def test_evaluate_and_the_prior_use_the_rows_stations(identified, campaign, runner):
    from cablecal.learn.prior import prior_on_rows

    toml = identified[0]
    side = json.loads(sidecar_of(toml).read_text())
    assert set(side["physics"]["stations"]) == {"A", "B"}
    ev = runner.invoke(app, ["evaluate", str(toml), str(campaign[0]), "--json"])
    assert ev.exit_code == 0, ev.output
    assert json.loads(ev.stdout)["physics"]["mae_mm"] < 0.05
    # the rows without their station column are all read in the default station's frame
    bare = json.loads(
        runner.invoke(app, ["evaluate", str(toml), str(campaign[1]), "--json"]).stdout
    )
    assert bare["physics"]["mae_mm"] > 1.0
    # fit --physics: the prior's errors on the training rows are those of each row's station
    ds = read_dataset(campaign[0])
    rows = np.arange(len(ds))
    on = prior_on_rows(str(toml), ds, rows, None, ds.error_m)
    assert np.abs(ds.error_m - on.error_m).mean() * 1e3 < 0.05
    # a model fitted on the physics: evaluate maps each row by its station (the model itself,
    # as export and verify use it, is in the default station's frame)
    out = toml.parent / "m"
    args = ["fit", str(campaign[0]), "--physics", str(toml), "--out", str(out), "--samples", "20"]
    # 16-16 and the default 5 networks on 20 rows: the training programs of test_train's 20-row
    # fits and test_regions' fit on its physics
    res = runner.invoke(app, [*args, "--hidden", "16,16", "--epochs", "30"])
    assert res.exit_code == 0, res.output
    ev = json.loads(runner.invoke(app, ["evaluate", str(out), str(campaign[0]), "--json"]).stdout)
    assert ev["physics"]["mae_mm"] < 0.05 and ev["model"]["mae_mm"] < 0.1, ev


EA_NEW = np.log(1.10)  # the new payload's cables: 10 % stiffer than nominal (5 % at 33 kg)


@pytest.fixture(scope="module")
def new_payload(nominal, tmp_path_factory):
    """20 rows of 20 kg measured at station B, the cables' EA changed (everything else TRUE)."""
    robot = load_robot(nominal)
    ds = _synthetic(robot, 20, 20.0, 13, dev={**_ti.TRUE, "ea_rel": EA_NEW})
    meas = (ds.measured_m - OFFSET_B) / SCALE_B
    st = np.array(["B"] * len(ds))
    path = tmp_path_factory.mktemp("newkg") / "b20.csv"
    return write_dataset(path, Dataset(ds.target_m, meas, ds.payload_kg, station=st), make_meta())


def _from_init(runner, data, init, out, free: str, folds: int) -> dict:
    """``identify DATA --init INIT --free FREE --folds FOLDS --json``'s report."""
    args = ["identify", str(data), "--init", str(init), "--free", free, "--out", str(out)]
    res = runner.invoke(app, [*args, "--folds", str(folds), "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_init_re_estimates_only_the_free_groups(identified, new_payload, tmp_path, runner):
    """identify --init ROBOT --free ea on 20 rows of a new payload, read at a known station:
    EA comes back, every other parameter and every station frame is the init's."""
    toml, rep, _ = identified
    out = tmp_path / "r20.toml"
    new = _from_init(runner, new_payload, toml, out, "ea", folds=0)
    before = {p["name"]: p for p in rep["parameters"]}
    for p in new["parameters"]:
        if p["name"] == "ea_n":
            assert p["free"] and abs(p["estimate"] / (6e4 * np.exp(EA_NEW)) - 1) < 2e-3, p
        elif p["group"] != "station_frame":
            assert not p["free"] and p["estimate"] == before[p["name"]]["estimate"], p
    assert new["options"]["free"] == ["ea_rel"] and new["options"]["init"] == str(toml)
    old_side = json.loads(sidecar_of(toml).read_text())["physics"]["stations"]
    new_side = json.loads(sidecar_of(out).read_text())["physics"]["stations"]
    assert new_side == old_side
    ev = runner.invoke(app, ["evaluate", str(out), str(new_payload), "--json"])
    assert ev.exit_code == 0, ev.output
    assert json.loads(ev.stdout)["physics"]["mae_mm"] < 0.05  # the tracker noise: 0.02 mm
    ev0 = json.loads(runner.invoke(app, ["evaluate", str(toml), str(new_payload), "--json"]).stdout)
    assert ev0["physics"]["mae_mm"] > 5 * json.loads(ev.stdout)["physics"]["mae_mm"]


def test_free_auto_picks_the_group_that_changed(identified, new_payload, tmp_path, runner):
    """--free auto on the new payload's rows (only EA changed): each candidate set is
    identified with 2-fold CV, EA alone wins (the frame alone cannot follow a stiffer cable),
    and the written robot is the EA-only identification."""
    toml, _, _ = identified
    out = tmp_path / "auto.toml"
    rep = _from_init(runner, new_payload, toml, out, "auto", folds=2)
    auto = rep["free_auto"]
    cv = auto["cv_physics_mae_mm"]
    print(f"free auto: {auto}")
    assert set(cv) == {"ea_rel", "frame", "ea_rel,frame"} and not auto["failed"]
    assert auto["chosen"] == "ea_rel" and rep["options"]["free"] == ["ea_rel"]
    assert cv["ea_rel"] < 0.05 < 5 * 0.05 < cv["frame"]  # the tracker noise vs EA's miss
    assert json.loads(sidecar_of(out).read_text())["free_auto"] == auto
    assert rep["metrics"]["cv"]["physics"]["mae_mm"] == cv["ea_rel"]
    ev = runner.invoke(app, ["evaluate", str(out), str(new_payload), "--json"])
    assert ev.exit_code == 0, ev.output  # the chosen candidate's files, moved to OUT, load
    assert json.loads(ev.stdout)["physics"]["mae_mm"] < 0.05


def test_init_refusals(identified, new_payload, nominal, tmp_path, runner):
    toml = str(identified[0])
    out = str(tmp_path / "r.toml")
    base = ["identify", str(new_payload), "--out", out, "--folds", "0"]
    cases = [
        ([*base, "--free", "ea", "--config", str(nominal)], "--free: needs an identified robot"),
        ([*base, "--init", toml], "--init: name the parameter groups"),
        ([*base, "--init", toml, "--free", "ea", "--config", str(nominal)], "--config: the robot"),
        ([*base, "--init", toml, "--free", "stiffness"], "--free: unknown"),
        ([*base, "--init", toml, "--free", "auto"], "--free: auto chooses by CV: needs folds"),
        ([*base, "--init", toml, "--free", "auto,ea"], "--free: auto chooses the groups itself"),
    ]
    before = sorted(tmp_path.iterdir())
    for args, needle in cases:
        _one_line_error(runner.invoke(app, args), needle, tmp_path, before)


@pytest.mark.fast
def test_old_single_frame_physics_loads_as_before():
    """A physics written before stations (the 0.1.0 model's prior) has one frame for every row,
    station or not, and writes no station keys."""
    model = json.loads((FIXTURES / "physics" / "model.json").read_text())["physics"]["model"]
    phys = Physics.from_dict(model)
    assert phys.stations is None and phys.default_station is None
    p = np.array([[0.5, -0.2, 0.7], [1.0, 0.3, 0.4]])
    want = p @ np.asarray(model["frame"]["rotation"]).T + model["frame"]["translation_m"]
    np.testing.assert_array_equal(phys.robot_frame_m(p), want)
    np.testing.assert_array_equal(phys.robot_frame_m(p, np.array(["A", "B"])), want)
    assert "stations" not in phys.to_dict()


def test_station_refusals(nominal, campaign, tmp_path, runner):
    ds = read_dataset(campaign[0])
    lone = ds.station.copy()
    lone[5] = "C"  # one row in station C
    lone_csv = write_dataset(
        tmp_path / "lone.csv", Dataset(ds.target_m, ds.measured_m, ds.payload_kg, station=lone), {}
    )
    before = sorted(tmp_path.iterdir())
    out = str(tmp_path / "r.toml")
    cfg = ["--config", str(nominal), "--out", out, "--folds", "0"]
    cases = [
        (
            ["identify", str(lone_csv), *cfg],
            "--station-frame: station 'C' has 1 row(s); a "
            "similarity station frame needs at least 5",
        ),
        (["identify", str(lone_csv), *cfg, "--station-frame", "rigid"], "needs at least 4"),
        (
            ["identify", str(campaign[0]), *cfg, "--station-frame", "affine"],
            "--station-frame: unknown 'affine'; choose one of auto, rigid, similarity",
        ),
        (["identify", str(campaign[0]), *cfg, "--frames", "each"], "--frames: unknown 'each'"),
        (["identify", str(campaign[0]), *cfg, "--frame", "none"], "--frame: the rows come from 2"),
    ]
    for args, needle in cases:
        _one_line_error(runner.invoke(app, args), needle, tmp_path, before)


def test_files_without_stations_keep_a_frame_each(nominal, campaign, tmp_path, runner):
    """Two campaigns' files without a station column: one frame per file by default."""
    ds = read_dataset(campaign[1])
    a = write_dataset(tmp_path / "camp_a.csv", ds.subset(np.arange(N)), make_meta())
    b = write_dataset(tmp_path / "camp_b.csv", ds.subset(np.arange(N, 2 * N)), make_meta())
    args = ["identify", str(a), str(b), "--config", str(nominal), "--out", str(tmp_path / "r.toml")]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--folds", "0", "--station-frame", "similarity"]
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    st = rep["stations"]
    assert st["source"] == "per-file" and set(st["frames"]) == {"camp_a", "camp_b"}
    rel = st["frames"]["camp_b"]["relative_to_default"]
    assert abs(rel["scale"] / SCALE_B - 1) < 2e-3
    assert np.abs(np.asarray(rel["translation_m"]) - OFFSET_B).max() < 0.5e-3
    assert rep["metrics"]["fit"]["physics"]["mae_mm"] < 0.05
