"""The report of a platform robot: its tilt in the coverage section, orientation errors beside
the position errors."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from cablecal.data.dataset import Dataset, write_dataset
from cablecal.report.coverage import platform_tilt_mrad
from cablecal.report.markup import rotation_rows


def _platform_file(tmp_path, tilt_rad: np.ndarray):
    """Rows whose platforms are turned by ``tilt_rad`` about x, then by 0.3 rad about z (a turn
    about the vertical tilts nothing)."""
    n = len(tilt_rad)
    rng = np.random.default_rng(0)
    target = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(0.2, 0.5, n)])
    c, s = np.cos(0.3), np.sin(0.3)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rot = []
    for a in tilt_rad:
        ca, sa = np.cos(a), np.sin(a)
        m = rz @ np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
        angle = np.arccos(np.clip((np.trace(m) - 1.0) / 2.0, -1.0, 1.0))
        axis = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
        rot.append(axis / (2.0 * np.sin(angle)) * angle)
    ds = Dataset(
        target_m=target,
        measured_m=target + 1e-3,
        payload_kg=np.full(n, 17.0),
        measured_rot_rad=np.array(rot),
    )
    return write_dataset(tmp_path / "platform_17kg.csv", ds, {"kind": "simulated"}), ds


@pytest.mark.fast
def test_tilt_is_the_platform_z_axis_angle_from_vertical(tmp_path):
    tilts = np.array([0.0, 0.05, 0.2, 0.4])
    _, ds = _platform_file(tmp_path, tilts)
    t = platform_tilt_mrad(ds)
    assert t["min"] == pytest.approx(0.0, abs=1e-5)
    assert t["max"] == pytest.approx(400.0, rel=1e-9)
    assert t["mean"] == pytest.approx(1e3 * tilts.mean(), rel=1e-9)
    assert platform_tilt_mrad(Dataset(ds.target_m, ds.measured_m)) is None  # a point mass


@pytest.mark.fast
def test_orientation_rows_only_where_the_data_carry_them():
    pos = {"method": "model", "by": "m", "n": 5, "mae_mm": 0.1}
    assert rotation_rows([pos]) == ""
    html = rotation_rows([pos, {**pos, "mae_rot_mrad": 0.042, "max_rot_mrad": 0.1}])
    assert "mae_rot_mrad" in html and "0.042" in html


@pytest.mark.fast
def test_report_of_platform_data_shows_its_tilt(tmp_path):
    from cablecal.cli import app

    path, _ = _platform_file(tmp_path, np.array([0.01, 0.1, 0.3]))
    out = tmp_path / "r.html"
    res = CliRunner().invoke(app, ["report", "--data", str(path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    page = out.read_text()
    m = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', page, re.S)
    cov = json.loads(m.group(1).replace("<\\/", "</"))["coverage"]["files"][0]
    assert cov["tilt_mrad"]["max"] == pytest.approx(300.0, rel=1e-9)
    assert "platform tilt (mrad: min / mean / max)" in page
