"""Versions: one version source, the changelog, and the format version of every artefact.

A newer ``format_version`` than this cablecal knows is refused in one line naming both
versions; artefacts of cablecal 0.1.0 (``tests/fixtures/files_0_1_0``, ``models_0_1_0``; no
``format_version``) are format 1 and still load.
"""

from __future__ import annotations

import importlib.metadata
import json
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cablecal import __version__
from cablecal.cli import app
from cablecal.deploy.table import Table, grid_targets, read_table, table_sidecar, write_table
from cablecal.errors import InputError
from cablecal.formats import FORMAT_VERSIONS, check_format_version, stamp
from cablecal.models.modeldir import read_model_json, save_model_dir
from cablecal.models.sidecar import read_sidecar, sidecar_of

ROOT = Path(__file__).resolve().parents[1]
OLD = ROOT / "tests" / "fixtures" / "files_0_1_0"
OLD_MODEL = ROOT / "tests" / "fixtures" / "models_0_1_0" / "plain"
EXAMPLE = ROOT / "datasets" / "example_17kg.csv"
SEMVER = r"\d+\.\d+\.\d+"


def _newer(path: Path, kind: str) -> None:
    """Rewrite the JSON at ``path`` as a format one newer than this cablecal knows."""
    doc = json.loads(path.read_text())
    doc.update(format_version=FORMAT_VERSIONS[kind] + 1, cablecal_version="9.0.0")
    path.write_text(json.dumps(doc))


def _refusal(kind: str) -> str:
    """The one-line refusal of a too-new artefact names both format versions and cablecals."""
    n = FORMAT_VERSIONS[kind]
    return (
        rf"format {n + 1} \(written by cablecal 9\.0\.0\) is newer than cablecal "
        rf"{re.escape(__version__)} reads \(format {n}\)"
    )


@pytest.mark.fast
def test_version_has_one_source():
    """``cablecal --version``, ``cablecal.__version__`` and the installed metadata agree; the
    version is pyproject's dynamic attribute (no second copy)."""
    assert re.fullmatch(SEMVER, __version__)
    out = CliRunner().invoke(app, ["--version"])
    assert out.exit_code == 0 and out.stdout.strip() == f"cablecal {__version__}"
    assert importlib.metadata.version("cablecal") == __version__, "reinstall: pip install -e ."
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and project["project"]["dynamic"] == ["version"]
    dynamic = project["tool"]["setuptools"]["dynamic"]["version"]
    assert dynamic == {"attr": "cablecal.__version__"}


@pytest.mark.fast
def test_changelog_has_unreleased_then_this_version():
    """CHANGELOG.md (Keep a Changelog): Unreleased on top, then this version, dated, and
    the releases in decreasing order down to 0.1.0."""
    text = (ROOT / "CHANGELOG.md").read_text()
    heads = re.findall(r"^## \[([^\]]+)\](.*)$", text, flags=re.M)
    assert heads[0][0] == "Unreleased"
    assert heads[1][0] == __version__ and re.fullmatch(r" - \d{4}-\d{2}-\d{2}", heads[1][1])
    versions = [tuple(map(int, v.split("."))) for v, _ in heads[1:]]
    assert versions == sorted(versions, reverse=True) and versions[-1] == (0, 1, 0)


@pytest.mark.fast
def test_check_format_version():
    assert check_format_version({}, "model", "m.json") == 1  # older artefacts: format 1
    assert check_format_version({"format_version": 2}, "model", "m.json") == 2
    assert stamp("table", 1) == {"cablecal_version": __version__, "format_version": 1}
    for bad in (0, "2", 1.5, True, None):
        with pytest.raises(InputError, match="'format_version' must be a whole number"):
            check_format_version({"format_version": bad}, "table", "t.json")
    with pytest.raises(InputError, match=r"^t\.json: correction table format 3 .*format 2\)"):
        check_format_version({"format_version": 3}, "table", "t.json")


