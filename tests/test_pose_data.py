"""Pose data: orientation columns of a dataset, their import (quaternions, rotation vectors,
reflectors with the platform's config), the registration's rotation, orientation metrics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, dataset_to_csv, read_dataset, write_dataset
from cablecal.data.importing import ImportOptions, import_file, read_external
from cablecal.data.orientation import (
    matrix_to_rotvec,
    quaternion_to_matrix,
    rotate_rotvecs,
    rotvec_to_matrix,
)
from cablecal.data.payloads import combine_datasets
from cablecal.data.platformfile import PlatformPoints, read_platform_points
from cablecal.errors import ConfigError, InputError
from cablecal.metrics import rotation_metrics

ROOT = Path(__file__).resolve().parents[1]
POS = "target_x,target_y,target_z,measured_x,measured_y,measured_z"
PLATFORM4 = ROOT / "cablecal" / "robots" / "platform4.toml"
TOOL_M = np.array([0.05, -0.02, -0.15])  # a tool point off the platform origin


def _poses(n=6, seed=0, max_angle=0.4):
    """Known poses: tool-point targets, rotation vectors and platform origins."""
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(n, 3))
    w *= rng.uniform(0.01, max_angle, (n, 1)) / np.linalg.norm(w, axis=1, keepdims=True)
    origin = rng.uniform([-3.0, -1.0, 0.2], [3.0, 1.0, 1.0], (n, 3))
    return origin, w


def _csv(path, header, rows, fmt="{:.12f}"):
    path.write_text(header + "\n" + "\n".join(",".join(fmt.format(v) for v in r) for r in rows))
    return path


def _config(tmp_path, *, tool=TOOL_M, reflectors=None, platform=True):
    """platform4's config with another tool point (or reflectors, or no [platform])."""
    text = PLATFORM4.read_text()
    if not platform:
        text = text[: text.index("[platform]")]
    text = text.replace("tool_m = [0.0, 0.0, 0.0]", f"tool_m = {list(map(float, tool))}")
    if reflectors is not None:
        old = "reflectors_m = [[-0.2, -0.2, 0.0], [0.2, -0.2, 0.0], [0.0, 0.2, 0.0]]"
        text = text.replace(old, f"reflectors_m = {reflectors}")
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- the dataset


