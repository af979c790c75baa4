"""`cablecal report`: sections follow the inputs, numbers are the CLI's, refusals write nothing."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest

from cablecal.atomic import sha256_file
from cablecal.cli import app
from cablecal.data.dataset import read_dataset, write_dataset
from cablecal.deploy.export import model_hash
from cablecal.models.physics import Physics
from cablecal.models.sidecar import sidecar_of
from cablecal.report.build import SECTIONS
from cablecal.report.coverage import coverage_views
from cablecal.report.markup import fmt_mm
from cablecal.report.plots import VIEWS
from cablecal.report.sources import load_sources
from cablecal.sim.config import load_robot

from .report_artefacts import EXAMPLE, ROOT, cli, other_artefacts

DEFAULT_TOML = ROOT / "configs" / "default.toml"


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    return other_artefacts(tmp_path_factory.mktemp("report_art"))


@pytest.fixture(scope="module")
def full(art, tmp_path_factory):
    """A report of every input but a robot config: (its --json summary, its HTML)."""
    out = tmp_path_factory.mktemp("report_full") / "report.html"
    summary = cli(
        "report",
        art["model"],
        "--data",
        art["calib"],
        "--test",
        art["test"],
        "--table",
        art["table_csv"],
        "--verify",
        art["verify"],
        "--out",
        out,
        "--json",
    )
    return summary, out.read_text(encoding="utf-8")


def _embedded(page: str) -> dict:
    """The report's numbers as the page embeds them (``<script type=application/json>``)."""
    m = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', page, re.S)
    assert m, "no embedded report data"
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_every_section_of_the_inputs_given(full):
    summary, page = full
    want = [s for s in SECTIONS if s != "identification"]
    assert summary["sections"] == want
    for s in want:
        assert f'<section id="{s}">' in page
    assert '<section id="identification">' not in page


def test_headline_numbers_are_evaluates(full, art):
    summary, page = full
    ev = art["evaluate"]
    rows = {(r["method"], r["by"]): r for r in summary["headline"]["rows"]}
    assert summary["headline"]["n"] == ev["n"] == 20
    for method in ("raw", "linear", "model"):
        row = rows[(method, "" if method == "raw" else "m17")]
        for key in ("mae_mm", "euclid_mm", "p95_mm", "max_mm", "mae_z_mm"):
            assert row[key] == ev[method][key], (method, key)
    cell = re.search(
        r'<tr data-method="model" data-by="m17">.*?<td data-key="mae_mm">([^<]+)</td>', page
    )
    assert cell and cell.group(1) == fmt_mm(ev["model"]["mae_mm"])
    acc = _embedded(page)["accuracy"]["files"][0]
    assert acc["results"]["m17"]["model"]["spread_mm"] == ev["model"]["spread_mm"]


def test_hashes_and_cv_choice_are_shown(full, art):
    _, page = full
    assert model_hash(art["model"]) in page
    for name in ("calib", "test", "table_csv", "verify"):
        assert sha256_file(art[name]) in page, name
    meta = json.loads((art["model"] / "model.json").read_text())
    assert meta["weights_sha256"] in page
    for cand, score in meta["cv"]["scores_mm"].items():
        assert f'{cand}</td><td class="">{fmt_mm(score)}' in page
    prov = _embedded(page)["provenance"]
    assert prov["models"][0]["options"]["epochs"] == 30
    assert prov["datasets"][0]["trained_on_by"] == [str(art["model"])]


def test_table_numbers_are_exports(full, art):
    summary, page = full
    ex = art["export"]
    t = _embedded(page)["table"]
    assert t["grid"] == ex["grid"] and t["rows"] == ex["rows"]
    assert t["interpolation"]["max_mm"] == pytest.approx(ex["interp_max_mm"], rel=1e-6)
    assert t["interpolation"]["mean_mm"] == pytest.approx(ex["interp_mean_mm"], rel=1e-6)
    assert t["interpolation"]["p99_mm"] == pytest.approx(ex["interp_p99_mm"], rel=1e-6)
    assert t["extrapolated"] == ex["extrapolated"] == summary["table_extrapolated"]
    assert t["max_correction_mm"] == pytest.approx(ex["max_correction_mm"], rel=1e-6)
    assert "commands equal" in t["match"]


