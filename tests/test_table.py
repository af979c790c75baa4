"""Correction tables: grid order, trilinear interpolation (Python and C), formats, grid choice."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from cablecal.deploy.export import build_table, interpolation_error, suggest_grid
from cablecal.deploy.table import (
    C_INTERP,
    C_INTERP4,
    grid_targets,
    interpolate,
    quadrilinear,
    read_table,
    table_to_text,
    trilinear,
    write_table,
)
from cablecal.errors import InputError

from .c_consumer import run_c_consumer
from .conftest import ROOT


class SmoothComp:
    """A stand-in compensator: a smooth command field (no training needed)."""

    def __init__(self, amp_m=0.02, lo=None, hi=None):
        self.amp = amp_m
        self.meta = {"train_lo_m": lo, "train_hi_m": hi}

    def command_m(self, t):
        t = np.asarray(t, float)
        e = self.amp * np.stack(
            [np.sin(t[:, 0]), np.cos(0.7 * t[:, 1]) * t[:, 2], 0.5 * t[:, 0] * t[:, 1]], 1
        )
        return t + e


@pytest.mark.fast
def test_grid_order_x_fastest():
    g = grid_targets(np.zeros(3), np.array([1.0, 2.0, 3.0]), (2, 3, 4))
    assert g.shape == (24, 3)
    np.testing.assert_allclose(g[0], [0, 0, 0])
    np.testing.assert_allclose(g[1], [1, 0, 0])  # x fastest
    np.testing.assert_allclose(g[2], [0, 1, 0])
    np.testing.assert_allclose(g[6], [0, 0, 1])
    np.testing.assert_allclose(g[-1], [1, 2, 3])


@pytest.mark.fast
def test_trilinear_exact_on_nodes_and_affine_fields():
    lo, hi, shape = np.array([-1.0, -2, 0]), np.array([3.0, 1, 1.2]), (5, 4, 3)
    g = grid_targets(lo, hi, shape)
    a = np.array([[1.0, 2, 3], [0.5, -1, 0], [2, 0, -3]])
    vals = g @ a + np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(trilinear(lo, hi, shape, vals, g), vals, atol=1e-12)
    p = np.random.default_rng(0).uniform(lo, hi, (200, 3))
    np.testing.assert_allclose(
        trilinear(lo, hi, shape, vals, p), p @ a + [0.1, 0.2, 0.3], atol=1e-12
    )
    # clamped outside the box
    out = trilinear(lo, hi, shape, vals, np.array([[10.0, 10, 10]]))
    np.testing.assert_allclose(out, (hi @ a + [0.1, 0.2, 0.3])[None], atol=1e-12)


def _table(shape=(9, 7, 5)):
    comp = SmoothComp(lo=[-3.0, -1.5, 0.0], hi=[3.0, 1.5, 1.2])
    from cablecal.sim.config import load_robot

    robot = load_robot(ROOT / "configs" / "default.toml")
    t = build_table(comp, robot, [-3.5, -1.5, 0], [3.5, 1.5, 1.2], shape, {"units": "m"})
    return comp, t


@pytest.mark.fast
def test_build_table_flags_extrapolation_and_has_cables():
    comp, t = _table()
    assert t.values.shape == (9 * 7 * 5, 10)
    assert t.extrapolated.sum() == 2 * 7 * 5  # x = +-3.5 lie beyond +-3.0 grown by 5 % (0.3 m)
    assert np.all(t.cables_m > 0.5)


def test_interpolation_error_falls_with_grid_and_suggestion_works():
    comp, coarse = _table((5, 4, 3))
    _, fine = _table((21, 13, 7))
    x_coarse = interpolation_error(comp, coarse)["max_mm"]
    x_fine = interpolation_error(comp, fine)["max_mm"]
    assert x_fine < x_coarse / 4
    sugg = suggest_grid((5, 4, 3), x_coarse, x_coarse / 16)
    _, t_s = _table(sugg)
    assert interpolation_error(comp, t_s)["max_mm"] <= x_coarse / 16


@pytest.mark.fast
@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_table_round_trip(tmp_path, fmt):
    _, t = _table()
    path = write_table(t, tmp_path / f"t.{fmt}", fmt)
    back = read_table(path)
    assert back.shape == t.shape
    np.testing.assert_allclose(back.command_m, t.command_m, atol=1e-9)
    np.testing.assert_allclose(back.lo_m, t.lo_m)
    if fmt == "json":
        doc = json.loads(path.read_text())
        assert doc["shape"] == [9, 7, 5] and doc["units"] == "m"
        assert sum(doc["extrapolated"]) == int(t.extrapolated.sum())


@pytest.mark.fast
def test_read_table_rejects_non_grid(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text(
        "target_x,target_y,target_z,command_x,command_y,command_z\n0,0,0,0,0,0\n"
        "1,0,0,1,0,0\n0,1,0,0,1,0\n"
    )
    with pytest.raises(InputError, match="regular grid"):
        read_table(p)
    p.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="not a cablecal table"):
        read_table(p)
    with pytest.raises(InputError, match="not found"):
        read_table(tmp_path / "missing.csv")


class SmoothComp4(SmoothComp):
    """A payload-aware stand-in: the smooth field grows (non-linearly) with the payload (kg)."""

    payload_aware = True

    def command_m(self, t, kg=None):
        t = np.asarray(t, float)
        s = 1.0 + 0.05 * np.asarray(kg, float) + 0.002 * np.asarray(kg, float) ** 2
        return t + (super().command_m(t) - t) * np.reshape(s, (-1, 1))


def _table4(shape=(5, 4, 3), payloads=(4.0, 8.0, 12.0, 20.0)):
    from cablecal.sim.config import load_robot

    robot = load_robot(ROOT / "configs" / "default.toml")
    comp = SmoothComp4(lo=[-3.0, -1.5, 0.0], hi=[3.0, 1.5, 1.2])
    box = ([-3.5, -1.5, 0], [3.5, 1.5, 1.2])
    return comp, build_table(comp, robot, *box, shape, {"units": "m"}, np.array(payloads))


@pytest.mark.fast
def test_4d_table_order_interpolation_and_round_trip(tmp_path):
    comp, t = _table4()
    n = 5 * 4 * 3
    assert t.values.shape == (4 * n, 11) and t.columns[3] == "payload_kg"
    np.testing.assert_allclose(t.values[:, 3], np.repeat([4.0, 8.0, 12.0, 20.0], n))
    np.testing.assert_allclose(t.target_m[n : 2 * n], t.target_m[:n])
    p = np.random.default_rng(3).uniform([-3.5, -1.5, 0], [3.5, 1.5, 1.2], (40, 3))
    v = t.command_m.reshape(4, n, 3)
    at8 = quadrilinear(t.lo_m, t.hi_m, t.shape, t.payloads_kg, t.command_m, p, 8.0)
    np.testing.assert_allclose(at8, trilinear(t.lo_m, t.hi_m, t.shape, v[1], p), atol=1e-12)
    at18 = interpolate(t, p, 18.0)  # 3/4 of the way from 12 to 20 kg
    lin = 0.25 * trilinear(t.lo_m, t.hi_m, t.shape, v[2], p)
    lin += 0.75 * trilinear(t.lo_m, t.hi_m, t.shape, v[3], p)
    np.testing.assert_allclose(at18, lin, atol=1e-12)
    np.testing.assert_allclose(interpolate(t, p, 99.0), interpolate(t, p, 20.0))  # clamped
    with pytest.raises(InputError, match="payload"):
        interpolate(t, p)
    check = interpolation_error(comp, t, points=500)
    assert "worst_payload_kg" in check and 4.0 <= check["worst_payload_kg"] <= 20.0
    for fmt in ("csv", "json"):
        back = read_table(write_table(t, tmp_path / f"t4.{fmt}", fmt))
        assert back.shape == t.shape and back.payloads_kg.tolist() == [4.0, 8.0, 12.0, 20.0]
        np.testing.assert_allclose(back.command_m, t.command_m, atol=1e-9)


@pytest.mark.fast
def test_read_table_rejects_unordered_payloads(tmp_path):
    _, t = _table4(shape=(2, 2, 2), payloads=(4.0, 8.0))
    text = table_to_text(t, "csv").splitlines()
    (tmp_path / "t.csv").write_text("\n".join([text[0], *text[9:], *text[1:9]]) + "\n")
    with pytest.raises(InputError, match="increasing payload"):
        read_table(tmp_path / "t.csv")


@pytest.mark.fast
def test_readme_holds_the_c_reference_functions():
    readme = (ROOT / "README.md").read_text()
    assert C_INTERP.strip() in readme and C_INTERP4.strip() in readme


@pytest.mark.fast
@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize("how", ["linear", "cubic"])
@pytest.mark.parametrize("four", [False, True], ids=["3d", "4d"])
def test_c_header_compiles_and_matches_python(tmp_path, four, how):
    kgs = (4.0, 8.0, 12.0, 20.0) + ((22.0,) if how == "cubic" else ())  # cubic: 4 of 5
    _, t = _table4(payloads=kgs) if four else _table()
    if how == "cubic":  # the header adds cablecal_command[4]_cubic, the table is read so
        t = dataclasses.replace(t, meta={**t.meta, "interpolation": "cubic"})
    rng = np.random.default_rng(1)
    pts = rng.uniform([-3.5, -1.5, 0], [3.5, 1.5, 1.2], (50, 3))
    kg = rng.uniform(2.0, 24.0, 50)  # between, on and beyond the grid payloads
    kg[:4] = [4.0, 12.0, 20.0, 10.0]
    call = "cablecal_command4(pts[i], kg[i], c);" if four else "cablecal_command(pts[i], c);"
    if how == "cubic":  # the trilinear function stays beside the cubic one
        call = call.replace("(", "_cubic(") + f" {call.replace('c)', 'lin)')} (void)lin;"
        call = "float lin[3]; " + call
    c_vals = run_c_consumer(tmp_path, t, pts, kg, call, "c", "%.7f")
    py_vals = interpolate(t, pts, kg.astype(np.float32).astype(float) if four else None)
    np.testing.assert_allclose(c_vals, py_vals, atol=2e-6)
