"""Spreadsheet and locale exports: decimal comma, BOM, CRLF, tabs, .xlsx; the refusals; and the
pointer to ``cablecal import`` where a raw file reaches a command that reads datasets."""

from __future__ import annotations

import codecs
import json
import sys

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import read_dataset
from cablecal.data.importing import ImportOptions, import_file, read_external
from cablecal.errors import InputError, NotADatasetError

openpyxl = pytest.importorskip("openpyxl")

pytestmark = pytest.mark.fast

HEADER = [
    "target_x",
    "target_y",
    "target_z",
    "measured_x",
    "measured_y",
    "measured_z",
    "payload_kg",
    "station",
]


def _rows(n=8, seed=0):
    """(n, 7) numbers as a tracker export prints them (6 decimals) and (n,) station labels."""
    rng = np.random.default_rng(seed)
    t = rng.uniform([-3.5, -1.5, 0.0], [3.5, 1.5, 1.2], (n, 3))
    m = t - rng.normal([0, 0, 0.01], 0.002, t.shape)
    values = np.round(np.c_[t, m, np.full(n, 17.5)], 6)
    return values, [1 + i % 2 for i in range(n)]


def _text(path, sep=",", decimal=".", bom=False, eol="\n", header=HEADER):
    values, stations = _rows()
    lines = [sep.join(header)]
    for row, st in zip(values, stations, strict=True):
        lines.append(sep.join([f"{v:.6f}".replace(".", decimal) for v in row] + [str(st)]))
    data = (eol.join(lines) + eol).encode()
    path.write_bytes((codecs.BOM_UTF8 if bom else b"") + data)
    return path


def _xlsx(path, rows=None, title="Data", before=None):
    book = openpyxl.Workbook()
    ws = book.active
    ws.title = title
    if before is not None:  # another sheet first
        book.create_sheet(before, 0)
    if rows is None:
        values, stations = _rows()
        rows = [HEADER] + [[*map(float, r), st] for r, st in zip(values, stations, strict=True)]
    for r in rows:
        ws.append(r)
    book.save(path)
    return path, book, ws


@pytest.fixture()
def reference(tmp_path):
    """The dataset of the '.'-decimal, comma-separated export (the CSV text written)."""
    out = tmp_path / "ref_ds.csv"
    import_file(_text(tmp_path / "ref.csv"), out)
    return out.read_text()


@pytest.mark.fast
@pytest.mark.parametrize(
    "kind", ["euro", "tab", "tab_comma", "space_comma", "xlsx", "xlsx_second_sheet"]
)
def test_round_trip_to_the_same_numbers(tmp_path, reference, kind):
    src = {
        "euro": lambda p: _text(p, sep=";", decimal=",", bom=True, eol="\r\n"),
        "tab": lambda p: _text(p, sep="\t"),
        "tab_comma": lambda p: _text(p, sep="\t", decimal=",", eol="\r\n"),
        "space_comma": lambda p: _text(p, sep=" ", decimal=","),
        "xlsx": lambda p: _xlsx(p.with_suffix(".xlsx"))[0],
        "xlsx_second_sheet": lambda p: _xlsx(p.with_suffix(".xlsx"), before="Notes")[0],
    }[kind](tmp_path / "src.csv")
    sheet = "2" if kind == "xlsx_second_sheet" else None
    r = import_file(src, tmp_path / "out.csv", ImportOptions(sheet=sheet))
    assert (tmp_path / "out.csv").read_text() == reference
    meta = json.loads((tmp_path / "out.json").read_text())
    assert meta["decimal"] == ("," if "comma" in kind or kind == "euro" else ".")
    assert r["rows_out"] == 8
    if kind.startswith("xlsx"):
        assert meta["delimiter"] is None and meta["sheet"] == "Data"
    ds = read_dataset(tmp_path / "out.csv")
    assert ds.station.tolist() == ["1", "2"] * 4 and ds.payload_kg[0] == 17.5


