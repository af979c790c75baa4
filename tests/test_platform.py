"""Platform robots: rotations, the [platform] config, the platform IK and the 6-DOF statics.

The float64 oracle is checked against an independent energy minimisation (NumPy energy in Euler
angles, SciPy BFGS: ``tests/platform_reference.py``), and a platform collapsed to one point
against the point-mass oracle.
"""

from __future__ import annotations

import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal.errors import ConfigError
from cablecal.rotation import (
    exp_rotvec,
    left_jacobian,
    log_rotation,
    matrix_to_quaternion,
    orientation_error_rad,
    quaternion_to_matrix,
)
from cablecal.sim.config import load_robot, robot_from_dict

from . import platform_reference as ref
from .conftest import ROOT


@pytest.fixture(autouse=True)
def _float64():
    """float64 for this file's tests only (the float32 programs of other files stay float32)."""
    with jax.enable_x64(True):
        yield


def _rotvecs(n: int, seed: int, scale: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 3)) * scale


@pytest.mark.fast
def test_rotation_vector_round_trip_and_small_angles():
    # jitted: one program each instead of an eager compile of every operation (~9 s of CPU)
    w = np.concatenate([_rotvecs(50, 0), _rotvecs(5, 1, 1e-5), np.zeros((1, 3))])
    rot = np.asarray(jax.jit(exp_rotvec)(jnp.asarray(w)))
    assert np.allclose(rot @ np.swapaxes(rot, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(rot), 1.0)
    big = np.linalg.norm(w, axis=1) < np.pi - 1e-3
    assert np.allclose(np.asarray(jax.jit(log_rotation)(jnp.asarray(rot)))[big], w[big], atol=1e-10)
    # the Hessian at the identity is exact (the oracle's Newton step takes it there):
    # d2/dwi dwj sum(exp(w) v) at 0 is sum(e_i x (e_j x v) + e_j x (e_i x v)) / 2
    v = np.array([0.3, -0.2, 0.5])
    h = np.asarray(jax.jit(jax.hessian(lambda x: jnp.sum(exp_rotvec(x) @ v)))(jnp.zeros(3)))
    eye = np.eye(3)
    cross2 = lambda a, b: np.cross(a, np.cross(b, v)).sum()  # noqa: E731
    expected = np.array([[0.5 * (cross2(a, b) + cross2(b, a)) for b in eye] for a in eye])
    assert np.allclose(h, expected, atol=1e-12)


@pytest.mark.fast
def test_left_jacobian_is_the_derivative_of_exp():
    w = jnp.asarray(_rotvecs(1, 2)[0])
    d = jnp.asarray(_rotvecs(1, 3, 1e-6)[0])
    lhs = exp_rotvec(w + d)
    rhs = exp_rotvec(left_jacobian(w) @ d) @ exp_rotvec(w)
    assert np.abs(np.asarray(lhs - rhs)).max() < 1e-11


@pytest.mark.fast
@pytest.mark.parametrize("order", ["wxyz", "xyzw"])
def test_quaternions_both_orders(order):
    rot = np.asarray(exp_rotvec(jnp.asarray(_rotvecs(40, 4, 1.5))))
    q = matrix_to_quaternion(jnp.asarray(rot), order=order)
    assert np.allclose(np.asarray(quaternion_to_matrix(q, order=order)), rot, atol=1e-12)
    scalar = np.asarray(q)[:, 0 if order == "wxyz" else 3]
    assert np.all(scalar >= 0)
    with pytest.raises(ValueError, match="quaternion order"):
        quaternion_to_matrix(q, order="wzyx")


@pytest.mark.fast
def test_orientation_error_is_the_world_frame_rotation_vector():
    cmd = exp_rotvec(jnp.array([0.1, -0.4, 0.2]))
    err = jnp.array([1e-3, -2e-3, 0.5e-3])
    meas = exp_rotvec(err) @ cmd
    assert np.allclose(np.asarray(orientation_error_rad(meas, cmd)), err, atol=1e-12)


# ----------------------------------------------------------------------------- config


def _cfg(name: str) -> dict:
    return tomllib.loads((ROOT / "configs" / f"{name}.toml").read_text())


@pytest.mark.fast
def test_builtin_platform_robots_load():
    p4, cg = load_robot("platform4"), load_robot("cogiro")
    assert p4.platform is not None and p4.platform.n_attachments == 4
    assert cg.platform is not None and cg.platform.n_attachments == 8
    assert load_robot("default").platform is None
    assert "platform" in p4.config and "platform" not in load_robot("default").config
    true = cg.platform.true()
    assert np.allclose(true.attachments_m - cg.platform.attachments_m,
                       cg.platform.errors.attachment_offset_m)  # fmt: skip


@pytest.mark.fast
@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda p: p.update(attachments_m=p["attachments_m"][:3]), "one point per cable"),
        (lambda p: p["attachments_m"].__setitem__(1, p["attachments_m"][0]), "coincide"),
        (lambda p: p.update(reflectors_m=[[0, 0, 0], [0.1, 0, 0]]), "at least 3 points"),
        (lambda p: p.update(reflectors_m=[[0, 0, 0], [0.1, 0, 0], [0.3, 0, 0]]), "collinear"),
        (lambda p: p.update(inertia_kg_m2=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]), "positive def"),
        (lambda p: p.update(attachment_offset_m=[[0, 0, 0]]), "attachment_offset_m"),
        (lambda p: p.update(spin_rad=1.0), "unknown key 'platform.spin_rad'"),
    ],
)
def test_bad_platform_configs_name_the_key(edit, needle):
    cfg = _cfg("platform4")
    edit(cfg["platform"])
    with pytest.raises(ConfigError, match=needle) as info:
        robot_from_dict(cfg, source="p.toml")
    assert "p.toml" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.fast
