"""Robot config loading/validation and inverse kinematics against hand-computed values."""

from __future__ import annotations

import math
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cablecal.errors import ConfigError
from cablecal.robot import (
    command_lengths,
    forward_kinematics,
    ik,
    in_workspace,
    load_robot,
    pulley_geometry,
    robot_from_dict,
)


def _cfg(default_config):
    return tomllib.loads(default_config.read_text())


def test_default_config_loads(robot):
    assert robot.n_cables == 4
    assert robot.anchors_m.shape == (4, 3)
    np.testing.assert_allclose(robot.workspace_lo_m, [-3.5, -1.5, 0.0])
    np.testing.assert_allclose(robot.workspace_hi_m, [3.5, 1.5, 1.2])
    assert robot.payloads_kg == (5.0, 17.0, 33.0)
    assert len(robot.config_hash) == 64


def test_robot_is_a_pytree(robot):
    leaves = jax.tree_util.tree_leaves(robot)
    assert len(leaves) >= 9
    f = jax.jit(lambda r, t: ik(r, t))
    np.testing.assert_allclose(f(robot, jnp.zeros(3)), ik(robot, jnp.zeros(3)), rtol=1e-6)


def test_ik_straight_hand_computed(robot):
    # attachment point (0, 0, 0.3); anchor (-4, -1.5, 3): d = sqrt(16 + 2.25 + 7.29)
    expected = math.sqrt(4.0**2 + 1.5**2 + 2.7**2)
    np.testing.assert_allclose(ik(robot, jnp.zeros(3), pulley=False), [expected] * 4, rtol=1e-6)
    t = jnp.array([1.0, 0.5, 0.7])
    p = np.array([1.0, 0.5, 1.0])
    hand = [np.linalg.norm(p - a) for a in np.asarray(robot.anchors_m)]
    np.testing.assert_allclose(ik(robot, t, pulley=False), hand, rtol=1e-6)


def test_pulley_geometry_hand_computed():
    r = 0.1
    # point straight below the pulley's far side: wrap half a turn, free span = drop
    length, exit_m = pulley_geometry(jnp.zeros(3), jnp.array([2 * r, 0.0, -3.0]), r)
    np.testing.assert_allclose(length, r * math.pi + 3.0, rtol=1e-5)
    np.testing.assert_allclose(exit_m, [2 * r, 0.0, 0.0], atol=1e-6)
    # point level with the pulley top, far out: wrap a quarter turn, free span horizontal
    length, exit_m = pulley_geometry(jnp.zeros(3), jnp.array([5.0, 0.0, r]), r)
    np.testing.assert_allclose(length, r * math.pi / 2 + 5.0 - r, rtol=1e-5)
    np.testing.assert_allclose(exit_m, [r, 0.0, r], atol=1e-6)


def test_pulley_zero_radius_is_straight(robot):
    t = jnp.array([[0.3, -0.2, 0.5], [3.0, 1.0, 1.1]])
    a = jnp.asarray(robot.anchors_m)
    straight = ik(robot, t, pulley=False)
    zero = jnp.linalg.norm(t[:, None, :] + jnp.asarray(robot.attach_offset_m) - a, axis=-1)
    np.testing.assert_allclose(straight, zero, rtol=1e-6)
    np.testing.assert_allclose(
        pulley_geometry(a, t[:, None, :] + jnp.asarray(robot.attach_offset_m), 0.0)[0],
        straight,
        rtol=1e-6,
    )


def test_pulley_exit_point_consistent(robot):
    # the free span equals |p - exit| and the exit point lies on the pulley circle
    a = jnp.asarray(robot.anchors_m[0])
    p = jnp.array([1.0, 0.4, 1.3])
    r = 0.05
    length, exit_m = pulley_geometry(a, p, r)
    u = p - a
    e = jnp.array([u[0], u[1], 0.0]) / jnp.linalg.norm(u[:2])
    centre = a + r * e
    np.testing.assert_allclose(jnp.linalg.norm(exit_m - centre), r, rtol=1e-4)
    # cable leaves tangentially: (p - exit) is perpendicular to (exit - centre)
    np.testing.assert_allclose(jnp.dot(p - exit_m, exit_m - centre), 0.0, atol=1e-6)
    assert float(length) > float(jnp.linalg.norm(p - exit_m))


