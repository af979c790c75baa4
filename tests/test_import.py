"""`cablecal import`: external files -> datasets; bad inputs name file and line; CLI contract."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import read_dataset
from cablecal.data.importing import ImportOptions, import_file, read_external
from cablecal.data.registration import Transform, load_transform
from cablecal.errors import InputError

ROT = np.array(  # 2 degrees about z
    [[math.cos(0.035), -math.sin(0.035), 0], [math.sin(0.035), math.cos(0.035), 0], [0, 0, 1]]
)
SHIFT_M = np.array([0.03, 0.02, -0.5])  # robot = R @ tracker + SHIFT


def _targets(n=60, seed=0):
    rng = np.random.default_rng(seed)
    t = rng.uniform([-3.5, -1.5, 0.0], [3.5, 1.5, 1.2], (n, 3))
    t[-1] = t[0]  # a repeated target (lines 1 and n)
    return t


def _tracker(target, sag_m=0.01, seed=1, outliers=()):
    """Tracker readings (m) of a robot that sags by ``sag_m`` plus 0.5 mm noise."""
    rng = np.random.default_rng(seed)
    robot = target - [0.0, 0.0, sag_m] + rng.normal(0, 5e-4, target.shape)
    for i in outliers:
        robot[i] += [0.0, 0.0, 0.3]
    return (robot - SHIFT_M) @ ROT  # inverse of robot = R @ p + SHIFT


def _write(path, rows, fmt="{:.4f}", sep=",", header=None):
    lines = [] if header is None else [header]
    lines += [sep.join(fmt.format(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _paper_real(tmp_path, name="real.csv", **kw):
    t = _targets()
    return _write(tmp_path / name, np.c_[_tracker(t, **kw), t] * 1e3), t


# ----------------------------------------------------------------------------- success paths


@pytest.mark.fast
def test_paper_real_rigid_recovers_frame_and_reports(tmp_path):
    src, t = _paper_real(tmp_path)
    r = import_file(src, tmp_path / "o.csv", ImportOptions(layout="paper-real", payload_kg=17))
    assert r["register"] == "rigid" and r["units"] == "mm" and r["layout"] == "paper-real"
    tr = r["transform"]
    np.testing.assert_allclose(tr["translation_mm"], [30, 20, -490], atol=1.0)  # 10 mm sag absorbed
    assert tr["rotation_deg"]["yaw_z"] == pytest.approx(math.degrees(0.035), abs=0.01)
    assert tr["scale"] == 1.0
    assert r["residual_mm"]["mean"] < 1.5 < r["raw_error_mm"]["mean"]
    assert r["repeated_targets"] == [[1, 60]] and r["rows_in"] == r["rows_out"] == 60
    ds = read_dataset(r["out"])
    np.testing.assert_allclose(ds.target_m, t, atol=1e-6)
    np.testing.assert_allclose(ds.payload_kg, 17.0)
    meta = json.loads((tmp_path / "o.json").read_text())
    assert meta["source"] == str(src) and len(meta["source_sha256"]) == 64
    assert meta["source_units"] == "mm" and meta["units"] == "m" and meta["frame"] == "robot"
    assert meta["column_map"][:3] == ["measured_x", "measured_y", "measured_z"]
    assert meta["transform"]["mode"] == "rigid" and meta["residual_mm"]["max"] > 0


@pytest.mark.fast
def test_saved_transform_keeps_payload_offset(tmp_path):
    src17, _ = _paper_real(tmp_path, "r17.csv", sag_m=0.01)
    src33, _ = _paper_real(tmp_path, "r33.csv", sag_m=0.03)
    import_file(
        src17, tmp_path / "a.csv", ImportOptions(layout="paper-real", save_transform="T.json")
    )
    T = load_transform("T.json")
    r = import_file(
        src33, tmp_path / "b.csv", ImportOptions(layout="paper-real", transform="T.json")
    )
    assert r["register"] == "applied"
    ds = read_dataset(tmp_path / "b.csv")
    assert ds.error_m[:, 2].mean() == pytest.approx(0.02, abs=1e-3)  # 30 - 10 mm kept
    own = read_external(src33, ImportOptions(layout="paper-real"))
    assert abs(own.error_m[:, 2].mean()) < 1e-6  # registered away when fitted per file
    assert isinstance(T, Transform)


@pytest.fixture(autouse=True)
def _cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


@pytest.mark.fast
@pytest.mark.parametrize("sep", [",", ";", "\t", " ", "  "])
def test_generic_columns_any_order_and_delimiters(tmp_path, sep):
    t = _targets(10)
    m = t - 0.01
    rows = np.c_[t[:, [2, 0]], np.arange(10), m, t[:, 1]]
    src = _write(tmp_path / "g.txt", rows, sep=sep)
    cols = "target_z,target_x,skip,measured_x,measured_y,measured_z,target_y"
    ds = read_external(src, ImportOptions(columns=cols.split(",")))
    np.testing.assert_allclose(ds.target_m, t, atol=1e-4)
    np.testing.assert_allclose(ds.error_m, 0.01, atol=1e-4)
    assert ds.meta["transform"] is None and ds.meta["register"] == "none"
    cols2 = "target_z,target_x,,measured_x,measured_y,measured_z,target_y"  # empty = skip
    np.testing.assert_allclose(
        read_external(src, ImportOptions(columns=cols2.split(","))).target_m, ds.target_m
    )


@pytest.mark.fast
def test_header_names_mm_and_explicit_delimiter(tmp_path):
    t = _targets(8)
    src = _write(
        tmp_path / "h.csv",
        np.c_[np.arange(8), t * 1e3, (t - 0.002) * 1e3],
        sep=";",
        header="id;target_x;target_y;target_z;measured_x;measured_y;measured_z",
    )
    ds = read_external(src, ImportOptions(units="mm", delimiter=";"))
    np.testing.assert_allclose(ds.target_m, t, atol=1e-6)
    assert ds.meta["column_map"][0] == "skip" and ds.meta["header"] is True
    with pytest.raises(InputError, match=r"h.csv:1: column 2 \(target_x\): not a number"):
        read_external(
            src, ImportOptions(units="mm", header=False, columns=["skip", *TARGETS_FIRST])
        )


@pytest.mark.fast
def test_paper_sim_frame_conversion_and_cables(tmp_path):
    tu = np.array([[1.0, 0.5, 0.2], [-2.0, 1.5, -0.7], [0.3, 1.0, 1.1]])
    au = tu - [0.0, 0.06, 0.0]  # sags along Unity -y
    cab = np.array([[1.0, 2, 3, 4], [5, 6, 7, 8], [2, 3, 4, 5]])
    src = _write(tmp_path / "s.csv", np.c_[cab, au, tu], header="c1,c2,c3,c4,x,y,z,tx,ty,tz")
    ds = read_external(src, ImportOptions(layout="paper-sim"))
    np.testing.assert_allclose(ds.target_m, np.c_[tu[:, 2], -tu[:, 0], tu[:, 1]])
    np.testing.assert_allclose(ds.error_m, [[0, 0, 0.06]] * 3, atol=1e-12)
    np.testing.assert_allclose(ds.cables_m, cab)
    bad = _write(tmp_path / "b.csv", np.c_[cab, au, tu], header="a,b,c,d,x,y,z,tx,ty,tz")
    with pytest.raises(InputError, match="b.csv:1: header is a,b,c,d"):
        read_external(bad, ImportOptions(layout="paper-sim"))


@pytest.mark.fast
def test_paired_files(tmp_path):
    t = _targets(12)
    a = _write(tmp_path / "test3 (1).txt", t * 1e3, fmt="{:.0f}", sep=" ")
    b = _write(tmp_path / "test3_real.txt", _tracker(t) * 1e3, fmt="{:.3f}", sep=" ")
    r = import_file(
        a, tmp_path / "p.csv", ImportOptions(paired=b, units="mm", register="similarity")
    )
    assert r["paired"] == str(b) and r["rows_out"] == 12
    assert r["transform"]["mode"] == "similarity" and r["residual_mm"]["mean"] < 2
    meta = json.loads((tmp_path / "p.json").read_text())
    assert meta["paired_column_map"] == ["measured_x", "measured_y", "measured_z"]
    assert len(meta["paired_sha256"]) == 64


# ----------------------------------------------------------------------------- bad rows


@pytest.mark.fast
def test_outliers_reported_and_dropped_exactly(tmp_path):
    src, _ = _paper_real(tmp_path, outliers=(4, 20, 33))
    kept = import_file(src, tmp_path / "k.csv", ImportOptions(layout="paper-real"))
    assert kept["outliers"] == [5, 21, 34] and kept["dropped"] == [] and kept["rows_out"] == 60
    assert any("outlier" in w for w in kept["warnings"])
    r = import_file(src, tmp_path / "d.csv", ImportOptions(layout="paper-real", drop_outliers=True))
    assert r["dropped"] == [5, 21, 34] and r["rows_out"] == 57
    assert r["residual_mm"]["max"] < 5 < kept["residual_mm"]["max"]  # refit on inliers
    assert json.loads((tmp_path / "d.json").read_text())["dropped"] == [5, 21, 34]
    assert len(read_dataset(tmp_path / "d.csv")) == 57


@pytest.mark.fast
def test_repeated_targets_kept_with_warning(tmp_path):
    src, _ = _paper_real(tmp_path)
    r = import_file(src, tmp_path / "o.csv", ImportOptions(layout="paper-real"))
    assert r["repeated_targets"] == [[1, 60]]
    assert any("repeated" in w and "1,60" in w for w in r["warnings"])


def _bad(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


TARGETS_FIRST = ["target_x", "target_y", "target_z", "measured_x", "measured_y", "measured_z"]
SIX = "measured_x,measured_y,measured_z,target_x,target_y,target_z".split(",")


@pytest.mark.fast
@pytest.mark.parametrize(
    "text,match",
    [
        ("1,2,3,4,5,6\n1,2,nan,4,5,6\n", r"bad.csv:2: column 3 \(measured_z\): value is nan"),
        ("1,2,3,4,5,6\n\n1,2,x3,4,5,6\n", r"bad.csv:3: column 3 \(measured_z\): not a number"),
        ("1,2,3,4,5,6\n1,2,3,4,5\n", "bad.csv:2: expected 6 columns"),
        ("", "bad.csv: empty file"),
        ("  \n\n", "bad.csv: empty file"),
    ],
)
def test_bad_cells_name_file_and_line(tmp_path, text, match):
    with pytest.raises(InputError, match=match):
        read_external(_bad(tmp_path, text), ImportOptions(columns=SIX))


@pytest.mark.fast
def test_missing_file_directory_and_options(tmp_path):
    with pytest.raises(InputError, match="nope.csv: file not found"):
        read_external(tmp_path / "nope.csv", ImportOptions(layout="paper-real"))
    with pytest.raises(InputError, match="is a directory"):
        read_external(tmp_path, ImportOptions(layout="paper-real"))
    src = _bad(tmp_path, "1,2,3,4,5,6\n")
    with pytest.raises(InputError, match="^columns: unknown column 'target_q'") as exc:
        read_external(src, ImportOptions(columns=[*SIX[:5], "target_q"]))
    assert exc.value.param == "columns"
    with pytest.raises(InputError, match="no header row; give columns") as exc:
        read_external(src)
    assert exc.value.param == "columns"
    with pytest.raises(InputError, match="^layout: unknown 'paper-old'") as exc:
        read_external(src, ImportOptions(layout="paper-old"))
    assert exc.value.param == "layout"


@pytest.mark.fast
@pytest.mark.parametrize(
    "options,param,message",
    [
        (ImportOptions(register="affine"), "register", "unknown 'affine'"),
        (ImportOptions(layout="paper-real", paired="p.txt"), "paired", "layout paper-real"),
        (ImportOptions(transform="T.json", register="rigid"), "register", "combined"),
        (ImportOptions(payload_kg=0.0), "payload_kg", "must be > 0, got 0"),
        (ImportOptions(payload_kg=math.nan), "payload_kg", "must be > 0, got nan"),
        (ImportOptions(delimiter="|"), "delimiter", "unknown '|'"),
        (ImportOptions(units="km"), "units", "expected m or mm, got 'km'"),
    ],
)
def test_options_refused_naming_the_parameter(tmp_path, options, param, message):
    src = _write(tmp_path / "g.csv", np.c_[_targets(6), _targets(6)], header=",".join(SIX))
    with pytest.raises(InputError) as exc:
        read_external(src, options)
    assert exc.value.param == param and message in exc.value.message
    assert "--" not in str(exc.value)


@pytest.mark.fast
def test_options_and_progress(tmp_path):
    src, _ = _paper_real(tmp_path)
    opts = ImportOptions(layout="paper-real", columns=list(SIX))
    assert opts.columns == tuple(SIX) and hash(opts)
    seen = []
    r = import_file(src, tmp_path / "o.csv", opts, lambda d, t, i: seen.append((d, t, i["phase"])))
    assert [p for _, _, p in seen] == ["read", "frame", "register", "outliers", "write"]
    assert seen[-1][:2] == (5, 5) and r["rows_out"] == 60
    ds = read_external(src, opts)  # the same steps, nothing written
    np.testing.assert_allclose(ds.measured_m, read_dataset(r["out"]).measured_m, atol=1e-9)
    assert ds.meta["outliers"] == r["outliers"] and ds.meta["transform"] == r["transform"]


@pytest.mark.fast
def test_mismatched_paired_files_name_both(tmp_path):
    a = _write(tmp_path / "test4 (1).txt", _targets(5) * 1e3, sep=" ")
    b = _write(tmp_path / "test4_real.txt", _targets(6) * 1e3, sep=" ")
    with pytest.raises(InputError) as exc:
        import_file(a, tmp_path / "o.csv", ImportOptions(paired=b, units="mm"))
    msg = str(exc.value)
    assert "test4 (1).txt has 5" in msg and "test4_real.txt has 6" in msg
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.fast
def test_wrong_units_refused_with_hint(tmp_path):
    t = _targets(6)
    mm = _write(tmp_path / "mm.csv", np.c_[t, t] * 1e3)
    with pytest.raises(InputError, match=r"mm.csv:\d+: .*too large for metres.*pass mm") as exc:
        read_external(mm, ImportOptions(columns=SIX))
    assert exc.value.param == "units"
    small = _write(tmp_path / "m.csv", np.c_[t, t] / 1000.0, fmt="{:.6f}")
    with pytest.raises(InputError, match="m.csv:.*looks like metres already: pass m$") as exc:
        read_external(small, ImportOptions(columns=SIX, units="mm"))
    assert exc.value.param == "units"


# ----------------------------------------------------------------------------- CLI


@pytest.mark.fast
def test_cli_success_writes_files(tmp_path, runner):
    src, _ = _paper_real(tmp_path)
    args = ["import", str(src), "--layout", "paper-real", "--out", "o.csv"]
    res = runner.invoke(app, [*args, "--save-transform", "T.json", "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert r["out"] == "o.csv" and (tmp_path / "o.json").exists() and (tmp_path / "T.json").exists()
    assert set(r) >= {"rows_in", "rows_out", "units", "layout", "transform", "residual_mm"}
    assert set(r) >= {"repeated_targets", "outliers", "dropped"}
    res = runner.invoke(app, [*args[:4], "--transform", "T.json", "--out", "p.csv"])
    assert res.exit_code == 0, res.output
    assert "translation" in res.stdout and "ppm" in res.stdout and "registered" in res.stdout
    res = runner.invoke(
        app,
        [
            "import",
            str(src),
            "--columns",
            ",".join(SIX),
            "--units",
            "mm",
            "--no-header",
            "--delimiter",
            ",",
            "--register",
            "similarity",
            "--drop-outliers",
            "--payload-kg",
            "5",
            "--out",
            "q.csv",
        ],
    )
    assert res.exit_code == 0, res.output
    assert read_dataset(tmp_path / "q.csv").payload_kg[0] == 5.0


@pytest.mark.fast
@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--units", "m"], "--units: "),  # mm values read as metres
        (["--register", "rigid", "--transform", "missing.json"], "--register: cannot be combined"),
        (["--register", "none", "--save-transform", "T.json"], "--save-transform: no transform"),
        (["--paired", "p.txt"], "--paired: cannot be combined with layout paper-real"),
        (["--payload-kg", "-1"], "--payload-kg: must be > 0, got -1"),
        (["--delimiter", "|"], "--delimiter: unknown '|'"),
        (["--columns", "measured_x,target_q"], "--columns: unknown column 'target_q'"),
        (["--save-transform", "o.json"], "--save-transform: o.json clashes with the output"),
    ],
)
def test_cli_failure_one_line_and_no_output(tmp_path, runner, extra, needle):
    src, _ = _paper_real(tmp_path)
    res = runner.invoke(
        app, ["import", str(src), "--layout", "paper-real", "--out", "o.csv", *extra]
    )
    assert res.exit_code == 1
    assert len(res.stderr.strip().splitlines()) == 1 and res.stderr.startswith("error:")
    assert res.stderr.startswith(f"error: {needle}"), res.stderr
    assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.json").exists()
    assert not (tmp_path / "T.json").exists()


def test_cli_out_and_missing_column_name_the_flag(tmp_path, runner):
    src, _ = _paper_real(tmp_path)
    res = runner.invoke(app, ["import", str(src), "--layout", "paper-real", "--out", "o.txt"])
    assert res.exit_code == 1 and res.stderr.startswith("error: --out: o.txt must end in .csv")
    res = runner.invoke(app, ["import", str(src), "--layout", "paper-real", "--out", str(src)])
    assert res.exit_code == 1 and "error: --out: " in res.stderr and "overwrite" in res.stderr
    res = runner.invoke(app, ["import", str(src), "--no-header", "--out", "o.csv"])
    assert res.exit_code == 1 and res.stderr.startswith("error: --columns: ")
    assert "no header row" in res.stderr


@pytest.mark.fast
def test_cli_bad_row_names_line(tmp_path, runner):
    src = _bad(tmp_path, "1,2,3,4,5,6\n1,2,3,4,5,oops\n")
    res = runner.invoke(app, ["import", str(src), "--columns", ",".join(SIX), "--out", "o.csv"])
    assert res.exit_code == 1 and "bad.csv:2" in res.stderr
    assert not (tmp_path / "o.csv").exists()


# ----------------------------------------------------------------------------- the paper's data


@pytest.mark.fast
def test_paper_real_33kg(seed_data, tmp_path):
    src = seed_data / "datasets/final/real_33kg.csv"
    r = import_file(
        src, tmp_path / "r.csv", ImportOptions(layout="paper-real", register="similarity")
    )
    assert r["raw_error_mm"]["mae_axis"] == pytest.approx(186.2, abs=0.1)
    assert r["rows_in"] == 1185 and r["repeated_targets"] == [[1, 86, 1185]]
    assert r["transform"]["translation_mm"][2] == pytest.approx(-505, abs=3)
    assert 10 < r["residual_mm"]["mae_axis"] < 30
    rigid = read_external(src, ImportOptions(layout="paper-real"))
    assert rigid.meta["residual_mm"]["mae_axis"] == pytest.approx(27.7, abs=0.2)
    assert rigid.meta["transform"]["rotation_deg"]["angle"] < 0.5


def test_paper_sim_and_old_pairs(seed_data):
    ds = read_external(
        seed_data / "datasets/final/simulated_kinematicsMass1.csv",
        ImportOptions(layout="paper-sim"),
    )
    assert len(ds) == 10247 and ds.cables_m.shape == (10247, 4)
    assert ds.meta["residual_mm"]["mae_axis"] == pytest.approx(25.09, abs=0.01)
    assert ds.error_m[:, 2].mean() == pytest.approx(0.062, abs=0.002)
    old = seed_data / "datasets/old"
    pair = ImportOptions(paired=old / "test3_real.txt", units="mm", register="rigid")
    ok = read_external(old / "test3 (1).txt", pair)
    assert len(ok) == 149
    with pytest.raises(InputError, match="has 149 data rows.*has 126"):
        read_external(
            old / "test6 (1).txt", ImportOptions(paired=old / "test6_real.txt", units="mm")
        )