def test_platform_ik_uses_the_attachment_points_and_the_commanded_orientation():
    from cablecal.sim.robot import command_lengths, ik

    robot = load_robot("cogiro")
    target = np.array([[0.5, -1.0, 1.5], [2.0, 1.0, 2.0]])
    w = np.array([0.02, -0.01, 0.03])
    rot = np.asarray(exp_rotvec(jnp.asarray(w)))
    b, t = np.asarray(robot.platform.attachments_m), np.asarray(robot.platform.tool_m)
    r = target - rot @ t
    points = r[:, None, :] + b @ rot.T
    expected = np.linalg.norm(np.asarray(robot.anchors_m) - points, axis=-1)
    got = np.asarray(ik(robot, jnp.asarray(target), pulley=False, rotvec_rad=jnp.asarray(w)))
    assert np.allclose(got, expected, atol=1e-12)
    point_mass = robot.replace(platform=robot.platform.replace(controller_attachments=False))
    plain = np.linalg.norm(np.asarray(robot.anchors_m) - target[:, None, :], axis=-1)
    assert np.allclose(np.asarray(command_lengths(point_mass, jnp.asarray(target))), plain)


# ----------------------------------------------------------------------------- statics


def _statics_case(robot, target, short):
    from cablecal.sim.platform import mass_properties
    from cablecal.sim.platform_oracle import platform_statics

    plat = robot.platform.true()
    anchors = np.asarray(robot.anchors_m) + np.asarray(robot.errors.anchor_offset_m)
    b = np.asarray(plat.attachments_m)
    rest = np.linalg.norm(anchors - (target + b), axis=1) * (1.0 - short)
    mass, com = mass_properties(plat, 17.0)
    ea = float(robot.cable_ea_n)
    s = platform_statics(anchors, rest, ea, b, np.asarray(com), float(mass))
    return s, (anchors, b, rest, ea, np.asarray(com), float(mass))