@pytest.mark.fast
def test_round_trip_with_orientation_columns(tmp_path):
    origin, w = _poses()
    _, w_cmd = _poses(seed=1, max_angle=0.05)
    station = np.array(list("aabbcc"))
    ds = Dataset(origin, origin + 1e-3, station=station, measured_rot_rad=w, target_rot_rad=w_cmd)
    path = write_dataset(tmp_path / "p.csv", ds)
    header = path.read_text().splitlines()[0]
    assert (
        header == f"{POS},target_rx,target_ry,target_rz,measured_rx,measured_ry,measured_rz,station"
    )
    back = read_dataset(path)
    np.testing.assert_allclose(back.measured_rot_rad, w, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(back.target_rot_rad, w_cmd, rtol=1e-9, atol=1e-12)
    assert list(back.station) == list("aabbcc")
    sub = back.subset(np.array([False, True, True, False, False, True]))
    np.testing.assert_array_equal(sub.measured_rot_rad, back.measured_rot_rad[[1, 2, 5]])
    np.testing.assert_array_equal(sub.target_rot_rad, back.target_rot_rad[[1, 2, 5]])
    assert dataset_to_csv(back) == path.read_text()  # the written text reads back to itself


@pytest.mark.fast
def test_position_only_bytes_unchanged():
    t = np.array([[0.1, 0.2, 0.3], [1.0, -2.5, 0.75]])
    m = t - [0, 0, 0.0123456789012]
    cables = np.array([[1.1, 2.2], [3.3, 4.4]])
    ds = Dataset(t, m, np.array([5.0, 17.0]), cables, station=np.array(["a", "7"]))
    assert dataset_to_csv(ds) == (  # the bytes of cablecal 0.2.0
        f"{POS},payload_kg,cable_1,cable_2,station\n"
        "0.1,0.2,0.3,0.1,0.2,0.2876543211,5,1.1,2.2,a\n"
        "1,-2.5,0.75,1,-2.5,0.7376543211,17,3.3,4.4,7\n"
    )
    old = ROOT / "tests" / "fixtures" / "models_0_1_0" / "test_33kg.csv"
    back = read_dataset(old)
    assert back.measured_rot_rad is None and back.target_rot_rad is None
    assert dataset_to_csv(back).encode() == old.read_bytes()


@pytest.mark.fast
@pytest.mark.parametrize(
    "extra,values,needle",
    [
        (",measured_rx,measured_ry", ",0.1,0.2", "column 'measured_rz' missing"),
        (",target_rz", ",0.1", "column 'target_rx' missing"),
        (",measured_rx,measured_ry,measured_rz", ",3.0,1.0,0.5", "p.csv:2: columns 'measured_rx"),
        (",target_rx,target_ry,target_rz", ",0,0,nan", "p.csv:2: column"),
    ],
)
def test_partial_triple_and_angles_beyond_pi_refused(tmp_path, extra, values, needle):
    path = tmp_path / "p.csv"
    path.write_text(f"{POS}{extra}\n0,0,0,0,0,0{values}\n")
    with pytest.raises(InputError, match=needle):
        read_dataset(path)


@pytest.mark.fast
def test_write_refuses_angles_beyond_pi(tmp_path):
    ds = Dataset(
        np.zeros((2, 3)), np.zeros((2, 3)), measured_rot_rad=np.array([[0, 0, 0.1], [4.0, 0, 0]])
    )
    with pytest.raises(InputError, match="row 2: columns 'measured_rx,measured_ry,measured_rz'"):
        write_dataset(tmp_path / "p.csv", ds)
    assert not (tmp_path / "p.csv").exists()
    edge = np.array([[0.0, 0.0, math.pi], [0.0, 0.0, 0.0]])  # an angle of pi is one
    write_dataset(
        tmp_path / "e.csv", Dataset(np.zeros((2, 3)), np.zeros((2, 3)), measured_rot_rad=edge)
    )
    np.testing.assert_allclose(read_dataset(tmp_path / "e.csv").measured_rot_rad, edge, atol=1e-9)


@pytest.mark.fast
def test_combine_keeps_orientations_and_refuses_a_mix():
    w = np.full((2, 3), 0.01)
    a = Dataset(np.zeros((2, 3)), np.zeros((2, 3)), np.full(2, 5.0), measured_rot_rad=w, source="a")
    b = Dataset(
        np.ones((2, 3)), np.ones((2, 3)), np.full(2, 9.0), measured_rot_rad=2 * w, source="b"
    )
    both = combine_datasets([a, b])
    np.testing.assert_array_equal(both.measured_rot_rad, np.r_[w, 2 * w])
    assert both.target_rot_rad is None
    bare = Dataset(np.ones((2, 3)), np.ones((2, 3)), np.full(2, 9.0), source="bare")
    with pytest.raises(InputError, match="bare: no orientation columns"):
        combine_datasets([a, bare])


# ----------------------------------------------------------------------------- the rotations


def test_numpy_rotations_match_the_jax_ones():
    import jax.numpy as jnp

    from cablecal import rotation

    _, w = _poses(n=20, max_angle=3.0)
    w[0] = 0.0
    rot = rotvec_to_matrix(w)
    np.testing.assert_allclose(rot, rotation.exp_rotvec(jnp.asarray(w, jnp.float32)), atol=1e-6)
    np.testing.assert_allclose(matrix_to_rotvec(rot), w, atol=1e-12)
    for order in ("wxyz", "xyzw"):
        q = np.asarray(rotation.matrix_to_quaternion(jnp.asarray(rot, jnp.float32), order=order))
        np.testing.assert_allclose(quaternion_to_matrix(q, order=order), rot, atol=1e-6)


# ----------------------------------------------------------------------------- the import


def _quaternion_file(tmp_path, order):
    origin, w = _poses()
    rot = rotvec_to_matrix(w)
    tr = np.trace(rot, axis1=1, axis2=2)
    qw = np.sqrt(1.0 + tr) / 2.0  # angles < pi/2: no small scalar part
    xyz = np.stack(
        [rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0], rot[:, 1, 0] - rot[:, 0, 1]], 1
    ) / (4 * qw[:, None])
    q = np.c_[qw, xyz] if order == "wxyz" else np.c_[xyz, qw]
    head = f"{POS},measured_q1,measured_q2,measured_q3,measured_q4"
    return _csv(tmp_path / f"q_{order}.csv", head, np.c_[origin, origin, q]), w


