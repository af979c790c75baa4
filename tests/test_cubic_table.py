"""Cubic tables (``export --interpolation cubic``): the 4-point Lagrange cubics reproduce cubic
fields exactly where trilinear does not, their error falls as the fourth power of the grid step,
the metadata key round-trips (absent for linear), export's check and grid growth read the table
as it says, and the CLI writes and verify reads such a table. The C header's cubic functions
against the Python are in ``test_table.py`` (commands) and here (orientation columns)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.deploy.cubic import lagrange_weights, quadricubic, tricubic
from cablecal.deploy.export import interpolation_error, suggest_grid
from cablecal.deploy.table import (
    Table,
    grid_targets,
    interpolate,
    interpolate_rotation,
    quadrilinear,
    read_table,
    table_to_text,
    trilinear,
    write_table,
)
from cablecal.errors import InputError

from .c_consumer import run_c_consumer
from .conftest import ROOT

LO, HI = np.array([-1.0, -2.0, 0.0]), np.array([2.0, 1.0, 1.5])
MODEL = ROOT / "tests" / "fixtures" / "models_0_1_0" / "plain"


def _cubic_field(p: np.ndarray) -> np.ndarray:
    """A field of degree 3 along every axis (mixed terms included), two columns."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return np.stack([x**3 - 2 * y**2 * z + x * y * z + 0.5, z**3 * y**3 - x**2 * y + 1.0], 1)


def _smooth_field(p: np.ndarray) -> np.ndarray:
    return (np.sin(2 * p[:, 0]) * np.cos(p[:, 1]) * np.exp(0.3 * p[:, 2]))[:, None]