@pytest.mark.parametrize("name, short", [("platform4", 0.0015), ("cogiro", 0.001)])
def test_platform_oracle_matches_an_independent_energy_minimisation(name, short):
    from cablecal.sim.platform_oracle import equilibrium

    robot = load_robot(name)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    targets = lo + (hi - lo) * np.array([[0.5, 0.5, 0.5], [0.9, 0.8, 0.2], [0.1, 0.15, 0.95]])
    tilts = []
    for target in targets:
        s, args = _statics_case(robot, target, short)
        r, rot = equilibrium(jnp.asarray(target), jnp.eye(3), s, iterations=40)
        r_ref, rot_ref, gnorm = ref.rest_pose(target, np.eye(3), *args)
        assert gnorm < 1e-6
        assert np.abs(np.asarray(r) - r_ref).max() < 1e-9
        drot = np.linalg.norm(np.asarray(log_rotation(jnp.asarray(np.asarray(rot) @ rot_ref.T))))
        assert drot < 1e-9
        tilts.append(np.linalg.norm(np.asarray(log_rotation(rot))))
    if name == "platform4":  # underactuated: the statics tilt it off-centre, never assumed level
        assert max(tilts) > 0.1


def test_a_platform_collapsed_to_a_point_is_the_point_mass():
    from cablecal.sim import oracle
    from cablecal.sim.platform_oracle import equilibrium, platform_statics

    robot = load_robot("default")
    anchors = np.asarray(robot.anchors_m)
    target = np.array([1.2, -0.4, 0.6])
    rest = np.asarray(oracle.cable_lengths(jnp.asarray(target), jnp.asarray(anchors),
                                           radius_m=0.02, pulley=True)) * 0.999  # fmt: skip
    k = 6e4 / rest
    x = oracle.equilibrium(jnp.asarray(target), jnp.asarray(anchors), jnp.asarray(rest),
                           jnp.asarray(k), jnp.float64(17.0), radius_m=0.02, pulley=True,
                           iterations=30)  # fmt: skip
    s = platform_statics(anchors, rest, 6e4, np.zeros((4, 3)), np.zeros(3), 17.0, 0.02)
    r, _ = equilibrium(jnp.asarray(target), jnp.eye(3), s, pulley=True, iterations=30)
    assert np.abs(np.asarray(r) - np.asarray(x)).max() < 1e-10


# ----------------------------------------------------------------------------- measured pose


@pytest.mark.fast
def test_rigid_fit_recovers_the_pose_and_the_tool_point():
    from cablecal.data.pose import pose_from_reflectors

    robot = load_robot("platform4")
    refl = np.asarray(robot.platform.reflectors_m)
    tool = np.array([0.01, -0.02, -0.15])
    rng = np.random.default_rng(5)
    w = rng.normal(size=(20, 3)) * 0.5
    rot = np.asarray(exp_rotvec(jnp.asarray(w)))
    r = rng.uniform(-1, 1, (20, 3))
    measured = r[:, None, :] + np.einsum("nij,kj->nki", rot, refl)
    tool_m, rot_fit, rms = pose_from_reflectors(refl, measured, tool)
    assert np.allclose(rot_fit, rot, atol=1e-12) and np.all(rms < 1e-12)
    assert np.allclose(tool_m, r + rot @ tool, atol=1e-12)
    noisy = measured + rng.normal(size=measured.shape) * 20e-6
    _, rot_n, rms_n = pose_from_reflectors(refl, noisy, tool)
    angle = np.linalg.norm(
        np.asarray(orientation_error_rad(jnp.asarray(rot_n), jnp.asarray(rot))), axis=1
    )
    assert np.all(rms_n > 5e-6) and np.mean(angle) < 2e-4  # 20 um on a 0.4 m set: ~0.1 mrad


@pytest.mark.fast
def test_rigid_fit_refuses_too_few_or_collinear_reflectors():
    from cablecal.data.pose import rigid_fit
    from cablecal.errors import InputError

    line = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.3, 0, 0]])
    with pytest.raises(InputError, match="collinear"):
        rigid_fit(line, line[None])
    with pytest.raises(InputError, match="at least 3"):
        rigid_fit(line[:2], line[None, :2])