@pytest.mark.fast
def test_model_directory_format(tmp_path):
    """Written: format ``cablecal-model/2``, format_version 2 and the cablecal version. The 0.1.0
    directory (``cablecal-model/1``, no format_version) reads as format 1; a newer one is
    refused by every command that reads it, in one line."""
    from cablecal.models.modeldir import load_compensator

    old = read_model_json(OLD_MODEL)
    assert old["format"] == "cablecal-model/1" and "format_version" not in old
    comp = load_compensator(OLD_MODEL)
    meta = {k: v for k, v in old.items() if k not in ("format", "weights_sha256")}
    save_model_dir(tmp_path / "m", meta, comp.params, comp.post, {})
    new = read_model_json(tmp_path / "m")
    assert new["format"] == f"cablecal-model/{FORMAT_VERSIONS['model']}"
    assert new["format_version"] == FORMAT_VERSIONS["model"] == 2
    assert new["cablecal_version"] == __version__
    _newer(tmp_path / "m" / "model.json", "model")
    with pytest.raises(InputError, match=_refusal("model")):
        load_compensator(tmp_path / "m")
    out = CliRunner().invoke(app, ["evaluate", str(tmp_path / "m"), str(EXAMPLE)])
    assert out.exit_code == 1
    assert re.fullmatch(r"error: \S+model\.json: model directory " + _refusal("model") + r".*\n",
                        out.stderr)  # fmt: skip
    (tmp_path / "m" / "model.json").write_text(json.dumps({**new, "format": "cablecal-model/x"}))
    with pytest.raises(InputError, match=r"not a cablecal model\.json \(key 'format'"):
        read_model_json(tmp_path / "m")


def _table(payloads: bool = False) -> Table:
    lo, hi, shape = np.zeros(3), np.ones(3), (2, 2, 2)
    target = grid_targets(lo, hi, shape)
    kg = None if not payloads else np.array([5.0, 17.0])
    if payloads:
        target = np.tile(target, (2, 1))
    n = len(target)
    meta = {"model_hash": "abc", "units": "m"}
    return Table(
        lo, hi, shape, target, target + 0.001, np.ones((n, 4)), np.zeros(n, bool), meta, kg
    )


@pytest.mark.fast
@pytest.mark.parametrize("payloads", [False, True])
def test_tables_record_their_format(tmp_path, payloads):
    """JSON: the keys; CSV: its bare columns, the keys in ``table.csv.json``; C: two macros."""
    t = _table(payloads)
    js = json.loads(write_table(t, tmp_path / "t.json", "json").read_text())
    assert (
        js["format_version"] == 1 and js["cablecal_version"] == __version__  # position only
    )
    csv = write_table(t, tmp_path / "t.csv", "csv")
    assert csv.read_text().startswith("target_x,target_y,target_z,")
    side = json.loads(table_sidecar(csv).read_text())
    assert table_sidecar(csv).name == "t.csv.json"
    assert side["kind"] == "cablecal.table" and side["model_hash"] == "abc"
    assert side["format_version"] == 1 and side["cablecal_version"] == __version__
    assert side["columns"] == t.columns and side["shape"] == [2, 2, 2]
    assert (side.get("payloads_kg") is not None) == payloads
    header = write_table(t, tmp_path / "t.h", "c").read_text()
    assert f'#define CABLECAL_VERSION "{__version__}"\n' in header
    assert "#define CABLECAL_FORMAT_VERSION 1\n" in header  # position only: format 1
    for path in (tmp_path / "t.json", csv):  # both read back
        np.testing.assert_allclose(read_table(path).command_m, t.command_m, atol=1e-9)


@pytest.mark.fast
def test_newer_table_is_refused(tmp_path):
    t = _table()
    js = write_table(t, tmp_path / "t.json", "json")
    csv = write_table(t, tmp_path / "t.csv", "csv")
    _newer(js, "table")
    _newer(table_sidecar(csv), "table")
    for path, where in ((js, js), (csv, table_sidecar(csv))):
        with pytest.raises(InputError, match=re.escape(str(where)) + ": correction table "):
            read_table(path)
        with pytest.raises(InputError, match=_refusal("table")):
            read_table(path)
    table_sidecar(csv).unlink()  # a CSV without its sidecar: format 1
    assert read_table(csv).shape == (2, 2, 2)


