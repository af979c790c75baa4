"""Regions found from the data (``identify --regions``): a planted second tracker frame on one
side of a vertical plane is found (plane within 5 cm, offset within 0.5 mm) and used by
``evaluate`` and ``export``; a robot without a step keeps one frame; bad input is refused."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import tests.test_identify as _ti
from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.identify.regions import _similarity, search_planes
from cablecal.models.regions import Regions, straddling_points
from cablecal.models.sidecar import sidecar_of
from cablecal.sim.config import load_robot
from tests.test_identify import FIX, _one_line_error, _synthetic

nominal = _ti.nominal
ANGLE_DEG, OFFSET_M = 24.0, 0.10  # the planted plane: cos(a) x + sin(a) y = 0.10 m
SHIFT_M = np.array([1e-3, 0.0, -24e-3])  # the far side's readings: robot = measured + SHIFT_M
ROWS = 128


def _rows(robot, n: int, seed: int) -> Dataset:
    """n rows at 33 kg, in blocks of 48 rows with a seed each (the campaigns' draws)."""
    parts = [_synthetic(robot, min(48, n - k), 33.0, seed + k) for k in range(0, n, 48)]
    cat = lambda f: np.concatenate([getattr(d, f) for d in parts])  # noqa: E731
    return Dataset(cat("target_m"), cat("measured_m"), cat("payload_kg"))


def _far_side(target_m: np.ndarray) -> np.ndarray:
    a = math.radians(ANGLE_DEG)
    return target_m[:, :2] @ [math.cos(a), math.sin(a)] > OFFSET_M


@pytest.fixture(scope="module")
def campaigns(nominal, tmp_path_factory):
    """``planted``: 128 rows at 33 kg, those beyond the plane read in a frame shifted by
    SHIFT_M; ``plain``: as many rows of one frame (the same compiled programs)."""
    robot = load_robot(nominal)
    d = tmp_path_factory.mktemp("regions")
    ds = _rows(robot, ROWS, 21)
    far = _far_side(ds.target_m)
    planted = Dataset(ds.target_m, ds.measured_m - far[:, None] * SHIFT_M, ds.payload_kg)
    plain = _rows(robot, ROWS, 23)
    return (
        write_dataset(d / "planted.csv", planted, make_meta()),
        write_dataset(d / "plain.csv", plain, make_meta()),
    )


def _identify(runner, nominal, data, out, *extra):
    args = ["identify", str(data), "--config", str(nominal), "--out", str(out), "--json"]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--folds", "2", "--station-frame", "rigid"]
    res = runner.invoke(app, [*args, *extra])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def planted(nominal, campaigns, tmp_path_factory):
    from typer.testing import CliRunner

    out = tmp_path_factory.mktemp("reg-ident") / "robot.toml"
    return out, _identify(CliRunner(), nominal, campaigns[0], out, "--regions", "auto")


def test_regions_find_the_planted_plane_and_frame(planted):
    _, rep = planted
    reg = rep["regions"]
    cv = reg["cv_physics_mae_mm"]
    print(f"regions: {reg['plane']['equation']}; CV {cv}; search {reg['search']}")
    assert reg["kept"] and reg["count"] == 2 and reg["station_frame"] == "rigid"
    assert cv["regions"] < 0.05 < 1.0 < cv["one_frame"]  # tracker noise vs the step
    found = Regions.from_dict(reg["plane"])
    # the planted plane's segment across the rows' box, measured from the found plane
    a = math.radians(ANGLE_DEG)
    n, t = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    ends = [OFFSET_M * n + s * t for s in np.linspace(-1.4, 1.4, 29)]  # |y| <= 1.3 m
    ends = np.array([e for e in ends if abs(e[1]) <= 1.3 and abs(e[0]) <= 3.2])
    dist = np.abs(ends @ np.asarray(found.normal[:2]) - found.offsets_m[0])
    print(f"plane distance over the workspace: max {dist.max() * 1e3:.1f} mm")
    assert dist.max() < 0.05
    frames = reg["frames"]
    far = found.labels[1] if found.normal[0] > 0 else found.labels[0]  # the side beyond it
    near = next(k for k in frames if k != far)
    rn, tn = np.asarray(frames[near]["rotation"]), np.asarray(frames[near]["translation_m"])
    rf, tf = np.asarray(frames[far]["rotation"]), np.asarray(frames[far]["translation_m"])
    shift = rn.T @ (tf - tn)  # the far side's frame relative to the near side's
    print(f"offset {np.round(shift * 1e3, 4)} mm, planted {SHIFT_M * 1e3} mm")
    assert np.abs(shift - SHIFT_M).max() < 0.5e-3
    assert np.abs(rn.T @ rf - np.eye(3)).max() < 1e-3
    assert frames[far]["se"]["tz"] > 0  # standard errors come with the frames


def test_evaluate_and_export_read_each_side_in_its_frame(planted, campaigns, runner):
    toml, _ = planted
    side = json.loads(sidecar_of(toml).read_text())
    assert side["physics"]["regions"]["labels"] == ["region1", "region2"]
    ev = runner.invoke(app, ["evaluate", str(toml), str(campaigns[0]), "--json"])
    assert ev.exit_code == 0, ev.output
    assert json.loads(ev.stdout)["physics"]["mae_mm"] < 0.05  # each row by its region's frame
    out = toml.parent / "m"
    args = ["fit", str(campaigns[0]), "--physics", str(toml), "--out", str(out), "--samples"]
    # 16-16 and the default 5 networks on 20 rows: the training programs of test_train's 20-row
    # fits (and test_stations' fit on its physics)
    res = runner.invoke(app, [*args, "20", "--hidden", "16,16", "--epochs", "30"])
    assert res.exit_code == 0, res.output
    table = toml.parent / "t.json"
    args = ["export", str(out), "--out", str(table), "--format", "json", "--grid", "8,5,3"]
    ex = runner.invoke(app, [*args, "--json"])
    assert ex.exit_code == 0, ex.output
    summary = json.loads(ex.stdout)
    doc = json.loads(table.read_text())
    flag = np.asarray(doc["region_boundary"], bool)
    pts = np.asarray(doc["rows"])[:, :3]
    found = Regions.from_dict(side["physics"]["regions"])
    step = (np.asarray(doc["hi_m"]) - np.asarray(doc["lo_m"])) / (np.array([8, 5, 3]) - 1)
    reach = np.linalg.norm(step[:2])  # a flagged corner is within one cell of the plane
    dist = np.abs(pts @ np.asarray(found.normal) - found.offsets_m[0])
    assert flag.any() and np.all(dist[flag] <= reach) and not flag[dist > reach].any()
    assert summary["region_boundary_cells"] > 0
    assert any("region" in w for w in summary["warnings"])
    # away from the plane the table's command is the physics' own correction on that side
    cmd = np.asarray(doc["rows"])[:, 3:6]
    off = (cmd - pts)[~flag]
    assert np.ptp(off[:, 2]) > 0.015  # the 24 mm step shows between the sides


def test_init_keeps_the_regions(planted, campaigns, tmp_path, runner):
    """identify --init of a robot with regions re-estimates EA on 20 rows read in their
    regions' frames, and the written physics keeps the regions."""
    toml, _ = planted
    out = tmp_path / "r20.toml"
    args = ["identify", str(campaigns[0]), "--init", str(toml), "--free", "ea", "--out", str(out)]
    res = runner.invoke(app, [*args, "--samples", "20", "--folds", "0", "--json"])
    assert res.exit_code == 0, res.output
    old = json.loads(sidecar_of(toml).read_text())["physics"]
    new = json.loads(sidecar_of(out).read_text())["physics"]
    assert new["regions"] == old["regions"] and new["stations"] == old["stations"]
    ev = runner.invoke(app, ["evaluate", str(out), str(campaigns[0]), "--json"])
    assert json.loads(ev.stdout)["physics"]["mae_mm"] < 0.05


def test_a_fixed_count_is_kept_and_printed(nominal, campaigns, tmp_path, runner):
    """``--regions 2`` keeps the split without CV; the table output names it."""
    args = [
        "identify",
        str(campaigns[0]),
        "--config",
        str(nominal),
        "--out",
        str(tmp_path / "r.toml"),
    ]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--folds", "0", "--regions", "2"]
    res = runner.invoke(app, [*args, "--station-frame", "rigid"])  # the fixture's programs
    assert res.exit_code == 0, res.output
    assert "regions (2): kept" in res.stdout and "CV physics MAE - mm" in res.stdout
    side = json.loads(sidecar_of(tmp_path / "r.toml").read_text())
    assert side["regions"]["station_frame_by"] == "given"
    assert side["physics"]["regions"]["labels"] == ["region1", "region2"]


def test_a_robot_without_a_step_keeps_one_frame(nominal, campaigns, tmp_path, runner):
    rep = _identify(runner, nominal, campaigns[1], tmp_path / "r.toml", "--regions", "auto")
    reg = rep["regions"]
    print(f"plain: CV {reg['cv_physics_mae_mm']}, paired {reg['cv_paired']}")
    assert not reg["kept"] and reg["count"] == 1
    side = json.loads(sidecar_of(tmp_path / "r.toml").read_text())
    assert "regions" not in side["physics"] and "stations" not in side["physics"]


def test_search_recovers_a_planted_similarity():
    """The search alone (no identification): one side of a plane read through a similarity."""
    rng = np.random.default_rng(4)
    q = rng.uniform([-3.2, -1.3, 0.1], [3.2, 1.3, 1.1], (300, 3))
    far = _far_side(q)
    p = q.copy()
    p[far] = 0.98 * q[far] + SHIFT_M
    p += rng.normal(0, 20e-6, p.shape)
    regions, info = search_planes(q, p, q, 2, 0)
    assert info["proxy_split_mm"] < 0.05 < 1.0 < info["proxy_one_mm"]
    assert abs(regions.angle_deg % 180 - ANGLE_DEG) < 1.0
    s, rot, t = _similarity(far[None].astype(float), q, p)
    assert abs(s[0] - 0.98) < 1e-4 and np.abs(t[0] - SHIFT_M).max() < 1e-4


@pytest.mark.fast
def test_side_frames_start_at_the_registration_onto_the_predicted_points():
    """Each side's start frame registers its measured points onto the reference points given
    (the one-frame physics' predictions), not onto the targets: with the points the robot
    reached as the reference, the far side's start is its planted frame."""
    from types import SimpleNamespace

    from cablecal.identify.stations import station_start

    rng = np.random.default_rng(6)
    reached = rng.uniform([-3.2, -1.3, 0.1], [3.2, 1.3, 1.1], (80, 3))
    target = reached + rng.normal(0, 0.02, reached.shape)  # the robot misses by ~20 mm
    far = _far_side(reached)
    measured = reached.copy()
    measured[far] -= SHIFT_M  # robot = measured + SHIFT_M on the far side
    rows = SimpleNamespace(target_m=target, measured_m=measured)
    labels = np.where(far, "region2", "region1")
    got = station_start(rows, labels, "regions", "rigid", True, reference_m=reached)
    raw = station_start(rows, labels, "regions", "rigid", True)
    k = got.labels.index("region2")
    np.testing.assert_allclose(got.rotation0[k], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(got.translation0_m[k], SHIFT_M, atol=1e-12)
    assert np.abs(raw.translation0_m[k] - SHIFT_M).max() > 1e-3  # the targets' misses pull it
    # a CV fold's start sees only its training rows (``use``): rows moved by 1 m elsewhere
    # leave it where it was
    moved = SimpleNamespace(target_m=target, measured_m=measured + (np.arange(80) < 10)[:, None])
    use = np.arange(80) >= 10
    fold = station_start(moved, labels, "regions", "rigid", True, reference_m=reached, use=use)
    np.testing.assert_allclose(fold.translation0_m[k], SHIFT_M, atol=1e-12)
    np.testing.assert_allclose(fold.rotation0, got.rotation0, atol=1e-12)


@pytest.mark.fast
def test_regions_and_straddling_cells():
    r = Regions.vertical(0.0, [0.25])
    assert r.label_of(np.array([[0.0, 0, 0], [0.3, 0, 0]])).tolist() == ["region1", "region2"]
    assert Regions.from_dict(json.loads(json.dumps(r.to_dict()))) == r
    flag, cells = straddling_points(r, np.zeros(3), np.ones(3), (5, 2, 2))  # x at 0, .25, ...
    x = np.tile(np.linspace(0, 1, 5), 4)
    assert cells == 1 and flag.tolist() == list((x > 0.2) & (x < 0.6))


def test_region_refusals(nominal, campaigns, tmp_path, runner):
    robot = load_robot(nominal)
    few = write_dataset(tmp_path / "few.csv", _synthetic(robot, 15, 33.0, 5), make_meta())
    ds = _synthetic(robot, 24, 33.0, 6)
    st = write_dataset(
        tmp_path / "st.csv",
        Dataset(ds.target_m, ds.measured_m, ds.payload_kg, station=np.repeat(["A", "B"], 12)),
        make_meta(),
    )
    before = sorted(tmp_path.iterdir())
    base = ["identify", "--config", str(nominal), "--out", str(tmp_path / "r.toml")]
    cases = [
        ([str(few), "--regions", "auto"], "too few for 2 regions"),
        ([str(st), "--regions", "auto"], "already have station frames"),
        ([str(campaigns[1]), "--regions", "7"], "number of regions 2-4"),
        ([str(campaigns[1]), "--regions", "auto", "--folds", "0"], "needs folds >= 2"),
    ]
    for extra, needle in cases:
        res = runner.invoke(app, [*base[:1], *extra, *base[1:]])
        _one_line_error(res, needle, tmp_path, before)