def _points(n: int = 400, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(LO, HI, (n, 3))


@pytest.mark.fast
def test_cubic_reproduces_a_cubic_field_where_trilinear_does_not():
    shape = (6, 5, 4)  # 4 nodes on z: every cell is an edge cell there
    vals = _cubic_field(grid_targets(LO, HI, shape))
    p = _points()
    np.testing.assert_allclose(tricubic(LO, HI, shape, vals, p), _cubic_field(p), atol=1e-12)
    assert np.abs(trilinear(LO, HI, shape, vals, p) - _cubic_field(p)).max() > 0.1
    g = grid_targets(LO, HI, shape)  # the nodes themselves, and clamped outside the box
    np.testing.assert_allclose(tricubic(LO, HI, shape, vals, g), vals, atol=1e-12)
    out = tricubic(LO, HI, shape, vals, np.array([[9.0, -9.0, 9.0]]))
    np.testing.assert_allclose(out, _cubic_field(np.array([[2.0, -2.0, 1.5]])), atol=1e-12)


@pytest.mark.fast
def test_cubic_error_falls_as_the_fourth_power_of_the_step_trilinear_as_the_square():
    p = _points(600, seed=1)
    err = {"cubic": [], "linear": []}
    for n in (9, 17, 33):
        shape = (n, n, n)
        vals = _smooth_field(grid_targets(LO, HI, shape))
        for how, fn in (("cubic", tricubic), ("linear", trilinear)):
            err[how].append(np.abs(fn(LO, HI, shape, vals, p) - _smooth_field(p)).max())
    cubic, linear = np.array(err["cubic"]), np.array(err["linear"])
    assert np.all(cubic[:-1] / cubic[1:] > 10)  # 16 for h^4 (per halving of the step)
    assert np.all((linear[:-1] / linear[1:] > 3) & (linear[:-1] / linear[1:] < 5.5))  # 4: h^2
    assert cubic[-1] < linear[-1] / 50


@pytest.mark.fast
def test_lagrange_weights_degrade_to_quadratic_and_linear_on_short_axes():
    q = np.linspace(-0.5, 2.5, 13)  # beyond both ends too: clamped
    for n, degree in ((2, 1), (3, 2), (4, 3), (7, 3)):
        nodes = np.arange(n, dtype=float) ** 1.5  # uneven nodes (the payload axis)
        start, w = lagrange_weights(nodes, q * (nodes[-1] / 2))
        assert w.shape == (13, min(n, 4))
        np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
        u = np.clip(q * (nodes[-1] / 2), nodes[0], nodes[-1])
        xs = nodes[start[:, None] + np.arange(w.shape[1])]
        np.testing.assert_allclose((w * xs**degree).sum(1), u**degree, atol=1e-9)
    shape, vals = (2, 2, 2), _cubic_field(grid_targets(LO, HI, (2, 2, 2)))
    p = _points(50)  # two nodes per axis: cubic is trilinear
    np.testing.assert_allclose(
        tricubic(LO, HI, shape, vals, p), trilinear(LO, HI, shape, vals, p), atol=1e-12
    )


@pytest.mark.fast
def test_quadricubic_is_cubic_in_the_payload_between_uneven_grid_payloads():
    shape, kg = (5, 4, 4), np.array([4.0, 8.0, 12.0, 20.0, 25.0])
    g = grid_targets(LO, HI, shape)
    field = lambda p, m: _cubic_field(p) * (1 + 0.1 * m - 0.003 * m**2 + 1e-4 * m**3)  # noqa: E731
    vals = np.concatenate([field(g, m) for m in kg])
    p, m = _points(60), np.random.default_rng(4).uniform(4.0, 25.0, 60)
    want = field(p, m[:, None])
    np.testing.assert_allclose(quadricubic(LO, HI, shape, kg, vals, p, m), want, atol=1e-9)
    assert np.abs(quadrilinear(LO, HI, shape, kg, vals, p, m) - want).max() > 1e-3
    at12 = quadricubic(LO, HI, shape, kg, vals, p, 12.0)
    np.testing.assert_allclose(at12, tricubic(LO, HI, shape, vals[2 * len(g) : 3 * len(g)], p))
    np.testing.assert_allclose(  # clamped to the grid payloads
        quadricubic(LO, HI, shape, kg, vals, p, 99.0), quadricubic(LO, HI, shape, kg, vals, p, 25.0)
    )


def _table(how: str = "cubic", four: bool = False, shape=(6, 5, 4)) -> Table:
    g = grid_targets(LO, HI, shape)
    kg = np.array([5.0, 10.0, 20.0, 30.0]) if four else None
    t = np.tile(g, (4, 1)) if four else g
    n = len(t)
    cmd = t + 1e-3 * _cubic_field(t)[:, :1]
    rot = 1e-3 * np.concatenate([_cubic_field(t), np.sin(t[:, :1])], axis=1)
    meta = {"units": "m"} | ({"interpolation": how} if how != "linear" else {})
    return Table(LO, HI, shape, t, cmd, np.ones((n, 4)), np.zeros(n, bool), meta, kg, None, rot)


@pytest.mark.fast
@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_the_interpolation_key_round_trips_and_is_absent_for_linear(tmp_path, fmt):
    t = _table()
    path = write_table(t, tmp_path / f"t.{fmt}", fmt)
    doc = json.loads((tmp_path / "t.csv.json" if fmt == "csv" else path).read_text())
    assert doc["interpolation"] == "cubic"
    back = read_table(path)
    assert back.interpolation == "cubic"
    p = _points(30)
    np.testing.assert_allclose(interpolate(back, p), tricubic(LO, HI, t.shape, t.command_m, p))
    rot = tricubic(LO, HI, t.shape, t.rotation_rad, p)
    np.testing.assert_allclose(interpolate_rotation(back, p), rot, atol=1e-12)
    plain = write_table(_table("linear"), tmp_path / f"p.{fmt}", fmt)
    doc = json.loads((tmp_path / "p.csv.json" if fmt == "csv" else plain).read_text())
    assert "interpolation" not in doc and read_table(plain).interpolation == "linear"
    assert "CUBIC" not in table_to_text(_table("linear"), "c")


@pytest.mark.fast
@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_an_unknown_interpolation_in_a_table_is_refused_naming_the_key(tmp_path, fmt):
    path = write_table(_table(), tmp_path / f"t.{fmt}", fmt)
    doc_path = tmp_path / "t.csv.json" if fmt == "csv" else path
    doc = json.loads(doc_path.read_text())
    doc["interpolation"] = "quintic"
    doc_path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match='"interpolation": "quintic"') as err:
        read_table(path)
    assert "\n" not in str(err.value) and "cubic" in str(err.value)


class CubicComp:
    """A stand-in compensator whose command field is a cubic polynomial."""

    def __init__(self) -> None:
        self.meta: dict = {}

    def command_m(self, t):
        t = np.asarray(t, float)
        return t + 1e-2 * _cubic_field(t)[:, [0, 1, 0]]


@pytest.mark.fast
def test_export_check_and_grid_growth_read_the_table_as_it_says():
    from cablecal.deploy.export import build_table
    from cablecal.sim.config import load_robot

    robot, comp = load_robot(ROOT / "configs" / "default.toml"), CubicComp()
    lin = build_table(comp, robot, LO, HI, (5, 5, 4), {"units": "m"})
    cub = dataclasses.replace(lin, meta={**lin.meta, "interpolation": "cubic"})
    e_lin, e_cub = interpolation_error(comp, lin), interpolation_error(comp, cub)
    assert e_lin["max_mm"] > 1.0 and e_cub["max_mm"] < 1e-9  # the cubic field: exact
    # the suggested grid: error ~ h^2 (linear) or h^4 (cubic): 16x too large needs 4x / 2x
    assert suggest_grid((5, 5, 4), 1.6, 0.1) == (20, 20, 15)
    assert suggest_grid((5, 5, 4), 1.6, 0.1, order=4) == (11, 11, 8)