@pytest.mark.fast
def test_cli_reads_the_euro_export_and_explicit_marks(tmp_path, runner):
    src = _text(tmp_path / "euro.csv", sep=";", decimal=",", bom=True, eol="\r\n")
    res = runner.invoke(app, ["import", str(src), "--out", str(tmp_path / "d.csv"), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["rows_out"] == 8
    res = runner.invoke(
        app, ["import", str(src), "--decimal", ",", "--out", str(tmp_path / "e.csv")]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "d.csv").read_text() == (tmp_path / "e.csv").read_text()
    dot = _text(tmp_path / "dot.csv", sep=";")
    res = runner.invoke(
        app, ["import", str(dot), "--decimal", ".", "--out", str(tmp_path / "f.csv")]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "f.csv").read_text() == (tmp_path / "d.csv").read_text()


def _semicolons(tmp_path, cells, name="s.csv"):
    lines = [";".join(HEADER[:6])] + [";".join(row) for row in cells]
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


ROW = ["0,5", "1,25", "0,3", "0,49", "1,24", "0,29"]


@pytest.mark.fast
@pytest.mark.parametrize(
    "cells,options,param,needle",
    [
        ([ROW, ["1.5", *ROW[1:]]], {}, "decimal", "ambiguous: line 2 has '0,5', line 3 has '1.5'"),
        ([["1,234", "2,500", "0,300", "1,000", "2,000", "0,100"]], {}, "decimal", "3 digits"),
        ([["1.234,5", *ROW[1:]]], {}, None, "'1.234,5' has a thousands separator"),
        ([["1,234.5", *ROW[1:]]], {}, None, "'1,234.5' has a thousands separator"),
        ([["1.234.567", *ROW[1:]]], {}, None, "'1.234.567' has a thousands separator"),
        ([ROW], {"decimal": "."}, "decimal", "'0,5' has a ',' but the decimal mark is '.'"),
        ([["1.5", *ROW[1:]]], {"decimal": ","}, "decimal", "'1.5' has a '.' but the decimal"),
        ([ROW], {"decimal": ";"}, "decimal", "unknown ';'; choose . or ,"),
        ([ROW], {"delimiter": ",", "decimal": ","}, "decimal", "needs another delimiter"),
    ],
)
def test_decimal_refusals(tmp_path, cells, options, param, needle):
    src = _semicolons(tmp_path, cells)
    with pytest.raises(InputError) as exc:
        read_external(src, ImportOptions(**options))
    assert exc.value.param == param and needle in exc.value.message, exc.value.message
    assert "--" not in str(exc.value)


@pytest.mark.fast
def test_decimal_detection_needs_a_delimiter_other_than_comma(tmp_path):
    """A comma file keeps '.'; a three-digit comma is decimal once a cell has other digits;
    a first row in decimal commas is data, not a header."""
    ok = _semicolons(tmp_path, [["1,234", "2,5", "0,3", "1,0", "2,0", "0,1"]])
    np.testing.assert_allclose(read_external(ok).target_m[0], [1.234, 2.5, 0.3])
    plain = tmp_path / "c.csv"
    plain.write_text(",".join(HEADER[:6]) + "\n1.5,2,0.5,1.5,2,0.4\n")
    assert read_external(plain).meta["decimal"] == "."
    bare = tmp_path / "bare.txt"
    bare.write_text(";".join(ROW) + "\n" + ";".join(ROW) + "\n")
    ds = read_external(bare, ImportOptions(columns=HEADER[:6]))
    assert len(ds) == 2 and ds.meta["header"] is False


@pytest.mark.fast
def test_cli_ambiguous_mark_is_one_line_naming_the_option(tmp_path, runner):
    src = _semicolons(tmp_path, [ROW, ["1.5", *ROW[1:]]])
    res = runner.invoke(app, ["import", str(src), "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1
    assert res.stderr.startswith("error: --decimal: ") and "choose . or ," in res.stderr
    assert not (tmp_path / "o.csv").exists()


# ----------------------------------------------------------------------------- .xlsx


@pytest.mark.fast
def test_xlsx_without_header_column_map_and_units(tmp_path):
    values, _ = _rows()
    src, _, _ = _xlsx(
        tmp_path / "raw.xlsx",
        rows=[[float(v) for v in r[[3, 4, 5, 0, 1, 2]] * 1e3] for r in values],
    )
    ds = read_external(src, ImportOptions(layout="paper-real", register="none"))
    np.testing.assert_allclose(ds.target_m, values[:, :3], atol=1e-12)
    assert ds.meta["header"] is False and ds.meta["source_units"] == "mm"
    cols = [*HEADER[3:6], *HEADER[:3]]
    same = read_external(src, ImportOptions(columns=cols, units="mm"))
    np.testing.assert_array_equal(same.measured_m, ds.measured_m)


def _refused(path, **options):
    with pytest.raises(InputError) as exc:
        read_external(path, ImportOptions(**options))
    return exc.value


@pytest.mark.fast
def test_xlsx_odd_cells_refused_naming_the_cell(tmp_path):
    src, book, ws = _xlsx(tmp_path / "a.xlsx")
    ws["B3"] = None
    book.save(src)
    assert "sheet 'Data': cell B3: empty; expected a number" in _refused(src).message
    src, book, ws = _xlsx(tmp_path / "b.xlsx")
    ws.merge_cells("D4:E4")
    book.save(src)
    assert "cell D4: merged (D4:E4)" in _refused(src).message
    src, book, ws = _xlsx(tmp_path / "c.xlsx")
    ws["C5"] = "0,82"
    book.save(src)
    assert "cell C5: text '0,82'; expected a number" in _refused(src).message
    src, book, ws = _xlsx(tmp_path / "d.xlsx")
    ws["J6"] = 1.0
    book.save(src)
    assert "cell J6: beyond the last column H of row 1" in _refused(src).message
    src, book, ws = _xlsx(tmp_path / "e.xlsx")
    ws["H7"] = None
    book.save(src)
    assert "cell H7: empty" in _refused(src).message  # a station is a label: not empty
    src, book, ws = _xlsx(tmp_path / "f.xlsx")
    ws["I1"] = "comment"
    ws["I3"] = "repeat"  # a column that is not read may hold anything, or nothing
    book.save(src)
    assert len(read_external(src)) == 8


@pytest.mark.fast
def test_xlsx_options_refused_naming_the_option(tmp_path):
    src, _, _ = _xlsx(tmp_path / "a.xlsx")
    for options, param, needle in [
        ({"sheet": "Nope"}, "sheet", "no sheet 'Nope'; the sheets are 'Data' (or 1..1)"),
        ({"sheet": "2"}, "sheet", "no sheet '2'"),
        ({"decimal": ","}, "decimal", "a workbook: it stores numbers"),
        ({"delimiter": ";"}, "delimiter", "a workbook: its cells need no delimiter"),
    ]:
        err = _refused(src, **options)
        assert err.param == param and needle in err.message, err.message
    text = _text(tmp_path / "t.csv")
    assert _refused(text, sheet="1").param == "sheet"
    fake = tmp_path / "fake.xlsx"
    fake.write_text("target_x\n")
    assert "not a readable .xlsx workbook" in _refused(fake).message


@pytest.mark.fast
def test_xlsx_without_openpyxl_says_how_to_install(tmp_path, runner, monkeypatch):
    src, _, _ = _xlsx(tmp_path / "a.xlsx")
    monkeypatch.setitem(sys.modules, "openpyxl", None)  # import openpyxl raises ImportError
    assert "pip install cablecal[xlsx]" in _refused(src).message
    res = runner.invoke(app, ["import", str(src), "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 1
    assert res.stderr.strip().splitlines() == [
        f"error: {src}: reading .xlsx needs openpyxl: pip install cablecal[xlsx]"
    ]


def test_no_module_imports_openpyxl_at_import_time():
    import subprocess

    code = "import sys, cablecal.cli, cablecal.data.importing; print('openpyxl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ----------------------------------------------------------------------------- the pointer


def _raw_files(tmp_path):
    other = tmp_path / "other.csv"
    other.write_text("x,y,z,tx,ty,tz\n1,2,0.5,1,2,0.4\n")
    bare = tmp_path / "bare.csv"
    bare.write_text("1.5,2,0.5,1.5,2,0.4\n")
    return {
        "euro.csv": (
            _text(tmp_path / "euro.csv", sep=";", decimal=",", bom=True, eol="\r\n"),
            "';'-separated, a UTF-8 BOM, header target_x;target_y",
        ),
        "tab.txt": (_text(tmp_path / "tab.txt", sep="\t"), "tab-separated, header target_x,"),
        "other.csv": (other, "header x,y,z,tx,ty,tz (missing required column 'target_x'"),
        "bare.csv": (bare, "line 1 is numbers (1.5,2,0.5,1.5,2,0.4), no header"),
        "book.xlsx": (_xlsx(tmp_path / "book.xlsx")[0], "(a spreadsheet workbook)"),
    }


@pytest.mark.fast
def test_reading_a_raw_file_as_a_dataset_says_what_it_is(tmp_path):
    for path, needle in _raw_files(tmp_path).values():
        with pytest.raises(NotADatasetError) as exc:
            read_dataset(path)
        msg = str(exc.value)
        assert msg.startswith(f"{path}") and "not a cablecal dataset" in msg
        assert needle in msg and "convert it with cablecal import" in msg and "--" not in msg
        assert exc.value.path == str(path)


@pytest.mark.parametrize(
    "cmd",
    [
        ["fit", "{src}", "--out", "{tmp}/m"],
        ["curve", "{src}", "--out", "{tmp}/c.json"],
        ["identify", "{src}", "--out", "{tmp}/r.toml"],
        ["evaluate", "{robot}", "{src}"],
    ],
)
@pytest.mark.parametrize("name", ["euro.csv", "tab.txt", "other.csv", "book.xlsx"])
def test_commands_point_to_import_in_one_line(tmp_path, runner, default_config, cmd, name):
    path, needle = _raw_files(tmp_path)[name]
    before = sorted(tmp_path.iterdir())
    args = [a.format(src=path, tmp=tmp_path, robot=default_config) for a in cmd]
    res = runner.invoke(app, args)
    assert res.exit_code == 1, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert lines[0].endswith(f"; convert it with: cablecal import {path} --out DATASET.csv")
    assert sorted(tmp_path.iterdir()) == before