def test_verify_numbers_are_shown(full, art):
    summary, page = full
    doc = json.loads(art["verify"].read_text())
    assert summary["table_vs_uncompensated"] == doc["table_vs_uncompensated"]
    v = _embedded(page)["verify"]
    assert [r["method"] for r in v["rows"]] == ["uncompensated", "linear", "model", "table"]
    assert v["rows"][3]["mae_mm"] == doc["table"]["mae_mm"]
    assert fmt_mm(doc["table"]["max_mm"]) in page


def test_page_is_self_contained(full):
    _, page = full
    assert not re.search(r'(src|href)="(?!data:|#)', page), "an external reference"
    assert "<script src" not in page and "http://" not in page and "https://" not in page
    images = re.findall(r'<img src="([^"]+)"', page)
    assert len(images) >= 4 and all(u.startswith("data:image/png;base64,") for u in images)


def test_json_table_from_its_model_is_matched_by_hash(art, tmp_path):
    out = tmp_path / "r.html"
    summary = cli("report", art["model"], "--table", art["table_json"], "--out", out, "--json")
    assert summary["sections"] == ["provenance", "table", "trust"]
    t = _embedded(out.read_text())["table"]
    assert (
        t["match"].startswith("model_hash ")
        and t["recorded"]["interp_max_mm"] == (art["export_json"]["interp_max_mm"])
    )


def test_sections_only_for_their_inputs(art, tmp_path):
    out = tmp_path / "data_only.html"
    summary = cli("report", "--data", art["calib"], "--out", out, "--json")
    assert summary["sections"] == ["provenance", "coverage"] and summary["headline"] is None
    page = out.read_text()
    for s in ("headline", "accuracy", "table", "verify", "trust", "identification"):
        assert f'<section id="{s}">' not in page
    cov = _embedded(page)["coverage"]["files"][0]
    assert cov["rows"] == 40 and cov["rows_per_payload_kg"] == {"17": 40}
    assert cov["imported"] is False


def _refused(runner, tmp_path, args, needle):
    before = sorted(p.name for p in tmp_path.iterdir())
    res = runner.invoke(app, ["report", *map(str, args)])
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.stderr
    assert needle in lines[0], lines[0]
    assert "Traceback" not in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


@pytest.mark.parametrize(
    "kind, needle",
    [
        ("other_table_json", "--table: "),
        ("other_table_csv", "exported from another model"),
    ],
)
def test_table_of_another_model_is_refused(art, tmp_path, runner, kind, needle):
    out = tmp_path / "r.html"
    _refused(runner, tmp_path, [art["model"], "--table", art[kind], "--out", out], needle)


def test_bad_inputs_are_refused_in_one_line(art, tmp_path, runner):
    out = tmp_path / "r.html"
    _refused(runner, tmp_path, [tmp_path / "no_model", "--out", out], "no_model")
    _refused(
        runner, tmp_path, [art["model"], "--test", tmp_path / "no.csv", "--out", out], "--test: "
    )
    _refused(
        runner,
        tmp_path,
        [art["model"], "--table", tmp_path / "no.csv", "--out", out],
        "table file not found",
    )
    _refused(runner, tmp_path, [art["model"], "--verify", art["calib"], "--out", out], "--verify: ")
    _refused(runner, tmp_path, [art["model"], "--out", tmp_path / "nodir" / "r.html"], "--out: ")
    _refused(runner, tmp_path, [art["calib"], "--out", out], "neither a model directory")
    _refused(runner, tmp_path, ["--out", out], "at least one")