def test_ik_vectorised_shapes(robot):
    t = jnp.zeros((5, 7, 3))
    assert ik(robot, t).shape == (5, 7, 4)
    assert command_lengths(robot, t).shape == (5, 7, 4)


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-3.5, 3.5), st.floats(-1.4, 1.4), st.floats(0.0, 1.2), st.booleans()
)
def test_ik_forward_round_trip(robot, x, y, z, pulley):
    t = jnp.array([x, y, z])
    back = forward_kinematics(robot, ik(robot, t, pulley=pulley), pulley=pulley)
    np.testing.assert_allclose(back, t, atol=2e-4)


def test_in_workspace(robot):
    pts = jnp.array([[0.0, 0.0, 0.5], [3.6, 0.0, 0.5], [0.0, 0.0, -0.01]])
    assert in_workspace(robot, pts).tolist() == [True, False, False]
    assert in_workspace(robot, pts, margin_m=0.2).tolist() == [True, True, True]


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda c: c["cable"].pop("ea_n"), "missing key 'cable.ea_n'"),
        (lambda c: c["cable"].update(ea_n="stiff"), "'cable.ea_n' must be a finite number"),
        (lambda c: c["cable"].update(ea_n=-1.0), "'cable.ea_n' must be > 0"),
        (lambda c: c["payload"].update(masses_kg=[5.0, -3.0]), "'payload.masses_kg'"),
        (lambda c: c["cable"].update(eaa_n=1.0), "unknown key 'cable.eaa_n'"),
        (lambda c: c.update(cables={}), "unknown section 'cables'"),
        (lambda c: c["workspace"].update(lo_m=[0.0, 0.0, 2.0], hi_m=[1.0, 1.0, 1.0]), "empty"),
        (lambda c: c["workspace"].update(hi_m=[4.5, 1.5, 1.2]), "does not enclose"),
        (lambda c: c["workspace"].update(hi_m=[3.5, 1.5, 2.9]), "above the workspace"),
        (lambda c: c["frame"].update(anchors_m=[[0, 0, 3], [1, 0, 3]]), "at least 3"),
        (lambda c: c["frame"].update(anchors_m=[[0, 0], [1, 0], [2, 2]]), "[x, y, z] points"),
        (lambda c: c["errors"].update(winch_scale=[0.0, 0.0]), "'errors.winch_scale'"),
        (lambda c: c["controller"].update(pulley_model="yes"), "true or false"),
        (lambda c: c["sim"].update(max_steps=2.5), "whole number"),
    ],
)
def test_config_validation_names_the_key(default_config, mutate, message):
    cfg = _cfg(default_config)
    mutate(cfg)
    with pytest.raises(ConfigError) as exc:
        robot_from_dict(cfg, source="robot.toml")
    assert message in str(exc.value)
    assert str(exc.value).startswith("robot.toml")


def test_load_robot_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_robot(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_robot(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text("[frame\nanchors = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_robot(bad)


def test_builtin_default_robot_matches_configs_folder(default_config):
    from cablecal.robot import BUILTIN_DIR, builtin_robots

    assert "default" in builtin_robots()
    for shipped in BUILTIN_DIR.glob("*.toml"):
        assert shipped.read_text() == (default_config.parent / shipped.name).read_text()
    assert load_robot("default").config_hash == load_robot(default_config).config_hash


def test_unknown_builtin_name_lists_the_builtins():
    with pytest.raises(ConfigError, match="built-in robots: default"):
        load_robot("no-such-robot")
