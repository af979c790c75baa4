"""The dataset's optional ``station`` column: read, written, kept by subsets and stacking, set
by ``import --station``; a paired import whose files disagree on a row's station is refused."""

from __future__ import annotations

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, read_dataset, write_dataset
from cablecal.data.importing import ImportOptions, import_file
from cablecal.data.payloads import combine_datasets
from cablecal.errors import InputError


def _ds(n=6, payload=5.0, station=None, seed=0):
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 3))
    return Dataset(t, t + 1e-3, np.full(n, payload), station=station)


@pytest.mark.fast
def test_files_without_a_station_column_load_unchanged(tmp_path):
    p = write_dataset(tmp_path / "a.csv", _ds(), make_meta())
    assert p.read_text().splitlines()[0].endswith("payload_kg")
    assert read_dataset(p).station is None


@pytest.mark.fast
def test_station_column_round_trip_subset_and_stacking(tmp_path):
    st = np.array(["A", "A", "2", "2", "B-1", "B-1"])
    p = write_dataset(tmp_path / "a.csv", _ds(station=st), make_meta())
    assert p.read_text().splitlines()[0].endswith(",station")
    ds = read_dataset(p)
    assert ds.station.tolist() == st.tolist()
    assert ds.subset(np.array([1, 4])).station.tolist() == ["A", "B-1"]
    other = read_dataset(write_dataset(tmp_path / "b.csv", _ds(4, 9.0, np.full(4, "C")), {}))
    both = combine_datasets([ds, other])
    assert both.station.tolist() == [*st.tolist(), "C", "C", "C", "C"]
    bare = read_dataset(write_dataset(tmp_path / "c.csv", _ds(3, 7.0), {}))
    with pytest.raises(InputError, match="no 'station' column"):
        combine_datasets([ds, bare])


@pytest.mark.fast
def test_a_bad_station_cell_names_the_line(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text(
        "target_x,target_y,target_z,measured_x,measured_y,measured_z,station\n"
        "0,0,0,0,0,0,A\n0,0,0,0,0,0,a b\n"
    )
    with pytest.raises(InputError, match=r"bad.csv:3: column 'station': 'a b'"):
        read_dataset(p)


def _write(path, rows, header):
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


@pytest.mark.fast
def test_import_station_option_and_column(tmp_path):
    t = np.random.default_rng(1).uniform(-1, 1, (8, 3)).round(4)
    src = _write(
        tmp_path / "s.csv",
        np.c_[t, t],
        "target_x,target_y,target_z,measured_x,measured_y,measured_z",
    )
    r = import_file(src, tmp_path / "o.csv", ImportOptions(station="B"))
    assert r["rows_out"] == 8
    assert read_dataset(tmp_path / "o.csv").station.tolist() == ["B"] * 8
    with pytest.raises(InputError, match="not a station label") as exc:
        import_file(src, tmp_path / "x.csv", ImportOptions(station="a,b"))
    assert exc.value.param == "station"
    # a station column of the source is kept; --station on top of it is refused
    lab = [["1"], ["1"], ["1"], ["1"], ["2"], ["2"], ["2"], ["2"]]
    col = _write(
        tmp_path / "c.csv",
        np.c_[t, t, lab],
        "target_x,target_y,target_z,measured_x,measured_y,measured_z,station",
    )
    import_file(col, tmp_path / "p.csv")
    assert read_dataset(tmp_path / "p.csv").station.tolist() == ["1"] * 4 + ["2"] * 4
    with pytest.raises(InputError, match="already has a station column"):
        import_file(col, tmp_path / "x.csv", ImportOptions(station="3"))
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.fast
def test_paired_import_keeps_one_station_per_row(tmp_path, runner):
    t = np.random.default_rng(2).uniform(-1, 1, (6, 3)).round(4)
    lab = np.array([["A"]] * 3 + [["B"]] * 3)
    a = _write(tmp_path / "t.csv", np.c_[t, lab], "target_x,target_y,target_z,station")
    b = _write(tmp_path / "m.csv", np.c_[t, lab], "measured_x,measured_y,measured_z,station")
    import_file(a, tmp_path / "ok.csv", ImportOptions(paired=b))
    assert read_dataset(tmp_path / "ok.csv").station.tolist() == ["A"] * 3 + ["B"] * 3
    lab2 = lab.copy()
    lab2[4] = "A"  # the measured file's station changes at another row than the targets'
    c = _write(tmp_path / "m2.csv", np.c_[t, lab2], "measured_x,measured_y,measured_z,station")
    before = sorted(tmp_path.iterdir())
    res = runner.invoke(
        app, ["import", str(a), "--paired", str(c), "--out", str(tmp_path / "o.csv")]
    )
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --paired: "), res.stderr
    assert "t.csv:6: station 'B', but" in lines[0] and "m2.csv:6" in lines[0]
    assert sorted(tmp_path.iterdir()) == before
    res = runner.invoke(
        app,
        [
            "import",
            str(a),
            "--paired",
            str(b),
            "--station",
            "a b",
            "--out",
            str(tmp_path / "o.csv"),
        ],
    )
    assert res.exit_code == 1 and res.stderr.startswith("error: --station: ")
    assert sorted(tmp_path.iterdir()) == before