@pytest.mark.slow
def test_identification_section_from_identify(art, tmp_path):
    """A robot config from ``identify`` (with its sidecar): parameters, warnings, physics map,
    and the physics row equal to ``evaluate ROBOT.toml --json``."""
    robot = tmp_path / "robot_17kg.toml"
    cli(
        "identify",
        art["calib"],
        "--config",
        "default",
        "--folds",
        "0",
        "--frame",
        "none",
        "--out",
        robot,
    )
    ev = cli("evaluate", robot, art["test"], "--json")
    out = tmp_path / "r.html"
    summary = cli(
        "report",
        art["model"],
        robot,
        "--data",
        art["calib"],
        "--test",
        art["test"],
        "--out",
        out,
        "--json",
    )
    assert "identification" in summary["sections"]
    rows = {(r["method"], r["by"]): r for r in summary["headline"]["rows"]}
    assert rows[("physics", "robot_17kg.toml")]["mae_mm"] == ev["physics"]["mae_mm"]
    page = out.read_text()
    side = json.loads(sidecar_of(robot).read_text())
    ident = _embedded(page)["identification"][0]
    assert [p["name"] for p in ident["parameters"]] == [p["name"] for p in side["parameters"]]
    assert ident["warnings"] == side["warnings"]
    assert sha256_file(robot) in page
    assert 'alt="physics residual map"' in page


def test_coverage_shows_what_the_import_found(art, tmp_path):
    """An imported file: its outliers (source lines) and the tracker registration residual
    are the ones ``import --json`` reported."""
    imported = tmp_path / "imported_17kg.csv"
    rep = cli("import", art["test"], "--register", "rigid", "--out", imported, "--json")
    out = tmp_path / "r.html"
    cli("report", "--data", imported, "--out", out)
    cov = _embedded(out.read_text())["coverage"]["files"][0]
    assert cov["imported"] is True and cov["registration"] == "rigid"
    assert cov["registration_residual_mm"] == rep["residual_mm"]
    assert cov["outliers"] == rep["outliers"]
    assert cov["measured_drawn"] == "the import's registration (rigid)"


TRACKER_DZ_M = 0.5
"""The tracker frame of the paper's real data sits about this far above the robot's (z)."""


def _tracker_file(tmp_path, rows: int = 12):
    """A file as ``import --layout paper-real`` keeps it without a registration: the targets
    in the robot frame, the measured positions in a tracker frame 0.5 m above it."""
    ds = read_dataset(EXAMPLE).subset(np.arange(rows))
    shifted = dataclasses.replace(ds, measured_m=ds.measured_m + [0.0, 0.0, TRACKER_DZ_M])
    meta = {**ds.meta, "kind": "imported", "frame": "tracker", "register": "none"}
    return write_dataset(tmp_path / "tracker_17kg.csv", shifted, meta), ds


def _drawn(sources) -> tuple[list[list[np.ndarray]], str, list, tuple]:
    """The points every view of the coverage figure holds (per view, per scatter), its caption,
    how each file's measured positions were mapped, and the workspace box."""
    fig, caption, how = coverage_views(sources)
    views = [[c.get_offsets().data.copy() for c in ax.collections] for ax in fig.axes]
    fig.clf()
    robot = load_robot(DEFAULT_TOML)
    return views, caption, how, (np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m))


def _inside(points: np.ndarray, lo, hi, i: int, j: int) -> bool:
    return bool(
        np.all(points >= np.array([lo[i], lo[j]]) - 1e-9)
        and np.all(points <= np.array([hi[i], hi[j]]) + 1e-9)
    )