@pytest.mark.fast
def test_old_tables_still_load():
    """The 0.1.0 tables (no format_version, no CSV sidecar) read as before, the same rows."""
    js, csv = read_table(OLD / "table.json"), read_table(OLD / "table.csv")
    assert "format_version" not in js.meta and js.meta["cablecal_version"] == "0.1.0"
    assert not table_sidecar(OLD / "table.csv").exists()
    assert js.shape == csv.shape == (3, 3, 2)
    np.testing.assert_allclose(js.command_m, csv.command_m, atol=1e-9)
    np.testing.assert_allclose(js.cables_m, csv.cables_m, atol=1e-9)


@pytest.mark.fast
def test_identify_sidecar_format(tmp_path):
    """The 0.1.0 sidecar reads as format 1 (its physics loads); a newer one is refused where a
    robot config is read: the physics, the prior, the report."""
    from cablecal.models.physics import load_physics

    old = read_sidecar(OLD / "robot.toml")
    assert "format_version" not in old and check_format_version(old, "identify", "x") == 1
    phys, _ = load_physics(OLD / "robot.toml")
    assert phys.deviations["winch_scale"].shape == (4,)
    robot = tmp_path / "robot.toml"
    shutil.copy(OLD / "robot.toml", robot)
    shutil.copy(OLD / "robot.toml.json", sidecar_of(robot))
    _newer(sidecar_of(robot), "identify")
    with pytest.raises(InputError, match=_refusal("identify")):
        read_sidecar(robot)
    out = CliRunner().invoke(app, ["evaluate", str(robot), str(EXAMPLE)])
    assert (
        out.exit_code == 1
        and "identify sidecar " + f"format {FORMAT_VERSIONS['identify'] + 1}" in out.stderr
    )
    assert len(out.stderr.strip().splitlines()) == 1
    out = CliRunner().invoke(app, ["report", str(robot), "--out", str(tmp_path / "r.html")])
    assert out.exit_code == 1 and re.search(_refusal("identify"), out.stderr), out.stderr
    assert not (tmp_path / "r.html").exists()


def test_old_identified_robot_evaluates_as_it_did():
    """``evaluate ROBOT.toml DATA`` of the 0.1.0 identification: the figures 0.1.0 printed."""
    want = json.loads((OLD / "expected.json").read_text())["evaluate_robot"]
    out = CliRunner().invoke(app, ["evaluate", str(OLD / "robot.toml"), str(EXAMPLE), "--json"])
    assert out.exit_code == 0, out.output
    got = json.loads(out.stdout)
    for method, metrics in want.items():
        for key, value in metrics.items():
            assert got[method][key] == pytest.approx(value, abs=1e-6), (method, key)


@pytest.mark.fast
def test_dataset_sidecar_format(tmp_path):
    """Written: the versions in the sidecar (the CSV bytes as before); 0.1.0's sidecar reads as
    format 1; a newer one is refused by the reader, so by every command."""
    from cablecal.data.dataset import make_meta, read_dataset, sidecar_path, write_dataset

    old = read_dataset(OLD_MODEL.parent / "test_33kg.csv")
    assert old.meta["cablecal_version"] == "0.1.0" and "format_version" not in old.meta
    path = write_dataset(tmp_path / "d.csv", old, make_meta(payload_kg=33.0))
    assert path.read_bytes() == (OLD_MODEL.parent / "test_33kg.csv").read_bytes()
    side = json.loads(sidecar_path(path).read_text())
    assert side["format_version"] == FORMAT_VERSIONS["dataset"] == 1
    assert side["cablecal_version"] == __version__
    _newer(sidecar_path(path), "dataset")
    with pytest.raises(InputError, match=_refusal("dataset")):
        read_dataset(path)
    out = CliRunner().invoke(app, ["evaluate", str(OLD_MODEL), str(path)])
    assert out.exit_code == 1 and re.search("dataset sidecar " + _refusal("dataset"), out.stderr)