@pytest.mark.fast
@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize("four", [False, True], ids=["3d", "4d"])
def test_the_c_header_s_cubic_orientation_matches_python(tmp_path, four):
    t = _table(four=four, shape=(6, 5, 3))
    rng = np.random.default_rng(2)
    pts = rng.uniform(LO - 0.2, HI + 0.2, (20, 3))  # inside and clamped
    kg = rng.uniform(2.0, 33.0, 20)
    call = "cablecal_command(pts[i], c); cablecal_command_cubic(pts[i], c); "  # all four
    call += "cablecal_rotation(pts[i], w); cablecal_rotation_cubic(pts[i], w);"
    if four:
        call = call.replace("(pts[i], ", "(pts[i], kg[i], ").replace("_cubic(", "4_cubic(")
        call = call.replace("command(", "command4(").replace("rotation(", "rotation4(")
    c_vals = run_c_consumer(tmp_path, t, pts, kg, call, "w", "%.9e")
    at = (kg.astype(np.float32).astype(float),) if four else ()
    np.testing.assert_allclose(c_vals, interpolate_rotation(t, pts, *at), atol=2e-8)


@pytest.mark.fast
def test_export_refuses_an_unknown_interpolation_in_one_line_writing_nothing(runner, tmp_path):
    out = tmp_path / "t.csv"
    res = runner.invoke(app, ["export", str(MODEL), "--out", str(out), "--grid", "3,3,2",
                              "--interpolation", "quintic"])  # fmt: skip
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--interpolation" in lines[0] and "cubic" in lines[0]
    assert list(tmp_path.iterdir()) == []


def _export_both(runner, tmp_path, grid: str = "5,5,4"):
    """``export --interpolation cubic`` and the linear export of the same grid, checked."""
    out = tmp_path / "t.csv"
    args = ["export", str(MODEL), "--out", str(out), "--grid", grid, "--interpolation", "cubic"]
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["interpolation"] == "cubic" and rep["grid"] == [int(n) for n in grid.split(",")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv", "t.csv.json"]
    assert json.loads((tmp_path / "t.csv.json").read_text())["interpolation"] == "cubic"
    linear = tmp_path / "lin.csv"
    res = runner.invoke(app, [*args[:2], "--out", str(linear), *args[4:6], "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["interp_max_mm"] > rep["interp_max_mm"]  # the same grid
    assert "interpolation" not in json.loads((tmp_path / "lin.csv.json").read_text())
    assert out.read_text() == linear.read_text()  # the same rows, read two ways
    return out, linear


@pytest.mark.fast
def test_cli_export_cubic_then_verify_reads_it_as_cubic(runner, tmp_path, monkeypatch):
    """The CLI end to end, the simulator replaced by a fixed error field (the closed loop
    itself is the slow test below): verify interpolates the table by cubics."""
    import cablecal.deploy.verify as verify
    from cablecal.sim.settle import ReachResult

    out, linear = _export_both(runner, tmp_path, "3,3,2")
    seen = []

    def spy(t, points_m, payload_kg=None):
        seen.append(t.interpolation)
        return interpolate(t, points_m, payload_kg)

    def field_robot(robot, commands, payload_kg, **_):
        c = np.asarray(commands, np.float64)
        rest = c + 1e-3 * np.sin(3 * c)
        return ReachResult(rest, np.ones(len(c), bool), np.zeros(len(c), int))

    monkeypatch.setattr(verify, "interpolate", spy)
    monkeypatch.setattr(verify, "reach", field_robot)
    res = runner.invoke(app, ["verify", str(out), "--samples", "8", "--json"])
    assert res.exit_code == 0, res.output
    ver = json.loads(res.stdout)
    assert ver["table_interpolation"] == "cubic" and ver["n"] == 8 and seen == ["cubic"]
    res = runner.invoke(app, ["verify", str(linear), "--samples", "8", "--json"])
    assert res.exit_code == 0, res.output
    assert "table_interpolation" not in json.loads(res.stdout) and seen[-1] == "linear"
    assert json.loads(res.stdout)["table"]["mae_mm"] != ver["table"]["mae_mm"]


@pytest.mark.slow
def test_cli_export_cubic_then_verify_closes_the_loop(runner, tmp_path):
    out, _ = _export_both(runner, tmp_path)
    res = runner.invoke(app, ["verify", str(out), "--samples", "8", "--json"])
    assert res.exit_code == 0, res.output
    ver = json.loads(res.stdout)
    assert ver["table_interpolation"] == "cubic" and ver["n"] + ver["unsettled"] == 8
    assert ver["table"]["mae_mm"] < ver["uncompensated"]["mae_mm"]