@pytest.mark.fast
def test_coverage_of_tracker_frame_data_draws_the_targets(tmp_path):
    """Measured positions in a tracker frame 0.5 m up, no registration known: the views draw
    the targets alone, inside the workspace box, and the caption says so."""
    path, ds = _tracker_file(tmp_path)
    sources = load_sources([DEFAULT_TOML], data=[path], test=[], table=None, verify=None)
    views, caption, how, (lo, hi) = _drawn(sources)
    assert how == [None]
    for (_, _, i, j), scatters in zip(VIEWS, views, strict=True):
        assert len(scatters) == 1  # the targets; no measured scatter
        assert len(scatters[0]) == len(ds) and _inside(scatters[0], lo, hi, i, j)
        np.testing.assert_allclose(scatters[0], ds.target_m[:, [i, j]])
    assert caption.startswith("Drawn in the robot frame: the targets of every file")
    assert "targets alone for tracker_17kg.csv (tracker frame, no registration known)" in caption
    # as drawn before, the measured points left the box by the tracker's offset
    assert not _inside((ds.measured_m + [0, 0, TRACKER_DZ_M])[:, [0, 2]], lo, hi, 0, 2)


@pytest.mark.fast
def test_coverage_maps_measured_by_the_identified_tracker_frame(tmp_path):
    """An identify sidecar with a tracker frame (0.5 m down) given to the report: the measured
    positions are drawn, mapped by it, beside the targets."""
    path, ds = _tracker_file(tmp_path)
    robot_toml = tmp_path / "robot_17kg.toml"
    shutil.copy(DEFAULT_TOML, robot_toml)
    physics = Physics.of_config(load_robot(DEFAULT_TOML))
    physics = dataclasses.replace(physics, frame_translation_m=np.array([0, 0, -TRACKER_DZ_M]))
    side = {"data_frame": "tracker", "physics": physics.to_dict(), "data": []}
    sidecar_of(robot_toml).write_text(json.dumps(side))
    sources = load_sources([robot_toml], data=[path], test=[], table=None, verify=None)
    views, caption, how, (lo, hi) = _drawn(sources)
    assert how == ["the identified tracker frame of robot_17kg.toml"]
    for (_, _, i, j), (targets, measured) in zip(VIEWS, views, strict=True):
        assert _inside(targets, lo, hi, i, j)
        np.testing.assert_allclose(measured, ds.measured_m[:, [i, j]], atol=1e-12)
    assert "the measured positions (crosses) of tracker_17kg.csv (the identified" in caption


@pytest.mark.fast
def test_report_caption_says_what_coverage_drew(tmp_path):
    path, _ = _tracker_file(tmp_path)
    out = tmp_path / "r.html"
    cli("report", "--data", path, "--out", out)
    page = out.read_text()
    cov = _embedded(page)["coverage"]
    assert cov["files"][0]["frame"] == "tracker" and cov["files"][0]["measured_drawn"] is None
    assert "the targets of every file" in cov["caption"] and "targets alone" in cov["caption"]
    assert "Drawn in the robot frame: the targets" in page


def test_csv_table_whose_sidecar_names_the_model_is_matched(art, tmp_path, runner):
    """A platform's table shifts its commands by its orientation correction: its sidecar's
    model hash matches it, where the sidecar is that CSV's (its sha256)."""
    from pathlib import Path

    from cablecal.deploy.table import table_sidecar

    csv = tmp_path / "shifted.csv"
    lines = Path(art["table_csv"]).read_text().splitlines(keepends=True)
    head = [i for i, ln in enumerate(lines) if ln[:1].isdigit() or ln[:1] == "-"][0]
    cols = lines[head].split(",")
    cols[3] = f"{float(cols[3]) + 0.001:.9g}"  # one command 1 mm off the model's
    lines[head] = ",".join(cols)
    csv.write_text("".join(lines))
    shutil.copy(table_sidecar(art["table_csv"]), table_sidecar(csv))
    out = tmp_path / "r.html"
    _refused(runner, tmp_path, [art["model"], "--table", csv, "--out", out], "another model")
    side = json.loads(table_sidecar(csv).read_text())
    side["sha256"] = sha256_file(csv)
    table_sidecar(csv).write_text(json.dumps(side))
    cli("report", art["model"], "--table", csv, "--out", out, "--json")
    match = _embedded(out.read_text())["table"]["match"]
    assert match.endswith("(recorded in the table's sidecar)")
