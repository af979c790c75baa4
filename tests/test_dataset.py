"""Dataset format: round trip, sidecar, and every reader error case (file:line:column)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cablecal.data.dataset import (
    Dataset,
    make_meta,
    read_dataset,
    repeated_targets,
    sidecar_path,
    write_dataset,
)
from cablecal.errors import InputError

HEADER = "target_x,target_y,target_z,measured_x,measured_y,measured_z"


def _ds(n=5, seed=0, **kw):
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 3))
    return Dataset(target_m=t, measured_m=t - rng.normal(0, 0.01, (n, 3)), **kw)


@pytest.mark.fast
def test_round_trip_with_optional_columns(tmp_path):
    ds = _ds(
        7, payload_kg=np.full(7, 17.0), cables_m=np.random.default_rng(1).uniform(1, 8, (7, 4))
    )
    path = write_dataset(tmp_path / "d.csv", ds, make_meta(payload_kg=17.0, seed=3))
    back = read_dataset(path)
    np.testing.assert_allclose(back.target_m, ds.target_m, atol=1e-9)
    np.testing.assert_allclose(back.measured_m, ds.measured_m, atol=1e-9)
    np.testing.assert_allclose(back.payload_kg, 17.0)
    np.testing.assert_allclose(back.cables_m, ds.cables_m, atol=1e-8)
    np.testing.assert_allclose(back.error_m, ds.target_m - ds.measured_m, atol=1e-9)
    meta = json.loads(sidecar_path(path).read_text())
    assert meta["units"] == "m" and meta["frame"] == "robot" and meta["seed"] == 3
    assert meta["rows"] == 7 and meta["sha256"] == back.sha256
    assert back.meta["payload_kg"] == 17.0


@pytest.mark.fast
def test_same_data_same_bytes(tmp_path):
    a = write_dataset(tmp_path / "a.csv", _ds(), make_meta())
    b = write_dataset(tmp_path / "b.csv", _ds(), make_meta())
    assert a.read_bytes() == b.read_bytes()
    assert json.loads(sidecar_path(a).read_text()) == json.loads(sidecar_path(b).read_text())


@pytest.mark.fast
def test_extra_columns_ignored_and_no_sidecar(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("note," + HEADER + "\nhello,1,2,3,1.01,2.01,2.9\n")
    ds = read_dataset(p)
    assert len(ds) == 1 and ds.meta == {} and ds.payload_kg is None
    np.testing.assert_allclose(ds.error_m, [[-0.01, -0.01, 0.1]], atol=1e-12)


@pytest.mark.fast
def test_subset(tmp_path):
    ds = _ds(6, payload_kg=np.arange(1.0, 7.0))
    sub = ds.subset(np.array([0, 2]))
    assert len(sub) == 2 and sub.payload_kg.tolist() == [1.0, 3.0]


@pytest.mark.fast
@pytest.mark.parametrize(
    "content, message",
    [
        ("", "empty file"),
        ("   \n", "empty file"),
        (HEADER + "\n", "header only"),
        (
            "target_x,target_y,target_z,measured_x,measured_y\n1,2,3,4,5\n",
            "missing required column 'measured_z'",
        ),
        (
            "target_x,target_y,target_z,measured_x,measured_y,mesured_z\n1,2,3,4,5,6\n",
            "did you mean 'mesured_z'",
        ),
        (HEADER + "\n1,2,3,1,2,3\n1,2,nan,1,2,3\n", ":3: column 'target_z': value is nan"),
        (HEADER + "\n1,2,3,1,2,inf\n", ":2: column 'measured_z'"),
        (HEADER + "\n1,2,abc,1,2,3\n", ":2: column 'target_z': not a number: 'abc'"),
        (HEADER + "\n1,2,3,1,2\n", ":2: expected 6 columns"),
        (HEADER + "\n1500,200,300,1490,210,290\n", "too large for metres"),
        (HEADER + ",payload_kg\n1,2,3,1,2,3,-5\n", "'payload_kg': must be > 0"),
    ],
)
def test_reader_errors_name_file_line_column(tmp_path, content, message):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(InputError) as exc:
        read_dataset(p)
    assert message in str(exc.value)
    assert str(exc.value).startswith(str(p))


@pytest.mark.fast
def test_reader_missing_and_directory(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_dataset(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="is a directory"):
        read_dataset(tmp_path)


@pytest.mark.fast
def test_reader_bad_sidecar(tmp_path):
    p = write_dataset(tmp_path / "d.csv", _ds(), make_meta())
    sidecar_path(p).write_text("{broken")
    with pytest.raises(InputError, match="sidecar is not valid JSON"):
        read_dataset(p)
    sidecar_path(p).write_text(json.dumps({"units": "mm"}))
    with pytest.raises(InputError, match="units are 'mm'"):
        read_dataset(p)


@pytest.mark.fast
def test_write_refuses_nan(tmp_path):
    ds = _ds()
    ds.measured_m[0, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        write_dataset(tmp_path / "d.csv", ds, make_meta())
    assert not (tmp_path / "d.csv").exists()


@pytest.mark.fast
def test_repeated_targets_reported():
    t = np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0], [2, 2, 2], [1, 1, 1.0]])
    assert repeated_targets(t) == [[0, 2], [1, 4]]


@pytest.mark.fast
@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.binary(max_size=400))
def test_reader_never_crashes_on_random_bytes(tmp_path, data):
    p = tmp_path / "fuzz.csv"
    p.write_bytes(data)
    try:
        read_dataset(p)
    except InputError:
        pass


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.text(alphabet=st.sampled_from(list("0123456789.,-e\nabn ")), max_size=200))
def test_reader_never_crashes_on_csv_like_text(tmp_path, text):
    p = tmp_path / "fuzz.csv"
    p.write_text(HEADER + "\n" + text)
    try:
        read_dataset(p)
    except InputError:
        pass