@pytest.mark.fast
def test_quaternion_import_both_orders_give_the_same_rotation_vectors(tmp_path):
    got = {}
    for order in ("wxyz", "xyzw"):
        src, w = _quaternion_file(tmp_path, order)
        r = import_file(src, tmp_path / f"o_{order}.csv", ImportOptions(quaternion_order=order))
        assert r["orientation"]["measured"] == f"quaternion columns ({order})"
        got[order] = read_dataset(tmp_path / f"o_{order}.csv").measured_rot_rad
        np.testing.assert_allclose(got[order], w, atol=1e-9)
        side = json.loads((tmp_path / f"o_{order}.json").read_text())
        assert side["orientation"]["measured_frame"] == "as read"
    np.testing.assert_allclose(got["wxyz"], got["xyzw"], atol=1e-11)
    src, _ = _quaternion_file(tmp_path, "wxyz")  # read in the other order: another rotation
    wrong = read_external(src, ImportOptions(quaternion_order="xyzw")).measured_rot_rad
    assert np.abs(wrong - got["wxyz"]).max() > 0.1


@pytest.mark.fast
def test_quaternion_without_order_refused_in_one_line(tmp_path, runner):
    src, _ = _quaternion_file(tmp_path, "wxyz")
    with pytest.raises(InputError, match="never guessed") as err:
        read_external(src)
    assert err.value.param == "quaternion_order"
    res = runner.invoke(app, ["import", str(src), "--out", str(tmp_path / "o.csv")])
    assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1
    assert res.stderr.startswith("error: --quaternion-order: "), res.stderr
    assert not (tmp_path / "o.csv").exists()
    res = runner.invoke(
        app,
        ["import", str(src), "--quaternion-order", "wxyz", "--out", str(tmp_path / "o.csv")],
    )
    assert res.exit_code == 0, res.output
    assert "orientation: measured quaternion columns (wxyz)" in res.stdout


@pytest.mark.fast
def test_rotation_vector_import_and_mm_units(tmp_path):
    origin, w = _poses()
    head = f"{POS},measured_rx,measured_ry,measured_rz,target_rx,target_ry,target_rz"
    src = _csv(tmp_path / "rv.csv", head, np.c_[origin * 1e3, origin * 1e3, w, 0.5 * w])
    ds = read_external(src, ImportOptions(units="mm"))
    np.testing.assert_allclose(ds.measured_m, origin, atol=1e-12)
    np.testing.assert_allclose(ds.measured_rot_rad, w, atol=1e-12)  # angles not scaled
    np.testing.assert_allclose(ds.target_rot_rad, 0.5 * w, atol=1e-12)
    assert ds.meta["orientation"]["target"] == "rotation vector columns (rad)"
    src = _csv(
        tmp_path / "rv2.csv", f"{POS},measured_rx,measured_ry", np.c_[origin, origin, w[:, :2]]
    )
    with pytest.raises(InputError, match="column 'measured_rz' missing"):
        read_external(src)


def _reflector_file(
    tmp_path, origin, w, reflectors, numbers=(1, 2, 3), name="refl.csv", tool_m=TOOL_M, target=None
):
    """Reflector readings of known poses (noise 0) beside targets (default: 10 mm off the tool
    point)."""
    rot = rotvec_to_matrix(w)
    tool = origin + np.einsum("nij,j->ni", rot, tool_m)
    cols, parts = [], [tool + 0.01 if target is None else target]
    for j in numbers:
        cols += [f"reflector{j}_{a}" for a in "xyz"]
        parts.append(origin + np.einsum("nij,j->ni", rot, reflectors[j - 1]))
    head = "target_x,target_y,target_z," + ",".join(cols)
    return _csv(tmp_path / name, head, np.concatenate(parts, axis=1)), tool


@pytest.mark.fast
def test_reflector_import_recovers_the_pose_and_the_tool_point(tmp_path, runner):
    config = _config(tmp_path)
    pts = read_platform_points(config)
    np.testing.assert_array_equal(pts.tool_m, TOOL_M)
    origin, w = _poses()
    src, tool = _reflector_file(tmp_path, origin, w, pts.reflectors_m)
    res = runner.invoke(
        app,
        ["import", str(src), "--config", str(config), "--out", str(tmp_path / "o.csv"), "--json"],
    )
    assert res.exit_code == 0, res.output
    ds = read_dataset(tmp_path / "o.csv")
    np.testing.assert_allclose(ds.measured_m, tool, atol=1e-9)
    np.testing.assert_allclose(ds.measured_rot_rad, w, atol=1e-9)
    side = ds.meta["orientation"]
    assert side["measured"].startswith("reflectors: rigid fit")
    assert side["reflectors"] == ["reflector1", "reflector2", "reflector3"]
    assert side["config"] == str(config) and side["tool_m"] == TOOL_M.tolist()
    assert side["reflector_rms_mm"]["max"] < 1e-6
    builtin = read_external(src, ImportOptions(config="platform4"))  # tool point at the origin
    np.testing.assert_allclose(builtin.measured_m, origin, atol=1e-9)


