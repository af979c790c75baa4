"""Frame registration: Kabsch/Umeyama recovers known transforms; save/load round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cablecal.data.registration import (
    Transform,
    apply_transform,
    euler_zyx_deg,
    identity,
    load_transform,
    register,
    save_transform,
)
from cablecal.errors import InputError


def _rot(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _tracker_data(scale=1.0, noise_m=1e-4, n=400, seed=0):
    """Targets in the robot frame; tracker readings = inverse of a known transform + noise."""
    rng = np.random.default_rng(seed)
    target = rng.uniform([-3.5, -1.5, 0.0], [3.5, 1.5, 1.2], (n, 3))
    T = Transform(_rot(0.3, -0.7, 12.0), np.array([0.03, 0.02, -0.5]), scale, "similarity")
    robot = target + rng.normal(0, noise_m, (n, 3))
    measured = (robot - T.translation_m) @ T.rotation / T.scale  # inverse map
    return target, measured, T


@pytest.mark.fast
@pytest.mark.parametrize("mode,scale", [("rigid", 1.0), ("similarity", 1.0 + 250e-6)])
def test_register_recovers_known_transform(mode, scale):
    target, measured, truth = _tracker_data(scale=scale)
    T = register(target, measured, mode=mode)
    cos = (np.trace(T.rotation.T @ truth.rotation) - 1) / 2
    assert math.degrees(math.acos(min(1.0, cos))) < 5e-3
    np.testing.assert_allclose(T.translation_m, truth.translation_m, atol=5e-5)
    assert T.scale == pytest.approx(scale, abs=2e-5)
    assert np.linalg.det(T.rotation) == pytest.approx(1.0)
    # residual at the noise level: mean |N(0, 0.1 mm)^3| is about 0.16 mm
    assert T.residual_mm["mean"] == pytest.approx(0.16, abs=0.03)
    np.testing.assert_allclose(apply_transform(T, measured), target, atol=1e-3)
    assert T.n_points == len(target) and T.mode == mode


@pytest.mark.fast
def test_rigid_keeps_scale_one_and_similarity_absorbs_it():
    target, measured, _ = _tracker_data(scale=1.02, noise_m=0.0)
    rigid = register(target, measured, mode="rigid")
    sim = register(target, measured, mode="similarity")
    assert rigid.scale == 1.0
    assert sim.scale == pytest.approx(1.02, rel=1e-9)
    assert sim.residual_mm["max"] < 1e-6 < rigid.residual_mm["mean"]


@pytest.mark.fast
def test_register_planar_points_gives_proper_rotation():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-1, 1, (50, 2)), np.zeros(50)]
    R = _rot(0, 0, 40)
    T = register(pts @ R.T + 1.0, pts, mode="rigid")
    assert np.linalg.det(T.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(T.rotation, R, atol=1e-9)


@pytest.mark.fast
def test_register_refuses_bad_input():
    line = np.c_[np.linspace(0, 1, 10), np.zeros(10), np.zeros(10)]
    with pytest.raises(InputError, match="collinear"):
        register(line, line, mode="rigid")
    with pytest.raises(InputError, match="at least 3"):
        register(np.zeros((2, 3)), np.zeros((2, 3)), mode="rigid")
    with pytest.raises(InputError, match="unknown mode"):
        register(np.zeros((5, 3)), np.zeros((5, 3)), mode="affine")
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        register(np.zeros((5, 3)), np.zeros((4, 3)), mode="rigid")


@pytest.mark.fast
def test_mode_none_is_identity_with_residual():
    t = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    T = register(t, t - [0.0, 0.0, 0.01], mode="none")
    assert T.mode == "identity"
    assert T.residual_mm["mean"] == pytest.approx(10.0)
    np.testing.assert_allclose(apply_transform(identity(), t), t)


@pytest.mark.fast
def test_euler_angles_and_apply_shapes():
    a = euler_zyx_deg(_rot(1.0, -2.0, 30.0))
    assert (a["roll_x"], a["pitch_y"], a["yaw_z"]) == pytest.approx((1.0, -2.0, 30.0))
    T = Transform(_rot(0, 0, 90), np.array([1.0, 0, 0]), 2.0)
    np.testing.assert_allclose(apply_transform(T, [1.0, 0, 0]), [1.0, 2.0, 0], atol=1e-12)
    assert apply_transform(T, np.zeros((4, 3))).shape == (4, 3)


@pytest.mark.fast
def test_save_load_round_trip(tmp_path):
    target, measured, _ = _tracker_data(scale=1.001)
    T = register(target, measured, mode="similarity")
    path = save_transform(tmp_path / "T.json", T, fitted_on="x.csv")
    d = json.loads(path.read_text())
    assert d["rotation_deg"]["yaw_z"] == pytest.approx(12.0, abs=0.01)
    assert d["translation_mm"][2] == pytest.approx(-500.0, abs=0.1)
    assert d["scale_ppm"] == pytest.approx(1000.0, abs=20)
    assert d["fitted_on"] == "x.csv" and d["residual_mm"]["mean"] > 0
    back = load_transform(path)
    np.testing.assert_allclose(back.rotation, T.rotation)
    np.testing.assert_allclose(back.translation_m, T.translation_m)
    assert back.scale == T.scale and back.mode == "similarity"
    np.testing.assert_allclose(apply_transform(back, measured), apply_transform(T, measured))


@pytest.mark.fast
def test_load_transform_errors_name_file_and_key(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_transform(tmp_path / "nope.json")
    with pytest.raises(InputError, match="directory"):
        load_transform(tmp_path)
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(InputError, match="bad.json: not valid JSON"):
        load_transform(bad)
    good = {"rotation": np.eye(3).tolist(), "translation_m": [0, 0, 0], "scale": 1.0}
    for key, value, msg in [
        ("rotation", [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "proper rotation"),
        ("rotation", [[1, 0], [0, 1]], "3x3"),
        ("translation_m", [0, 0], "translation_m"),
        ("scale", -1, "scale"),
    ]:
        bad.write_text(json.dumps({**good, key: value}))
        with pytest.raises(InputError, match=msg):
            load_transform(bad)
    bad.write_text(json.dumps({"rotation": good["rotation"], "scale": 1}))
    with pytest.raises(InputError, match="missing key 'translation_m'"):
        load_transform(bad)