@pytest.mark.fast
def test_reflector_sets_refused(tmp_path):
    origin, w = _poses()
    pts = read_platform_points(_config(tmp_path))
    few, _ = _reflector_file(tmp_path, origin, w, pts.reflectors_m, (1, 3), "few.csv")
    with pytest.raises(InputError, match="columns reflector1,reflector3: a pose needs at least 3"):
        read_external(few, ImportOptions(config=pts))
    line = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.1, 0.0]]
    on_line = read_platform_points(_config(tmp_path, reflectors=line))
    src, _ = _reflector_file(tmp_path, origin, w, on_line.reflectors_m, (1, 2, 3), "line.csv")
    with pytest.raises(
        InputError, match="reflector1,reflector2,reflector3: the reflector points are collinear"
    ):
        read_external(src, ImportOptions(config=on_line))
    four, _ = _reflector_file(tmp_path, origin, w, line, (1, 2, 4), "four.csv")
    with pytest.raises(
        InputError, match="column 'reflector4_x': the config's platform.reflectors_m has only 3"
    ):
        read_external(four, ImportOptions(config=pts))
    src, _ = _reflector_file(tmp_path, origin, w, pts.reflectors_m)
    with pytest.raises(InputError, match="need the robot config's platform") as err:
        read_external(src)
    assert err.value.param == "config"
    with pytest.raises(ConfigError, match=r"no \[platform\] section") as err:
        read_external(src, ImportOptions(config=_config(tmp_path, platform=False)))
    assert err.value.param == "config"
    both = tmp_path / "both.csv"
    text = src.read_text().splitlines()
    both.write_text("\n".join([text[0] + ",measured_x", *(r + ",0" for r in text[1:])]))
    with pytest.raises(InputError, match="reflector columns and column 'measured_x'"):
        read_external(both, ImportOptions(config=pts))


@pytest.mark.fast
def test_registration_rotates_the_orientation(tmp_path):
    """Tracker readings of known robot-frame poses: the rigid fit on positions recovers the
    frame, and R_robot = R_reg R_tracker gives back the robot-frame orientations."""
    reg = rotvec_to_matrix(np.array([0.01, -0.02, 0.3]))
    shift = np.array([0.5, -0.2, 0.1])
    origin, w = _poses(n=12)
    tracker = (origin - shift) @ reg  # robot = reg @ tracker + shift
    w_tracker = rotate_rotvecs(reg.T, w)
    head = f"{POS},measured_rx,measured_ry,measured_rz"
    src = _csv(tmp_path / "t.csv", head, np.c_[origin, tracker, w_tracker])
    for opts in (ImportOptions(register="rigid"), ImportOptions(register="similarity")):
        ds = read_external(src, opts)
        np.testing.assert_allclose(ds.measured_m, origin, atol=1e-9)
        np.testing.assert_allclose(ds.measured_rot_rad, w, atol=1e-9)
        assert ds.meta["orientation"]["measured_frame"].startswith("rotated by the transform")
    raw = read_external(src)
    np.testing.assert_allclose(raw.measured_rot_rad, w_tracker, atol=1e-12)
    pts = PlatformPoints(np.array([[0.0, 0, 0], [0.3, 0, 0], [0, 0.3, 0]]), np.zeros(3))
    refl, _ = _reflector_file(
        tmp_path, tracker, w_tracker, pts.reflectors_m, tool_m=np.zeros(3), target=origin
    )
    ds = read_external(refl, ImportOptions(register="rigid", config=pts))
    np.testing.assert_allclose(ds.measured_rot_rad, w, atol=1e-9)


# ----------------------------------------------------------------------------- metrics


@pytest.mark.fast
def test_rotation_metrics():
    err = np.array([[0.003, 0.0, -0.004], [0.0, -0.001, 0.0]])
    m = rotation_metrics(err)
    assert m["n"] == 2
    assert m["mae_rot_mrad"] == pytest.approx(3.0)  # (5 + 1) / 2
    assert m["max_rot_mrad"] == pytest.approx(5.0)
    assert [m[f"mae_rot_{a}_mrad"] for a in "xyz"] == pytest.approx([1.5, 0.5, 2.0])
    with pytest.raises(ValueError):
        rotation_metrics(np.zeros((0, 3)))
